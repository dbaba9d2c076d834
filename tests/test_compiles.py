"""A run compiles its round function once, for one scenario of every system family at its smoke size.

Counted two ways: XLA compilations of ``_round`` reported by ``jax.log_compiles`` (the
"Compiling jit(_round) ..." records of ``jax._src.interpreters.pxla``) and the size of the
jitted function's cache. The run has a quench round (``quench_rounds=1``), so MALA's switch
from sampling to gradient steps is exercised, and both populations' step sizes adapt.

One scenario per family, its smallest: the scenarios of a family share their model, cost and
priors and differ in sizes (seekers and hiders, drones, buses), which change the shapes the round
is compiled for, not how it is traced; the suite's two scenes are both problems of the MJX builder,
whose episode enters the round through the same host call. Every built-in family is named here (a
test below fails for a family left without one).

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

#: the scenario checked for each system family (its smallest), by the family's module
CHECKED = {
    "mjx_robust.systems.toy.scenarios": "toy-gaussian",
    "mjx_robust.systems.search.scenarios": "search-3v5",
    "mjx_robust.systems.formation.scenarios": "formation-5",
    "mjx_robust.systems.grid.scenarios": "grid-14",
    "mjx_robust.systems.f16.scenarios": "f16-gcas",
    "mjx_robust.systems.suite.scenarios": "cartpole-lqr",
}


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


def test_every_family_has_a_checked_scenario():
    families = {mr.scenarios.BUILTIN[name] for name in mr.scenarios.BUILTIN if name not in LEFT_OUT}
    assert set(CHECKED) == families
    assert all(mr.scenarios.BUILTIN[name] == family for family, name in CHECKED.items())


@pytest.mark.parametrize("name", sorted(CHECKED.values()))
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
