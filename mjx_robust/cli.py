"""The ``mjx-robust`` command line.

    mjx-robust list [--json]
    mjx-robust run SCENARIO --method M --seed S --out DIR [--set key=value ...] [--resume]
    mjx-robust stress-test DIR [--samples N]
    mjx-robust validate DIR --backend cpu --samples N
    mjx-robust record DIR
    mjx-robust estimate DIR --method mc|is|smc|subset [--budget N] [--set option=value ...]
    mjx-robust matrix SCENARIO [--methods M,M,...] [--seeds S,S,...] [--runs runs] [--jobs N]
    mjx-robust plot DIR... --out PNG [--histograms PNG]
    mjx-robust report DIR... --out REPORT.md [--plots FOLDER]
    mjx-robust reproduce SCENARIO... [--quick] [--out FOLDER]   (matrix + plots + report)
    mjx-robust defaults [NAME]   (the matrix's methods, seeds and stress samples)
    mjx-robust sanity SCENARIO... [--samples N] [--json OUT]

``--import MODULE`` (repeatable, or ``MJX_ROBUST_IMPORT``) imports a module or ``.py`` file
that registers scenarios of your own (``mjx_robust.scenarios.register``). A run folder never
names code to run: commands on a run of such a scenario need ``--import`` again.

Errors the user can fix (bad names, keys, values, folders) end with exit code 2
and one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import codecs
import json
import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from mjx_robust import compile_cache, scenarios, xla_cpu
from mjx_robust.config import ESTIMATE_BUDGET, METHODS, QUICK_STRESS_SAMPLES, STRESS_SAMPLES, RunConfig, config_defaults, matrix_defaults
from mjx_robust.errors import MjxRobustError, RunFolderWarning
from mjx_robust.paper.claims import PAPER_SCENARIOS

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        sys.stderr.write(f"mjx-robust: error: {message}\n")
        raise SystemExit(2)


def parse_sets(items: Sequence[str]) -> dict[str, str]:
    """``--set key=value`` items as a dict of strings (the runner converts the types)."""
    out: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise MjxRobustError(f"--set expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        key = key.strip()
        if not key:
            raise MjxRobustError(f"--set expects key=value, got {item!r}")
        out[key] = value.strip()
    return out


def _cmd_list(args) -> int:
    rows = scenarios.listings()  # imports no scenario module, no JAX, no MuJoCo
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    cells = [
        (
            r["name"],
            "?" if r["dim_x"] is None else str(r["dim_x"]),
            "?" if r["dim_y"] is None else str(r["dim_y"]),
            r["failure"],
            r["description"],
        )
        for r in rows
    ]
    header = ("scenario", "dim x", "dim y", "failure", "description")
    widths = [max(len(c[i]) for c in cells + [header]) for i in range(3)]
    print("  ".join(h.ljust(w) for h, w in zip(header[:3], widths)) + "  " + header[3])
    for c in cells:
        print("  ".join(v.ljust(w) for v, w in zip(c[:3], widths)) + "  " + c[3])
        print(" " * (sum(widths) + 6) + c[4])
    return 0


def _shown(path) -> str:
    """A path for printing: bytes that are not UTF-8 (Linux paths are bytes) as backslash escapes."""
    return os.fsencode(str(path)).decode("utf-8", "backslashreplace")


def _num(value):
    """A summary number for printing: JSON null (a non-finite value) reads as inf."""
    return float("inf") if value is None else value


def _cmd_run(args) -> int:
    from mjx_robust.runner import run_scenario

    overrides = parse_sets(args.set or [])
    if args.devices is not None:
        overrides["devices"] = args.devices
    progress = None
    if not args.quiet:
        progress = _progress_bar(args.scenario)
    try:
        summary = run_scenario(
            args.scenario,
            args.out,
            method=args.method,
            seed=args.seed,
            overrides=overrides,
            resume=args.resume,
            record=not args.no_record,
            on_round=progress.update if progress else None,
            imports=args.imports or [],
        )
    finally:
        if progress:
            progress.close()
    final, pred = summary.get("final") or {}, summary.get("predicted_failure_costs") or {}
    print(
        f"{summary['scenario']} {summary['method']} seed {summary['seed']}: "
        f"test cost mean {_g(final, 'test_cost_mean')} max {_g(final, 'test_cost_max')}; "
        f"predicted failures cost {_g(pred, 'min')}..{_g(pred, 'max')}; "
        f"{_g(summary, 'wall_time_s', '.1f')} s -> {_shown(args.out)}"
    )
    if isinstance(summary.get("phases"), dict):
        from mjx_robust.phases import line as phase_line

        print(phase_line(summary["phases"]))
    return 0


def _g(record, key: str, fmt: str = ".4g") -> str:
    """``record[key]`` formatted, ``?`` where a (hand-edited) record lacks it or holds no number."""
    value = _num(record.get(key, "?")) if isinstance(record, dict) else "?"
    return format(value, fmt) if isinstance(value, (int, float)) and not isinstance(value, bool) else "?"


def _cmd_stress(args) -> int:
    import jax

    from mjx_robust.runner import stress_test_run

    try:
        report = stress_test_run(
            args.run_dir, samples=args.samples, batch=args.batch, devices=args.devices, before=not args.no_before, modes=not args.no_modes
        )
    except jax.errors.JaxRuntimeError as exc:  # e.g. a batch too large for the device's solver or memory
        first = next((line.strip() for line in str(exc).splitlines() if line.strip()), type(exc).__name__)
        raise MjxRobustError(
            f"the stress test failed on the device: {first[:300]} (a smaller --batch may fit; nothing was written)"
        ) from exc
    # quantiles are None where non-finite costs (e.g. power flows without a solution) reach them
    obs = report["observed"]
    line = f"stress test ({report['samples']} samples): observed q50 {_g(obs, 'q50')} q99 {_g(obs, 'q99')} max {_g(obs, 'max')}"
    if report.get("nonfinite"):
        line += f" ({report['nonfinite']} non-finite)"
    if "predicted" in report:
        line += f"; predicted worst {_g(report['predicted'], 'max')}; P(worse than predicted) {_g(report, 'p_worse_than_predicted')}"
    if "failure_rate" in report:
        lo, hi = report["failure_rate_ci95"]
        line += f"; failure rate {_g(report, 'failure_rate')} [{lo:.4g}, {hi:.4g}]"
        if "failure_rate" in report.get("before_repair", {}):
            line += f" (before repair {_g(report['before_repair'], 'failure_rate')})"
    fm = report.get("failure_modes", {})
    if fm.get("failures") and fm.get("summary"):
        line += f"; {fm['summary']}"
    elif fm.get("why"):
        line += f"; no failure modes: {fm['why']}"
    print(line)
    return 0


def _cmd_estimate(args) -> int:
    from mjx_robust.runner import estimate_run

    report = estimate_run(
        args.run_dir,
        method=args.method,
        budget=args.budget,
        seed=args.seed,
        devices=args.devices,
        options=parse_sets(args.set or []),
        modes=not args.no_modes,
        record=not args.no_record,
    )
    lo, hi = report["interval"]
    line = (
        f"{report['method']} estimate of P(failure): {report['p']:.4g} [{lo:.4g}, {hi:.4g}] "
        f"({report['simulator_calls']} simulator calls, ESS {_num(report['ess']):.4g}, {report['wall_time_s']:.1f} s)"
    )
    modes = report.get("modes") or report.get("predicted_modes")
    if modes:
        line += f"; {modes['generic']['count']} generic mode(s)"
        if "signature" in modes:
            line += f", {modes['signature']['count']} signature(s)"
    print(line + f" -> {_shown(args.run_dir)}/estimate.json")
    return 0


def _cmd_sanity(args) -> int:
    from mjx_robust.paper import sanity
    from mjx_robust.runfolder import check_size, check_user_output, write_json

    overrides = parse_sets(args.set or [])
    if args.json:
        check_user_output(args.json, "--json")  # a device, a link or a run's own file is refused before computing
    check_size("stress_samples", args.samples)
    check_size("stress_batch", args.batch)
    for name in args.scenarios:  # the sizes of every scenario's run, before anything is allocated
        _check_run_sizes(name, overrides)
    rows = []
    print(sanity.MARKDOWN_HEADER)
    for name in args.scenarios:
        row = sanity.sanity(name, n=args.samples, seed=args.seed, grad_points=args.grad_points, batch=args.batch, overrides=overrides)
        rows.append(row)
        print(sanity.markdown_row(row), flush=True)
        if args.json:
            write_json(args.json, {"band": list(sanity.BAND), "rows": rows}, links=False)
    return 0


def _check_run_sizes(name: str, overrides) -> None:
    """The size limits of scenario ``name``'s run configuration with ``overrides``, without building it."""
    from mjx_robust.runfolder import check_run_sizes

    item = scenarios.spec(name)
    run_overrides, _ = scenarios.split_overrides(item, overrides)
    check_run_sizes(RunConfig().replace(**dict(item.run)).replace(**run_overrides))


