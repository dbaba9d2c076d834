"""A run compiles its round function once, for every registered scenario at its smoke size.

Counted two ways: XLA compilations of ``_round`` reported by ``jax.log_compiles`` (the
"Compiling jit(_round) ..." records of ``jax._src.interpreters.pxla``) and the size of the
jitted function's cache. The run has a quench round (``quench_rounds=1``), so MALA's switch
from sampling to gradient steps is exercised, and both populations' step sizes adapt.

push-franka (MuJoCo MJX) is left out: compiling its round takes minutes on CPU, and even
tracing it for three rounds (``jax.eval_shape``, no compile) took 585 s on the loaded 2-core machine. Its
smoke run is compiled and run for 3 rounds by ``tests/test_scenario_contract.py``; the
round function is this same engine code, whose state keeps its signature for every other
scenario here (f16-gcas's designs are MLP weights too).
"""

from __future__ import annotations

import logging

import jax
import pytest

import mjx_robust as mr
from mjx_robust.engine import Engine

LEFT_OUT = {"push-franka"}  # see the module docstring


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


@pytest.mark.parametrize("name", [n for n in mr.scenarios.names() if n not in LEFT_OUT])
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
