"""Agreement of the failure-probability estimators with a large plain Monte-Carlo rate on scenarios.

For each scenario (default: search-6v10, formation-5, grid-14, f16-gcas) and one fixed
design, a reference rate by plain Monte Carlo (``estimate(method="mc")``, ``--mc`` samples,
Clopper-Pearson interval), then ``smc``, ``subset`` and ``is`` (its proposal from the failure
samples of the ``smc`` run, as a run's chains would give it) with ``--budget`` simulator
calls each. The failure is whatever ``Problem.failed`` / ``Problem.margin`` of the scenario
says (so a change of a scenario's failure predicate is picked up).

The design: ``--design natural`` (default) is a hand-made one where the scenario has an
obvious one (:func:`natural_design`: grid's own dispatch, f16's reference GCAS, formation's
straight lines), else (search) a draw from the design prior with key ``--design-seed``;
``--design prior`` always draws; ``--run SCENARIO=DIR`` takes the repaired design of a finished
run folder (e.g. the paper runs) instead.

Agreement: ``mc_in_interval`` (the reference rate lies in the estimator's 95 % interval) and
``overlap`` (the two 95 % intervals overlap); the reference resolves a rate when its
Clopper-Pearson interval excludes 0 and its relative half-width is below 1.

    nice -n 10 python scripts/bench_estimate_scenarios.py --mc 20000 --budget 5000 --out benchmarks/estimators
    # on a CUDA machine: . scripts/gpu_env.sh && python scripts/bench_estimate_scenarios.py --mc 1000000 --budget 100000 \\
    #     --mc-batch 50000 --out benchmarks/estimators --tag gpu

writes ``scenarios[-TAG].json`` and ``scenarios[-TAG].md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

from mjx_robust import xla_cpu

xla_cpu.apply()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from mjx_robust import runfolder as io  # noqa: E402
from mjx_robust.cli import parse_sets  # noqa: E402
from mjx_robust.estimate import estimate  # noqa: E402
from mjx_robust.scenarios import load as load_scenario  # noqa: E402

SCENARIOS = ("search-6v10", "formation-5", "grid-14", "f16-gcas")
METHODS = ("smc", "subset", "is")


def loadavg() -> list[float]:
    try:
        return [float(v) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        return []


def natural_design(scenario):
    """A hand-made design a user would start from, where the scenario has an obvious one:
    grid: the case's own dispatch; f16: the reference GCAS (zero residual); formation: each
    drone flies the straight line that takes the centre of mass to the goal. None elsewhere."""
    family = scenario.name.split("-")[0]
    params = scenario.params
    if family == "grid":
        from mjx_robust.systems.grid.scenarios import dispatch_problem

        return dispatch_problem(params).nominal_design(), "the case's own dispatch"
    if family == "f16":
        from mjx_robust.systems.f16.policy import zero_residual_design

        return zero_residual_design(params.policy), "reference GCAS (zero residual)"
    if family == "formation":
        start = np.asarray(params.start(), np.float32)  # (n, 2)
        shift = np.asarray(params.goal(), np.float32) - start.mean(0)
        k = np.arange(1, params.n_free + 1, dtype=np.float32) / params.n_free
        return start[:, None, :] + k[None, :, None] * shift[None, None, :], "straight lines to the goal"
    return None, None


def design_of(scenario, how: str, seed: int, run_dirs: dict[str, str]):
    if scenario.name in run_dirs:
        folder = io.RunFolder(run_dirs[scenario.name])
        folder.read_summary()
        return folder.artifacts(scenario.problem).design, f"repaired design of {run_dirs[scenario.name]}"
    if how == "natural":
        design, note = natural_design(scenario)
        if design is not None:
            return jax.tree.map(np.asarray, design), note
    elif how != "prior":
        raise SystemExit(f"--design must be 'natural' or 'prior' (or pass --run {scenario.name}=DIR); got {how!r}")
    return scenario.problem.design_prior.sample(jax.random.key(seed)), f"design prior draw, key {seed}"


def row(est, ref=None) -> dict:
    out = {
        "p": est.p,
        "interval": list(est.interval),
        "interval_kind": est.interval_kind,
        "simulator_calls": est.simulator_calls,
        "gradient_calls": est.gradient_calls,
        "ess": est.ess,
        "converged": est.converged,
        "wall_time_s": est.wall_time,
        "compile_time_s": est.compile_time,
        "n_failures": est.n_failures,
        "relative_std_error": est.diagnostics.get("relative_std_error"),
    }
    if ref is not None:
        lo, hi = est.interval
        rlo, rhi = ref.interval
        out["mc_in_interval"] = bool(lo <= ref.p <= hi)
        out["overlap"] = bool(lo <= rhi and rlo <= hi)
        out["ratio_to_mc"] = est.p / ref.p if ref.p > 0 else None
    return out


def resolves(ref) -> bool:
    lo, hi = ref.interval
    return ref.p > 0 and lo > 0 and (hi - lo) / 2 < ref.p


def bench(name: str, args, run_dirs) -> dict:
    overrides = parse_sets(item.split(":", 1)[1] for item in args.set or [] if item.startswith(name + ":"))
    scenario = load_scenario(name, **overrides)
    problem = scenario.problem
    design, design_note = design_of(scenario, args.design, args.design_seed, run_dirs)
    key = jax.random.key(args.seed)
    out: dict = {"scenario": name, "design": design_note, "overrides": overrides, "dims": dict(zip(("design", "failure"), problem.dims()))}
    t0 = time.perf_counter()
    ref = estimate(problem, design, jax.random.fold_in(key, 0), "mc", args.mc, batch=args.mc_batch, keep=1)
    out["mc"] = {**row(ref), "samples": args.mc, "resolves": resolves(ref)}
    print(
        f"{name}: mc {ref.p:.4g} [{ref.interval[0]:.3g}, {ref.interval[1]:.3g}] ({args.mc} samples, {time.perf_counter() - t0:.0f} s)",
        flush=True,
    )
    smc = None
    for i, method in enumerate(METHODS, start=1):
        t0 = time.perf_counter()
        try:
            if method == "is":
                if smc is None or smc.n_failures == 0:
                    out[method] = {"skipped": "the smc run found no failure samples for the proposal"}
                    continue
                est = estimate(problem, design, jax.random.fold_in(key, i), "is", args.budget, predicted_failures=smc)
            else:
                opts = {"particles": args.particles} if args.particles else {}
                est = estimate(problem, design, jax.random.fold_in(key, i), method, args.budget, **opts)
                if method == "smc":
                    smc = est
        except Exception as exc:  # one method failing on a scenario is a result, not the end of the benchmark
            out[method] = {"error": f"{type(exc).__name__}: {exc}"}
            print(f"{name}: {method} failed: {exc}", flush=True)
            continue
        out[method] = row(est, ref)
        print(
            f"{name}: {method} {est.p:.4g} [{est.interval[0]:.3g}, {est.interval[1]:.3g}] "
            f"({est.simulator_calls} calls, {time.perf_counter() - t0:.0f} s; mc in interval {out[method]['mc_in_interval']})",
            flush=True,
        )
    return out


def fmt(v, spec=".3g"):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec) if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)


def markdown(results: list[dict], meta: dict) -> str:
    lines = [
        "# Estimators against a large Monte-Carlo rate on scenarios",
        "",
        f"`scripts/bench_estimate_scenarios.py {' '.join(meta['argv'])}`; reference: plain MC with {meta['mc']} samples; "
        f"estimators: {meta['budget']} simulator calls at most; device {meta['device']}; load (1, 5, 15 min) "
        f"{meta['load_start']} at the start, {meta['load_end']} at the end; {meta['wall_s']:.0f} s in all.",
        "",
        "| scenario | design | method | p | 95 % interval | calls | MC rate in interval | intervals overlap | p / p_MC |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        if "error" in r:
            lines.append(f"| {r['scenario']} | - | - | {r['error']} | | | | | |")
            continue
        mc = r["mc"]
        lines.append(
            f"| {r['scenario']} | {r['design']} | mc (reference) | {fmt(mc['p'])} | [{fmt(mc['interval'][0])}, {fmt(mc['interval'][1])}] | "
            f"{mc['simulator_calls']} | {'resolved' if mc['resolves'] else 'not resolved'} | | |"
        )
        for m in METHODS:
            e = r.get(m, {})
            if "p" not in e:
                lines.append(f"| {r['scenario']} | | {m} | {e.get('skipped') or e.get('error')} | | | | | |")
                continue
            lines.append(
                f"| {r['scenario']} | | {m} | {fmt(e['p'])} | [{fmt(e['interval'][0])}, {fmt(e['interval'][1])}] | {e['simulator_calls']} | "
                f"{'yes' if e['mc_in_interval'] else 'no'} | {'yes' if e['overlap'] else 'no'} | {fmt(e['ratio_to_mc'])} |"
            )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--mc", type=int, default=1_000_000, help="reference Monte-Carlo samples (default 1e6)")
    parser.add_argument("--mc-batch", type=int, default=10_000)
    parser.add_argument("--budget", type=int, default=100_000, help="simulator calls per estimator (default 1e5)")
    parser.add_argument("--particles", type=int, default=None, help="smc/subset particles (default: from the budget)")
    parser.add_argument("--design", default="natural", help="natural (default: see natural_design; else a prior draw) or prior")
    parser.add_argument("--design-seed", type=int, default=0)
    parser.add_argument("--run", action="append", metavar="SCENARIO=DIR", help="use this run folder's repaired design")
    parser.add_argument("--set", action="append", metavar="SCENARIO:KEY=VALUE", help="a scenario parameter override")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None)
    parser.add_argument("--tag", default="")
    args = parser.parse_args(argv)
    run_dirs = parse_sets(args.run or [])
    meta = {
        "argv": list(argv if argv is not None else sys.argv[1:]),
        "mc": args.mc,
        "budget": args.budget,
        "device": f"{jax.devices()[0].platform} ({jax.devices()[0].device_kind}) x {jax.device_count()}",
        "host": platform.node(),
        "cpus": os.cpu_count(),
        "jax": jax.__version__,
        "load_start": loadavg(),
    }
    t0 = time.perf_counter()
    results = []

    def write(complete: bool) -> str:
        meta["wall_s"] = time.perf_counter() - t0
        meta["load_end"] = loadavg()
        meta["complete"] = complete
        text = markdown(results, meta)
        if args.out:  # after every scenario, so an interrupted run keeps what it finished
            stem = "scenarios" + (f"-{args.tag}" if args.tag else "")
            out = Path(args.out)
            io.write_json(out / f"{stem}.json", {"meta": meta, "results": results})
            io.atomic_write_bytes(out / f"{stem}.md", text.encode())
        return text

    for name in args.scenarios.split(","):
        try:
            results.append(bench(name.strip(), args, run_dirs))
        except Exception as exc:  # report and go on with the next scenario
            print(f"{name}: failed: {type(exc).__name__}: {exc}", flush=True)
            results.append({"scenario": name, "error": f"{type(exc).__name__}: {exc}"})
        write(False)
    print(write(True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