def _cmd_validate(args) -> int:
    from mjx_robust.runner import validate_run

    report = validate_run(args.run_dir, backend=args.backend, samples=args.samples, seed=args.seed)
    shown = {k: v for k, v in report.items() if isinstance(v, (int, float, str)) and k not in ("scenario", "method")}
    print(
        f"validation of {_shown(args.run_dir)} on {args.backend}: "
        + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in shown.items())
    )
    from mjx_robust.mjx.cpu import summary_lines  # the rates and the per-class agreement of each design

    print("\n".join([*summary_lines(report), f"written to {_shown(os.path.join(args.run_dir, 'validation.json'))}"]))
    return 0


def _cmd_matrix(args) -> int:
    from mjx_robust.experiments import collect, markdown_table, run_matrix

    folders = run_matrix(
        args.scenario,
        args.methods,
        args.seeds,
        runs=args.runs,
        tag=args.tag or "",
        overrides=parse_sets(args.set or []),
        stress_samples=args.stress_samples,
        record=args.record,
        jobs=args.jobs,
        deadline_s=args.deadline_s,
        imports=args.imports or [],
        log=lambda msg: print(msg, file=sys.stderr, flush=True),
        batch=args.batch,
    )
    from mjx_robust.runfolder import RunFolder

    done = [f for f in folders if RunFolder(f).is_finished()]
    if done:
        print(markdown_table(collect(done), title=f"{folders[0].parent.name}: {len(done)} of {len(folders)} runs finished"))
    if len(done) < len(folders):
        print(f"mjx-robust: {len(folders) - len(done)} runs not finished yet; run the same command again to resume them", file=sys.stderr)
        return 3
    return 0


