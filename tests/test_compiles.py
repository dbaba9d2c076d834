"""A run compiles its round function once, for every registered scenario at its smoke size.

Counted two ways: XLA compilations of ``_round`` reported by ``jax.log_compiles`` (the
"Compiling _round ..." records of ``jax._src.interpreters.pxla``) and the size of the
jitted function's cache. The run has a quench round (``quench_rounds=1``), so MALA's switch
from sampling to gradient steps is exercised, and both populations' step sizes adapt.

push-franka (MuJoCo MJX) is checked without compiling its round (minutes on CPU): the
round is traced with ``jax.eval_shape`` and the state it returns must have exactly the
abstract signature (shape, dtype, weak type) of the state it was given, for every round's
traced inputs; that signature is jit's cache key, so equal signatures mean one compile.
Its full smoke run is compiled by ``tests/test_scenario_contract.py``.
"""

from __future__ import annotations

import logging

import jax
import pytest

import mjx_robust as mr
from mjx_robust.engine import Engine

TRACE_ONLY = {"push-franka"}


class _CompileLog(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.names: list[str] = []

    def emit(self, record):
        msg = record.getMessage()
        if msg.startswith("Compiling "):
            self.names.append(msg.split()[1])


def _engine(name: str) -> Engine:
    spec = mr.scenarios.spec(name)
    smoke = dict(spec.smoke)
    smoke.setdefault("method", "mala")
    smoke.update(rounds=3, quench_rounds=1 if smoke["method"] == "mala" else 0)
    sc = mr.scenarios.load(name, **smoke)
    return Engine(sc.problem, sc.config)


def _signature(tree):
    return [(tuple(leaf.shape), str(leaf.dtype), bool(getattr(leaf, "weak_type", False))) for leaf in jax.tree.leaves(tree)]


@pytest.mark.parametrize("name", [n for n in mr.scenarios.names() if n not in TRACE_ONLY])
def test_run_compiles_round_once(name):
    eng = _engine(name)
    log = _CompileLog()
    logger = logging.getLogger("jax._src.interpreters.pxla")
    logger.addHandler(log)
    try:
        with jax.log_compiles(True):
            result = eng.run(jax.random.key(0))
    finally:
        logger.removeHandler(log)
    assert result.rounds_done == 3
    assert log.names.count("jit(_round)") == 1, log.names
    assert eng._round_fn._cache_size() == 1


@pytest.mark.parametrize("name", sorted(TRACE_ONLY & set(mr.scenarios.names())))
def test_round_signature_is_stable_without_compiling(name):
    eng = _engine(name)
    key = jax.random.key(0)
    state = jax.eval_shape(eng.init, key)
    test = jax.eval_shape(eng.test_set, key)
    for k in range(eng.config.rounds):
        inputs = eng.round_inputs(key, k)
        new_state, _ = jax.eval_shape(eng._round, state, *inputs, test)
        assert _signature(new_state) == _signature(state), f"round {k} changes the state's signature"
        assert _signature(inputs) == _signature(eng.round_inputs(key, 0))
        state = new_state
