"""The uncovered area of the search runs' plans, which the paper's hardware claim needs (a simulator
call per plan, so the report fills it in before the claims are judged)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from mjx_robust.errors import ConfigError, RunDirError
from mjx_robust.experiments import RunRecord
from mjx_robust.runfolder import RunFolder

__all__ = ["add_coverage"]


def add_coverage(records: Sequence[RunRecord], scenario: str = "search-3v5") -> None:
    """Fill ``coverage`` of the search runs of ``scenario`` that have a populations file: the fraction of the
    arena no seeker comes within sensing range of, for the run's initial and its repaired design."""
    from mjx_robust.systems.search.coverage import env_from_params, uncovered_fraction

    for r in records:
        if r.scenario != scenario or r.coverage is not None:
            continue
        rf = RunFolder(r.folder)
        if not rf.populations.exists():
            continue
        try:
            pops = rf.read_populations()
            if "design/0" not in pops or "initial_design/0" not in pops:
                continue
            params = r.summary.get("params")
            env = env_from_params(params if isinstance(params, Mapping) else {})
            r.coverage = {
                "initial_uncovered": uncovered_fraction(env, pops["initial_design/0"]),
                "uncovered": uncovered_fraction(env, pops["design/0"]),
                "grid_spacing_m": 0.05,
            }
        except (RunDirError, ConfigError, TypeError, ValueError) as exc:  # the claim's area part stays untested; say why
            r.coverage = {"error": f"{type(exc).__name__}: {exc}"}