def _cmd_plot(args) -> int:
    from mjx_robust.experiments import check_figure_path, collect, plot_curves, plot_histograms

    check_figure_path(args.out, "--out")
    if args.histograms:
        check_figure_path(args.histograms, "--histograms")
    records = collect(args.run_dirs)
    print(f"wrote {_shown(plot_curves(records, args.out, metric=args.metric))}")
    if args.histograms:
        print(f"wrote {_shown(plot_histograms(records, args.histograms))}")
    return 0


def _cmd_report(args) -> int:
    from mjx_robust.experiments import collect, expected_runs, markdown_report
    from mjx_robust.runfolder import atomic_write_bytes, check_user_output, read_json

    if args.out:
        check_user_output(args.out, "--out")  # a device, a link or a run's own file is refused, not replaced
    records = collect(args.run_dirs)
    figures = {}
    for item in args.figure or []:
        if "=" not in item:
            raise MjxRobustError(f"--figure expects MATRIX:LABEL=PATH, got {item!r}")
        label, path = item.split("=", 1)
        figures[label] = path
    if args.plots:  # drawn into FOLDER, linked from the report's folder (relative paths), or from here when it prints
        from mjx_robust.experiments import report_figures

        if os.path.exists(args.plots) and not os.path.isdir(args.plots):
            raise MjxRobustError(f"--plots {args.plots}: not a folder")
        base = os.path.dirname(os.path.abspath(args.out)) if args.out else os.getcwd()
        for label, path in report_figures(records, args.plots, link_base=base).items():
            figures.setdefault(label, path)
    expected = expected_runs(PAPER_SCENARIOS) if args.expect == "paper" else None
    reasons = read_json(args.missing) if args.missing else None
    sections = []
    if args.claims:
        from mjx_robust.paper.report import claims_markdown

        sections.append(claims_markdown(records))
    text = markdown_report(records, title=args.title, figures=figures, sections=sections, expected=expected, missing_reasons=reasons)
    if args.efficacy:
        from mjx_robust.paper.efficacy import efficacy_markdown, efficacy_row

        text = efficacy_markdown([r for r in map(efficacy_row, records) if r is not None]) + "\n" + text
    if args.out:
        atomic_write_bytes(args.out, text.encode(), links=False)
        print(f"wrote {_shown(args.out)} ({len(records)} runs)")
    else:
        print(text)
    return 0


def _cmd_reproduce(args) -> int:
    from mjx_robust.experiments import reproduce

    report = reproduce(
        args.scenarios,
        methods=args.methods,
        seeds=args.seeds,
        runs=args.runs,
        out=args.out,
        overrides=parse_sets(args.set or []),
        quick=args.quick,
        stress_samples=args.stress_samples,
        jobs=args.jobs,
        title=args.title,
        imports=args.imports or [],
        log=lambda msg: print(msg, file=sys.stderr, flush=True),
    )
    print(f"wrote {_shown(report)}")
    return 0


def _cmd_defaults(args) -> int:
    values = matrix_defaults()
    if args.name is not None:
        print(values[args.name])
    else:
        for key, value in values.items():
            print(f"{key}={value}")
    return 0


def _cmd_record(args) -> int:
    from mjx_robust.runner import record_run

    print(f"wrote {_shown(record_run(args.run_dir))}")
    return 0


class _progress_bar:
    """Rounds with the current test cost (rich), on stderr."""

    def __init__(self, name: str):
        self._progress = Progress(
            TextColumn(f"[bold]{name}[/]"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("test cost {task.fields[cost]}"),
            TimeElapsedColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        self._task = None
        self._progress.start()

    def update(self, k: int, total: int, history) -> None:
        cost = history["test_cost_mean"][-1]
        if self._task is None:
            self._task = self._progress.add_task("rounds", total=total, completed=k, cost="-")
        self._progress.update(self._task, completed=k + 1, cost=f"{cost:.4g}")

    def close(self) -> None:
        self._progress.stop()


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="mjx-robust", description="Predict how a system fails and repair its design (sampling on differentiable simulators)."
    )
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    sub.required = True

    p_list = sub.add_parser("list", help="scenarios with their dimensions and failures")
    p_list.add_argument("--json", action="store_true", help="machine-readable output")
    _add_import(p_list)
    p_list.set_defaults(func=_cmd_list)

    p_run = sub.add_parser("run", help="predict failures and repair the design of a scenario")
    _add_cache(p_run)
    p_run.add_argument("scenario")
    p_run.add_argument("--method", choices=METHODS, default=None, help=f"default: the scenario's (else {_DEFAULTS['method']})")
    p_run.add_argument("--seed", type=int, default=0)
    p_run.add_argument("--out", required=True, help="run folder")
    p_run.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key or scenario parameter (repeatable)")
    p_run.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run in --out (starts one if --out is empty or absent; a finished run with the same settings is reported, not rerun)",
    )
    p_run.add_argument(
        "--devices",
        default=None,
        help=f"'all' or a number of local devices to shard over (default: the scenario's, else {_DEFAULTS['devices']!r})",
    )
    p_run.add_argument("--no-record", action="store_true", help="skip the rerun recording")
    p_run.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_import(p_run)
    _add_distributed(p_run)
    p_run.set_defaults(func=_cmd_run)

    p_st = sub.add_parser("stress-test", help="evaluate a finished run's design on many prior samples")
    _add_cache(p_st)
    p_st.add_argument("run_dir")
    p_st.add_argument("--samples", type=int, default=None, help=f"default: the run's stress_samples (else {STRESS_SAMPLES})")
    p_st.add_argument("--batch", type=int, default=None, help="samples per compiled batch")
    p_st.add_argument("--devices", default=_DEFAULTS["devices"], help="'all' (default) or a number of devices to split the samples over")
    p_st.add_argument("--no-before", action="store_true", help="do not also test the initial design (before repair) on the same samples")
    p_st.add_argument("--no-modes", action="store_true", help="do not sort the observed failures into failure modes (a second pass)")
    _add_import(p_st)
    _add_distributed(p_st)
    p_st.set_defaults(func=_cmd_stress)

    p_rec = sub.add_parser("record", help="(re)write the rerun recording of a finished run (e.g. one run with --no-record)")
    _add_cache(p_rec)
    p_rec.add_argument("run_dir")
    _add_import(p_rec)
    p_rec.set_defaults(func=_cmd_record)

    p_est = sub.add_parser("estimate", help="failure probability of a finished run's design, with its interval, and its failure modes")
    _add_cache(p_est)
    p_est.add_argument("run_dir")
    p_est.add_argument("--method", default="smc", help="mc, is, smc (default) or subset")
    p_est.add_argument("--budget", type=int, default=ESTIMATE_BUDGET, help=f"simulator calls at most (default {ESTIMATE_BUDGET})")
    p_est.add_argument("--seed", type=int, default=None, help="default: the run's seed")
    p_est.add_argument("--set", action="append", metavar="OPTION=VALUE", help="an option of the method, e.g. particles=2000 (repeatable)")
    p_est.add_argument("--devices", default=_DEFAULTS["devices"], help="'all' (default) or a number of devices to shard the particles over")
    p_est.add_argument("--no-modes", action="store_true", help="skip the failure modes")
    p_est.add_argument("--no-record", action="store_true", help="skip modes.rrd (one representative failure per mode)")
    _add_import(p_est)
    p_est.set_defaults(func=_cmd_estimate)

    p_val = sub.add_parser("validate", help="replay a finished run's designs on another simulator back end")
    _add_cache(p_val)
    p_val.add_argument("run_dir")
    p_val.add_argument(
        "--backend", choices=("cpu", "pypower"), default="cpu", help="cpu: MuJoCo's CPU back end (push); pypower: PYPOWER's runpf (grid)"
    )
    p_val.add_argument("--samples", type=int, default=1000)
    p_val.add_argument("--seed", type=int, default=None, help="default: the run's seed")
    _add_import(p_val)
    p_val.set_defaults(func=_cmd_validate)

    p_mx = sub.add_parser("matrix", help="run a scenario for several methods and seeds, stress-test each, tabulate")
    _add_cache(p_mx)
    p_mx.add_argument("scenario")
    _add_matrix(p_mx)
    p_mx.add_argument("--runs", default="runs", help="folder of the matrices (default: runs)")
    p_mx.add_argument("--tag", default=None, help="suffix of the matrix folder (a variant: RUNS/SCENARIO-TAG)")
    p_mx.add_argument("--set", action="append", metavar="KEY=VALUE", help="override for every run (repeatable)")
    p_mx.add_argument(
        "--stress-samples", type=int, default=None, help="0 = no stress tests (default: each run's stress_samples, the scenario's own)"
    )
    p_mx.add_argument("--jobs", type=int, default=1, help="runs at a time, each a process with one XLA CPU thread")
    p_mx.add_argument("--deadline-s", type=float, default=None, help="stop starting runs (and interrupt them) after this many seconds")
    p_mx.add_argument("--record", action="store_true", help="write each run's rerun recording")
    p_mx.add_argument("--batch", action="store_true", help="run the seeds of each method together: one compiled round, a vmapped seed axis")
    _add_import(p_mx)
    p_mx.set_defaults(func=_cmd_matrix)

    p_pl = sub.add_parser("plot", help="training curves (mean, min/max band over seeds) and stress-test histograms")
    p_pl.add_argument("run_dirs", nargs="+", help="run folders or folders of them (searched recursively)")
    p_pl.add_argument("--out", required=True, help="PNG of the curves")
    p_pl.add_argument("--histograms", default=None, help="PNG of the stress-test histograms before/after repair")
    p_pl.add_argument("--metric", default="test_cost_mean", help="history key to plot (default test_cost_mean)")
    p_pl.set_defaults(func=_cmd_plot)

    p_rp = sub.add_parser("report", help="markdown tables of finished runs")
    p_rp.add_argument("run_dirs", nargs="+", help="run folders or folders of them (searched recursively)")
    p_rp.add_argument("--out", default=None, help="markdown file (default: print)")
    p_rp.add_argument("--title", default="Results")
    p_rp.add_argument(
        "--plots",
        default=None,
        metavar="FOLDER",
        help="also write each matrix's curves and histograms (PNG) here, and show them in the report",
    )
    p_rp.add_argument("--figure", action="append", metavar="MATRIX:LABEL=PATH", help="a figure to show under a matrix's table")
    p_rp.add_argument("--claims", action="store_true", help="add the table of the paper's claims with verdicts")
    p_rp.add_argument(
        "--efficacy",
        action="store_true",
        help="start with the table of initial vs repaired failure rates on fresh samples (does the repair repair?)",
    )
    p_rp.add_argument("--expect", choices=("paper",), default=None, help="list which runs of the paper's 8 x 4 x 4 experiment are missing")
    p_rp.add_argument(
        "--missing", default=None, metavar="JSON", help='reasons for missing runs: {"SCENARIO/METHOD-sSEED" or "SCENARIO": "reason"}'
    )
    p_rp.set_defaults(func=_cmd_report)

    p_sn = sub.add_parser("sanity", help="initial-design failure rate, cost spread and gradient check of scenarios")
    _add_cache(p_sn)
    p_sn.add_argument("scenarios", nargs="+")
    p_sn.add_argument(
        "--samples", type=int, default=STRESS_SAMPLES, help=f"prior samples of y for the failure rate (default {STRESS_SAMPLES})"
    )
    p_sn.add_argument("--seed", type=int, default=0, help="the run seed whose initial design is tested")
    p_sn.add_argument("--grad-points", type=int, default=3, help="prior samples at which the gradient is checked")
    p_sn.add_argument("--batch", type=int, default=2_000, help="samples per compiled batch")
    p_sn.add_argument("--set", action="append", metavar="KEY=VALUE", help="override for every scenario (repeatable)")
    p_sn.add_argument("--json", default=None, help="write the rows here (rewritten after each scenario)")
    _add_import(p_sn)
    p_sn.set_defaults(func=_cmd_sanity)

    p_re = sub.add_parser("reproduce", help="matrix, plots and report of one or more scenarios in one call (resumable)")
    _add_cache(p_re)
    p_re.add_argument("scenarios", nargs="+")
    _add_matrix(p_re)
    p_re.add_argument("--runs", default="runs", help="folder of the matrices (default: runs)")
    p_re.add_argument("--out", default=None, help="folder of the report and its figures (default: RUNS/report, RUNS/report-quick)")
    p_re.add_argument("--quick", action="store_true", help="each scenario at its tiny smoke size, in RUNS/SCENARIO-quick")
    p_re.add_argument(
        "--stress-samples",
        type=int,
        default=None,
        help=f"default: each run's stress_samples (--quick: {QUICK_STRESS_SAMPLES} unless its smoke size says)",
    )
    p_re.add_argument("--jobs", type=int, default=1, help="runs at a time, each a process with one XLA CPU thread")
    p_re.add_argument("--set", action="append", metavar="KEY=VALUE", help="override for every run (repeatable)")
    p_re.add_argument("--title", default="Results")
    _add_import(p_re)
    p_re.set_defaults(func=_cmd_reproduce)

    p_df = sub.add_parser("defaults", help="the experiment matrix's defaults (methods, seeds, stress samples), for scripts")
    p_df.add_argument("name", nargs="?", choices=tuple(matrix_defaults()), help="print only this one's value")
    p_df.set_defaults(func=_cmd_defaults)
    return parser


_DEFAULTS = config_defaults()


def _add_matrix(p: argparse.ArgumentParser) -> None:
    d = matrix_defaults()
    p.add_argument("--methods", default=d["methods"], help=f"comma-separated (default {d['methods']})")
    p.add_argument("--seeds", default=d["seeds"], help=f"comma-separated (default {d['seeds']})")


def _add_import(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--import", dest="imports", action="append", metavar="MODULE", help="module or .py file that registers scenarios (repeatable)"
    )


def _add_distributed(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("several processes (jax.distributed; see README)")
    g.add_argument("--coordinator", default=None, help="host:port of process 0 (or MJX_ROBUST_COORDINATOR)")
    g.add_argument("--num-processes", type=int, default=None, help="number of processes (or MJX_ROBUST_NUM_PROCESSES)")
    g.add_argument("--process-id", type=int, default=None, help="this process's index (or MJX_ROBUST_PROCESS_ID)")


def _maybe_distributed(args) -> None:
    wanted = getattr(args, "coordinator", None) or getattr(args, "num_processes", None) or os.environ.get("MJX_ROBUST_COORDINATOR")
    if wanted:
        from mjx_robust.sharding import initialize_distributed

        initialize_distributed(args.coordinator, args.num_processes, args.process_id)


#: the commands that compile JAX programs: they use the persistent compilation cache (mjx_robust/compile_cache.py)
_COMPILING = ("run", "stress-test", "record", "estimate", "validate", "matrix", "sanity", "reproduce")


def _add_cache(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("compilation cache")
    g.add_argument(
        "--cache-dir",
        default=None,
        help="folder of the persistent XLA compilation cache (default: $MJX_ROBUST_CACHE_DIR, else ~/.cache/mjx-robust/xla)",
    )
    g.add_argument("--no-cache", action="store_true", help="do not read or write the persistent compilation cache")


def _setup_cache(args) -> None:
    """The persistent compilation cache for a compiling command; the choice goes to child processes through the environment."""
    if args.command not in _COMPILING:
        return
    if getattr(args, "no_cache", False):
        os.environ[compile_cache.ENV] = "off"
    elif getattr(args, "cache_dir", None):
        os.environ[compile_cache.ENV] = str(Path(args.cache_dir).expanduser().absolute())
    compile_cache.enable()


#: commands that compute with JAX (the others read and write files only)
_COMPUTES = ("run", "stress-test", "record", "estimate", "validate", "matrix", "reproduce", "sanity")


def _check_backend() -> None:
    """The JAX backend ``JAX_PLATFORMS`` names can start, else one line saying so and how to run on
    CPU (JAX raises a RuntimeError, or a bare AssertionError for ``cuda``, on first use)."""
    platforms = os.environ.get("JAX_PLATFORMS", "").strip()
    if platforms in ("", "cpu"):
        return
    import jax

    try:
        jax.devices()
    except (RuntimeError, AssertionError) as exc:
        why = _one_line(exc) or "no backend started"
        gpu = any(p in platforms.lower() for p in ("gpu", "cuda", "rocm"))
        what = "this machine has no GPU backend (no GPU, or a JAX without CUDA)" if gpu else "JAX knows no such backend here"
        raise MjxRobustError(
            f"JAX_PLATFORMS={platforms}: {what} ({why[:160]}); run on CPU with JAX_PLATFORMS=cpu (or unset it), "
            "or on a GPU machine with a CUDA JAX (README, running on a GPU machine)"
        ) from None


def _ascii_safe_output() -> None:
    """stdout and stderr that cannot encode a character (``PYTHONIOENCODING=ascii``, a C locale)
    write it as a backslash escape instead of failing after the work is done."""
    for stream in (sys.stdout, sys.stderr):
        encoding, reconfigure = getattr(stream, "encoding", None), getattr(stream, "reconfigure", None)
        if not encoding or reconfigure is None:
            continue
        try:
            if codecs.lookup(encoding).name not in ("utf-8", "utf-16", "utf-32"):
                reconfigure(errors="backslashreplace")
        except (LookupError, ValueError, OSError):  # an unknown codec, a detached stream: leave it as it is
            pass


def _one_line_warnings(previous):
    """A ``warnings.showwarning`` that prints a run folder's warning as one line on stderr and hands
    every other warning to ``previous``."""

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        if issubclass(category, RunFolderWarning):
            sys.stderr.write(f"mjx-robust: warning: {_one_line(message)}\n")
        else:
            previous(message, category, filename, lineno, file, line)

    return show


def main(argv: Sequence[str] | None = None) -> int:
    xla_cpu.apply()  # CPU work-arounds, before JAX starts its backend (see mjx_robust/xla_cpu.py)
    _ascii_safe_output()
    parser = build_parser()
    args = parser.parse_args(argv)
    with warnings.catch_warnings():  # restores the filters and showwarning afterwards
        warnings.showwarning = _one_line_warnings(warnings.showwarning)
        return _main(args)


def _main(args) -> int:
    warnings.simplefilter("always", RunFolderWarning)
    try:
        _setup_cache(args)
        if getattr(args, "imports", None) is not None or "MJX_ROBUST_IMPORT" in os.environ:
            scenarios.import_plugins(args.imports or [])
        _maybe_distributed(args)
        if args.command in _COMPUTES:
            _check_backend()
        return int(args.func(args) or 0)
    except MjxRobustError as exc:
        sys.stderr.write(f"mjx-robust: error: {_one_line(exc)}\n")
        return 2
    except OSError as exc:  # a file-system error the library did not name (a full disk, a vanished folder)
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        sys.stderr.write(f"mjx-robust: error: {_one_line(exc.strerror or exc)}{where}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"mjx-robust: interrupted{_INTERRUPTED.get(args.command, '')}\n")
        return 130


#: what Ctrl-C leaves behind, per command (the others write their file only when done)
_INTERRUPTED = {
    "run": "; finished rounds are checkpointed (the same command with --resume continues)",
    "matrix": "; run the same command again to resume",
    "stress-test": "; nothing was written",
    "validate": "; nothing was written",
    "record": "; nothing was written",
}


def _one_line(message) -> str:
    return " ".join(str(message).split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
