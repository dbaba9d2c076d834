"""Experiments over run folders: method x seed matrices, their tables, curves and histograms.

A matrix puts each (method, seed) run of a scenario in ``RUNS/SCENARIO[-TAG]/METHOD-sSEED``;
:func:`run_matrix` runs what is missing (resuming interrupted runs), stress-tests what
has no stress test of the asked size, and :func:`collect` reads any set of run folders
back into :class:`RunRecord` rows, from which :func:`markdown_report` and the plots are
made; :func:`reproduce` (``mjx-robust reproduce``) is the three in one call. Nothing here
re-encodes the folder format: it reads through :class:`~mjx_robust.runfolder.RunFolder`.

``jobs > 1`` runs several runs at once as ``mjx-robust run`` processes, each pinned to
one XLA:CPU thread (a host with many cores, or a GPU host's CPUs); ``deadline_s``
interrupts them at a round boundary (their checkpoints resume on the next call).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np

from mjx_robust import runfolder as io
from mjx_robust import scenarios as registry
from mjx_robust.batch import run_batch
from mjx_robust.config import (
    MATRIX_METHODS,
    MATRIX_SEEDS,
    METHODS,
    QUICK_STRESS_SAMPLES,
    RunConfig,
    fields_of,
    paper_settings,
    run_default,
    settings_variant,
)
from mjx_robust.errors import ConfigError, RunDirError
from mjx_robust.runfolder import RunFolder
from mjx_robust.runner import run_scenario, stress_test_run

__all__ = [
    "RunRecord",
    "matrix_folder",
    "run_matrix",
    "collect",
    "aggregate",
    "markdown_table",
    "markdown_report",
    "plot_curves",
    "plot_histograms",
    "report_figures",
    "departures_markdown",
    "reproduce",
    "expected_runs",
]

Log = Callable[[str], None]


def matrix_folder(runs: str | os.PathLike, scenario: str, method: str, seed: int, tag: str = "") -> Path:
    """``RUNS/SCENARIO[-TAG]/METHOD-sSEED``."""
    return Path(runs) / (scenario + (f"-{tag}" if tag else "")) / f"{method}-s{seed}"


def _parse_list(text: str | Sequence, kind, what: str) -> list:
    items = [s.strip() for s in text.split(",")] if isinstance(text, str) else list(text)
    items = [i for i in items if i != ""]
    if not items:
        raise ConfigError(f"{what}: give at least one")
    try:
        return [kind(i) for i in items]
    except ValueError:
        raise ConfigError(f"{what}: could not read {text!r}") from None


def _stress_samples(folder: RunFolder, samples: int | None) -> int:
    """The stress samples of a finished run's test: ``samples``, or where it is None the run's own."""
    return int(run_default(samples, io.read_json(folder.request).get("config", {}), "stress_samples"))


def _stress_done(folder: RunFolder, samples: int) -> bool:
    if not folder.stress.exists():
        return False
    try:
        return io.read_json(folder.stress).get("samples") == samples
    except RunDirError:
        return False


def _run_command(scenario, method, seed, folder, overrides, imports) -> list[str]:
    cmd = [sys.executable, "-m", "mjx_robust.cli", "run", scenario, "--method", method, "--seed", str(seed), "--out", str(folder)]
    cmd += ["--resume", "--no-record", "--quiet"]
    for k, v in overrides.items():
        cmd += ["--set", f"{k}={v}"]
    for m in imports:
        cmd += ["--import", m]
    return cmd


def run_matrix(
    scenario: str,
    methods: Sequence[str] | str = MATRIX_METHODS,
    seeds: Sequence[int] | str = MATRIX_SEEDS,
    *,
    runs: str | os.PathLike = "runs",
    tag: str = "",
    overrides: Mapping[str, Any] | None = None,
    stress_samples: int | None = None,
    record: bool = False,
    jobs: int = 1,
    deadline_s: float | None = None,
    imports: Sequence[str] = (),
    log: Log = print,
    batch: bool = False,
) -> list[Path]:
    """Run (or resume) every (method, seed) of ``scenario``, then stress-test each; returns the folders.

    Finished runs are skipped and stress tests of the asked size are kept, so calling it
    again after an interruption only does what is missing. ``stress_samples`` None: each run's
    own (the scenario's, or its ``--set stress_samples``); 0: no stress tests. With ``batch`` the seeds of each
    method run as one batch in this process (:func:`mjx_robust.batch.run_batch`: one compiled
    round for all of them, the same folders).
    """
    methods = _parse_list(methods, str, "--methods")
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ConfigError(f"unknown methods {bad}; known: {', '.join(METHODS)}")
    seeds = _parse_list(seeds, int, "--seeds")
    for what, items in (("--methods", methods), ("--seeds", seeds)):
        repeated = sorted({str(i) for i in items if items.count(i) > 1})
        if repeated:  # one folder per (method, seed): a repeat would be two writers of one folder, counted twice
            hint = " (0 and 00 are one seed)" if what == "--seeds" else ""
            raise ConfigError(f"{what} names {', '.join(repeated)} more than once{hint}; give each once")
    if deadline_s is not None and not math.isfinite(deadline_s):
        raise ConfigError(f"--deadline-s must be a finite number of seconds; got {deadline_s}")
    if jobs < 1:
        raise ConfigError(f"--jobs must be >= 1; got {jobs}")
    if batch and jobs != 1:
        raise ConfigError(f"--batch runs the seeds of a method together in this process; it does not combine with --jobs {jobs}")
    if stress_samples is not None and stress_samples < 0:
        raise ConfigError(f"--stress-samples must be >= 0; got {stress_samples}")
    overrides = dict(overrides or {})
    registry.import_plugins(list(imports))
    # fail now, not in every run, on a bad name or override or a size past the limits
    io.check_run_sizes(registry.load(scenario, **overrides).config)
    folders = [matrix_folder(runs, scenario, m, s, tag) for m in methods for s in seeds]
    todo = [(m, s, f) for (m, s), f in zip([(m, s) for m in methods for s in seeds], folders) if not RunFolder(f).is_finished()]
    t_end = None if deadline_s is None else time.monotonic() + deadline_s

    if batch:
        for method in methods:
            mine = [(s, f) for m, s, f in todo if m == method]
            if not mine:
                continue
            if t_end is not None and time.monotonic() > t_end:
                log(f"deadline reached: the batch of {method} not started")
                break
            t0 = time.perf_counter()
            run_batch(
                scenario,
                [f for _, f in mine],
                [s for s, _ in mine],
                method=method,
                overrides=overrides,
                record=record,
                imports=imports,
                log=log,
            )
            log(f"  {method}: {len(mine)} runs done in {time.perf_counter() - t0:.1f} s")
    elif jobs == 1:
        for method, seed, folder in todo:
            if t_end is not None and time.monotonic() > t_end:
                log(f"deadline reached: {len(todo)} runs not started")
                break
            log(f"run {scenario} {method} seed {seed} -> {folder}")
            t0 = time.perf_counter()
            run_scenario(scenario, folder, method=method, seed=seed, overrides=overrides, resume=True, record=record, imports=imports)
            log(f"  done in {time.perf_counter() - t0:.1f} s")
    else:
        _run_parallel(scenario, todo, overrides, imports, jobs, t_end, log)

    if stress_samples != 0:
        for folder in folders:
            rf = RunFolder(folder)
            if not rf.is_finished():
                continue
            n = _stress_samples(rf, stress_samples)
            if not _stress_done(rf, n):
                if t_end is not None and time.monotonic() > t_end:
                    log("deadline reached before every stress test")
                    break
                log(f"stress test {folder} ({n} samples)")
                stress_test_run(folder, samples=n)
    return folders


def _run_parallel(scenario, todo, overrides, imports, jobs, t_end, log) -> None:
    env = {**os.environ, "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()}
    env.setdefault("OMP_NUM_THREADS", "1")
    pending = list(todo)
    running: list[tuple[subprocess.Popen, Path]] = []
    failed = []
    # the runs are in their own sessions (a terminal's Ctrl-C reaches them once, through us; a closed
    # terminal's SIGHUP not at all): SIGTERM or SIGHUP to the matrix stops them with Ctrl-C (they
    # checkpoint and exit), and the matrix waits for them, so none is left running
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {sig: signal.signal(sig, _raise_terminated) for sig in _STOP_SIGNALS}
        if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:  # e.g. `matrix ... &` from a script: the runs
            # would inherit the ignored SIGINT and could not be stopped with it (a handler, unlike SIG_IGN, is not inherited)
            previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        while pending or running:
            while pending and len(running) < jobs and (t_end is None or time.monotonic() < t_end):
                method, seed, folder = pending.pop(0)
                folder.parent.mkdir(parents=True, exist_ok=True)
                logf = open(folder.parent / f"{folder.name}.log", "ab")  # noqa: SIM115 - closed when the process ends
                proc = subprocess.Popen(
                    _run_command(scenario, method, seed, folder, overrides, imports),
                    stdout=logf,
                    stderr=subprocess.STDOUT,
                    env=env,
                    start_new_session=True,
                )
                logf.close()
                running.append((proc, folder))
                log(f"started {scenario} {method} seed {seed} (pid {proc.pid}) -> {folder}")
            if t_end is not None and time.monotonic() >= t_end and running:
                log(f"deadline reached: interrupting {len(running)} runs (they resume from their checkpoints)")
                for proc, _ in running:
                    os.killpg(proc.pid, signal.SIGINT)
                for proc, _ in running:
                    try:
                        proc.wait(timeout=30)
                    except subprocess.TimeoutExpired:
                        os.killpg(proc.pid, signal.SIGKILL)
                return
            time.sleep(0.5)
            for proc, folder in list(running):
                if proc.poll() is not None:
                    running.remove((proc, folder))
                    if proc.returncode != 0:
                        failed.append(folder)
                    log(f"finished {folder} (exit {proc.returncode})")
            if t_end is not None and time.monotonic() >= t_end and not running:
                break
    except KeyboardInterrupt:
        _stop(running, signal.SIGINT)  # passed on, and waited for: no run outlives the matrix
        raise
    except _Terminated as exc:
        for sig in _STOP_SIGNALS if previous else ():  # a second signal (a hang-up is often repeated) must not cut the stopping short
            signal.signal(sig, signal.SIG_IGN)
        with contextlib.suppress(OSError):  # after a hang-up the terminal may be gone
            log(f"{signal.Signals(exc.signum).name}: stopping {len(running)} runs (they resume from their checkpoints)")
        _stop(running, signal.SIGINT)
        raise SystemExit(128 + exc.signum) from None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if failed:
        raise RunDirError(f"{len(failed)} runs failed; see their logs: {', '.join(str(f.parent / (f.name + '.log')) for f in failed)}")


#: signals that stop a matrix's runs before the matrix ends (SIGHUP: a closed terminal or ssh session)
_STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class _Terminated(BaseException):
    """SIGTERM or SIGHUP arrived while the matrix's runs were going."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _raise_terminated(signum, frame):
    raise _Terminated(signum)


def _stop(running, sig, timeout: float = 30.0) -> None:
    """Send ``sig`` to every running run's process group and wait for them (SIGKILL after ``timeout``)."""
    for proc, _ in running:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
    for proc, _ in running:
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


# -- reading runs back ---------------------------------------------------------------------------
@dataclasses.dataclass
class RunRecord:
    """One finished run as the tables see it."""

    folder: Path
    scenario: str
    method: str
    seed: int
    summary: dict[str, Any]
    history: dict[str, np.ndarray]
    stress: dict[str, Any] | None
    validation: dict[str, Any] | None
    estimate: dict[str, Any] | None
    #: a search plan's uncovered arena, initial and repaired (``{"initial_uncovered", "uncovered"}``),
    #: filled by :func:`mjx_robust.paper.coverage.add_coverage` for the claims; None until then
    coverage: dict[str, Any] | None = None

    @property
    def device(self) -> str:
        d = self.summary.get("device", {})
        return f"{d.get('kind', '?')} ({d.get('host', '?')})"

    def row(self) -> dict[str, Any]:
        s = self.summary
        r: dict[str, Any] = {
            "method": self.method,
            "seed": self.seed,
            "device": self.device,
            "wall_time_s": s.get("wall_time_s"),
            "test_cost_mean": s["final"].get("test_cost_mean"),
            "test_cost_max": s["final"].get("test_cost_max"),
            "predicted_worst": s["predicted_failure_costs"].get("max"),
        }
        if self.stress:
            obs = self.stress["observed"]
            r.update(
                {
                    "observed_mean": obs.get("mean"),
                    "observed_q50": obs.get("q50"),
                    "observed_q99": obs.get("q99"),
                    "observed_worst": obs.get("max"),
                    "p_worse_than_predicted": self.stress.get("p_worse_than_predicted"),
                    "failure_rate": self.stress.get("failure_rate"),
                    "failure_rate_ci95": self.stress.get("failure_rate_ci95"),
                    "stress_samples": self.stress.get("samples"),
                    "stress_device": (self.stress.get("device") or {}).get("kind"),
                }
            )
        if self.estimate and self.estimate.get("p") is not None:
            r["estimate"] = self.estimate["p"]
            r["estimate_ci95"] = self.estimate.get("interval")
            r["estimate_method"] = self.estimate.get("method")
        return r


def _finished_folders(paths: Iterable[str | os.PathLike]) -> list[Path]:
    out = []
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise RunDirError(f"{p} does not exist")
        out.extend(io.finished_folders(p))  # at most MAX_FOLDER_DEPTH deep, links not followed
    return out


def collect(paths: Iterable[str | os.PathLike]) -> list[RunRecord]:
    """Every finished run in ``paths`` (run folders, or folders searched recursively), sorted."""
    records = []
    for folder in _finished_folders(paths):
        rf = RunFolder(folder)
        summary = rf.read_summary()
        extras = {}
        for name, path in (("stress", rf.stress), ("validation", rf.validation), ("estimate", rf.estimate)):
            extras[name] = io.read_json(path) if path.exists() else None
        _check_contents(rf, summary, extras)
        records.append(
            RunRecord(
                folder=folder,
                scenario=summary["scenario"],
                method=summary["method"],
                seed=int(summary["seed"]),
                summary=summary,
                history=rf.read_history(),
                **extras,
            )
        )
    order = {m: i for i, m in enumerate(METHODS)}
    records.sort(key=lambda r: (r.scenario, str(r.folder.parent), order.get(r.method, 99), r.seed))
    if not records:
        raise RunDirError(f"no finished runs under {', '.join(str(p) for p in paths)}")
    return records


def _is_number(v: Any) -> bool:
    return v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))  # null: a non-finite number


def _check_contents(rf: RunFolder, summary: Mapping[str, Any], extras: Mapping[str, Any]) -> None:
    """The JSON a report and a plot read has the types they use (valid JSON with the wrong contents
    is a RunDirError naming the file and the key, not a traceback)."""

    def need(where: Path, data: Mapping[str, Any], key: str, kind: str, optional: bool = False) -> None:
        if key not in data:
            if optional:
                return
            raise RunDirError(f"{where} lacks {key!r}: not a complete mjx_robust file")
        v = data[key]
        ok = {
            "object": isinstance(v, Mapping),
            "number": _is_number(v),
            "pair": isinstance(v, list) and len(v) == 2 and all(_is_number(x) for x in v),
            "numbers": isinstance(v, list) and all(_is_number(x) for x in v),
        }[kind]
        if not ok:
            shown = repr(v) if len(repr(v)) < 60 else repr(v)[:57] + "..."
            raise RunDirError(f"{where}: {key} must be a {_KINDS[kind]}, not {shown}")

    need(rf.summary, summary, "predicted_failure_costs", "object")
    need(rf.summary, summary, "device", "object", optional=True)
    for key in ("wall_time_s",):
        need(rf.summary, summary, key, "number", optional=True)
    for key in summary["final"]:
        need(rf.summary, summary["final"], key, "number")
    for key in ("min", "mean", "max"):
        need(rf.summary, summary["predicted_failure_costs"], key, "number", optional=True)
    stress = extras.get("stress")
    if stress is not None:
        need(rf.stress, stress, "observed", "object")
        need(rf.stress, stress, "device", "object", optional=True)
        for key in ("p_worse_than_predicted", "failure_rate", "samples"):
            need(rf.stress, stress, key, "number", optional=True)
        need(rf.stress, stress, "failure_rate_ci95", "pair", optional=True)
        for key in ("mean", "q50", "q99", "max"):
            need(rf.stress, stress["observed"], key, "number", optional=True)
        if "histogram" in stress:
            need(rf.stress, stress, "histogram", "object")
            for key in ("edges", "after"):
                need(rf.stress, stress["histogram"], key, "numbers")
            need(rf.stress, stress["histogram"], "before", "numbers", optional=True)
            h = stress["histogram"]
            if len(h["edges"]) != len(h["after"]) + 1 or ("before" in h and len(h["before"]) != len(h["after"])):
                raise RunDirError(f"{rf.stress}: histogram has {len(h['edges'])} edges for {len(h['after'])} bins")
    estimate = extras.get("estimate")
    if estimate is not None:
        need(rf.estimate, estimate, "p", "number", optional=True)
        if estimate.get("interval") is not None:
            need(rf.estimate, estimate, "interval", "pair")


_KINDS = {"object": "JSON object", "number": "number", "pair": "pair of numbers [low, high]", "numbers": "list of numbers"}


def check_figure_path(path: str | os.PathLike, what: str = "--out") -> Path:
    """``path`` names a figure format matplotlib writes (by its suffix), else a ConfigError (before any work)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    formats = Figure().canvas.get_supported_filetypes()
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in formats:
        raise ConfigError(
            f"{what} {path}: unknown figure format {('.' + suffix) if suffix else '(no suffix)'}; use one of {', '.join('.' + f for f in sorted(formats))}"
        )
    return io.check_user_output(path, what)  # never a link, a device or a run folder's own file


def aggregate(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per method: mean, min and max over seeds of every numeric column."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        sel = [r for r in rows if r["method"] == method]
        agg = {}
        for key in sel[0]:
            vals = [r.get(key) for r in sel]
            if key != "seed" and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
                arr = np.asarray(vals, dtype=float)
                agg[key] = {"mean": float(arr.mean()), "min": float(arr.min()), "max": float(arr.max()), "n": len(vals)}
        out[method] = agg
    return out


COLUMNS = [
    ("method", "method", "{}"),
    ("seed", "seed", "{}"),
    ("test_cost_mean", "test mean", "{:.4g}"),
    ("predicted_worst", "pred. worst", "{:.4g}"),
    ("observed_q99", "obs. q99", "{:.4g}"),
    ("observed_worst", "obs. worst", "{:.4g}"),
    ("p_worse_than_predicted", "P(obs>pred)", "{:.4g}"),
    ("failure_rate", "fail rate", "{:.4g}"),
    ("estimate", "P(fail) est.", "{:.3g}"),
    ("wall_time_s", "wall s", "{:.1f}"),
    ("device", "device", "{}"),
]


def _fmt(value, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    try:
        return spec.format(value)
    except (ValueError, TypeError):
        return str(value)


def markdown_table(records: Sequence[RunRecord], title: str | None = None) -> str:
    """Per-run rows and per-method aggregates of one scenario (or one matrix) as markdown."""
    rows = [r.row() for r in records]
    lines = [f"### {title}", ""] if title else []
    lines.append("| " + " | ".join(c[1] for c in COLUMNS) + " |")
    lines.append("|" + "---|" * len(COLUMNS))
    for r in rows:
        cells = [_fmt(r.get(k), spec) for k, _, spec in COLUMNS]
        for key in ("failure_rate", "estimate"):
            if r.get(f"{key}_ci95"):
                lo, hi = r[f"{key}_ci95"]
                cells[[c[0] for c in COLUMNS].index(key)] += f" [{lo:.2g}, {hi:.2g}]"
        if r.get("estimate_method"):
            cells[[c[0] for c in COLUMNS].index("estimate")] += f" ({r['estimate_method']})"
        lines.append("| " + " | ".join(cells) + " |")
    keys = [c for c in COLUMNS if c[0] not in ("method", "seed", "device")]
    lines += ["", "Per method, mean over seeds [min, max]:", ""]
    lines.append("| method | runs | " + " | ".join(c[1] for c in keys) + " |")
    lines.append("|---|---|" + "---|" * len(keys))
    for method, agg in aggregate(rows).items():
        n = sum(1 for r in rows if r["method"] == method)
        cells = []
        for key, _, spec in keys:
            a = agg.get(key)
            cells.append("-" if a is None else f"{_fmt(a['mean'], spec)} [{_fmt(a['min'], spec)}, {_fmt(a['max'], spec)}]")
        lines.append(f"| {method} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _groups(records: Sequence[RunRecord]) -> dict[str, list[RunRecord]]:
    """Records by matrix (the folder holding the method-seed folders), in order; two matrices of one
    name in different places (``a/grid-14``, ``b/grid-14``) are told apart by their parent's name."""
    parents: dict[str, set[Path]] = {}
    for r in records:
        parents.setdefault(r.folder.parent.name, set()).add(r.folder.parent)
    out: dict[str, list[RunRecord]] = {}
    for r in records:
        name = r.folder.parent.name
        key = name if len(parents[name]) == 1 else f"{r.folder.parent.parent.name}/{name}"
        out.setdefault(key, []).append(r)
    return out


def expected_runs(
    scenarios: Sequence[str], methods: Sequence[str] = MATRIX_METHODS, seeds: Sequence[int] = MATRIX_SEEDS
) -> list[tuple[str, str, int]]:
    """The (scenario, method, seed) a complete experiment has."""
    return [(s, m, k) for s in scenarios for m in methods for k in seeds]


#: why the toolkit's repair settings depart from the paper's Algorithm 1 (config.paper_settings() restores it)
_CORE_REASONS = {
    "repair_objective": "the paper's repair target (mean cost over the predicted failures) lets a design trade "
    "a few predicted failures for an average-case gain; robust adds fresh prior samples and a failure-rate term",
    "select": "the paper returns the final chain with the best tempered posterior; validation returns the best "
    "design on held-out prior samples, never worse than the initial one",
    "adapt_step_size": "the paper keeps tau fixed; the design chains adapt it toward the target acceptance",
    "quench_monotone": "the paper takes every quench / gradient step; monotone keeps a step only if it does not lower the log-density",
}
#: settings that exist only with a toolkit setting (no paper value): {key: (needed when, the paper's counterpart)}
_CORE_EXTRAS = {
    "repair_prior_samples": ("repair_objective", "none: the paper repairs against the predicted failures only"),
    "validation_samples": ("select", "none: the paper has no held-out validation set"),
}


def _shown(v: Any) -> str:
    return f"`{v}`" if not isinstance(v, float) else f"`{v:g}`"


def departures_markdown(scenario_names: Sequence[str]) -> str:
    """The section "Where our defaults differ from the paper" for these scenarios: the core's repair
    settings against :func:`mjx_robust.config.paper_settings` (one row per setting, shared by every
    scenario; the scenarios' own sample counts in it), then each scenario's ``paper_departures``."""
    paper = paper_settings()
    specs, unknown = {}, []
    for name in dict.fromkeys(scenario_names):
        try:
            specs[name] = registry.spec(name)
        except Exception:  # noqa: BLE001 - an unregistered scenario (a plugin not imported): said so
            unknown.append(name)
    configs = {name: RunConfig().replace(**dict(sp.run)) for name, sp in specs.items()}

    def values(key: str) -> str:
        by: dict[str, list[str]] = {}
        for name, c in configs.items():
            by.setdefault(_shown(getattr(c, key)), []).append(name)
        if len(by) == 1:
            return next(iter(by)) + " (every scenario)"
        return "; ".join(f"{v}: {', '.join(names)}" for v, names in by.items())

    lines = [
        "## Where our defaults differ from the paper",
        "",
        "Generated from `config.paper_settings()` and the scenario specs (`paper_departures`). The paper-exact runs "
        "pass the paper's values with `--set` (the repair settings: " + ", ".join(f"`{k}={v}`" for k, v in paper.items()) + ").",
        "",
        "The repair (every scenario):",
        "",
        "| setting | ours | the paper's | why |",
        "|---|---|---|---|",
    ]
    for key, paper_value in paper.items():
        if any(getattr(c, key) != paper_value for c in configs.values()):
            lines.append(f"| `{key}` | {values(key)} | {_shown(paper_value)} | {_CORE_REASONS.get(key, 'a toolkit default')} |")
    for key, (needs, counterpart) in _CORE_EXTRAS.items():
        if key not in paper and needs in paper and any(getattr(c, needs) != paper[needs] for c in configs.values()):
            lines.append(f"| `{key}` | {values(key)} | {counterpart} | used by `{needs}={getattr(RunConfig(), needs)}` |")
    lines += ["", "Each scenario:", "", "| scenario | setting | ours | the paper's | why |", "|---|---|---|---|---|"]
    for name, sp in specs.items():
        leaves = fields_of(sp.params)
        for key, (paper_value, why) in sp.paper_departures.items():
            if key in RunConfig.field_names():
                ours = getattr(configs[name], key)
            else:
                hits = [k for k in leaves if k == key or k.endswith("." + key)]
                ours = leaves[hits[0]][1] if hits else "?"
            lines.append(f"| {name} | `{key}` | {_shown(ours)} | {_shown(paper_value)} | {why} |")
    lines += [f"| {name} | - | - | - | not a registered scenario here: its defaults are not known |" for name in unknown]
    return "\n".join(lines) + "\n"


def report_figures(records: Sequence[RunRecord], out_dir: str | os.PathLike, link_base: str | os.PathLike | None = None) -> dict[str, str]:
    """The training curves and the stress histograms of each matrix as PNGs in ``out_dir``; returns
    ``{MATRIX:curves|histograms: path}`` (paths relative to ``link_base``, e.g. the report's folder)."""
    out_dir = Path(out_dir)
    base = Path(link_base) if link_base is not None else None
    figures = {}
    for group, recs in _groups(records).items():
        stem = group.replace("/", "_")
        made = {}
        if any("test_cost_mean" in r.history for r in recs):
            made["curves"] = plot_curves(recs, out_dir / f"{stem}_curves.png")
        if any(r.stress and "histogram" in r.stress for r in recs):
            made["histograms"] = plot_histograms(recs, out_dir / f"{stem}_histograms.png")
        for label, path in made.items():
            figures[f"{group}:{label}"] = str(os.path.relpath(path, base) if base is not None else path)
    return figures


def _runs_section(records: Sequence[RunRecord], expected: Sequence[tuple[str, str, int]], reasons: Mapping[str, str]) -> list[str]:
    """Which expected runs are here, per settings variant (each variant is its own matrix), and why the others are not.

    A reason is looked up as ``VARIANT|SCENARIO/METHOD-sSEED``, then ``SCENARIO/METHOD-sSEED``, then
    ``VARIANT|SCENARIO``, then ``SCENARIO``; else "not run". ``VARIANT`` is ``paper`` (the paper's
    settings) or ``toolkit`` (any other: the defaults)."""
    have: dict[str, set] = {}
    for r in records:
        have.setdefault(settings_variant(r.summary.get("config")), set()).add((r.scenario, r.method, r.seed))
    variants = sorted(have, key=lambda k: (k != "paper settings", k)) or ["(none)"]
    lines = ["## Runs", ""]
    for v in variants:
        n = len([e for e in expected if e in have.get(v, set())])
        lines.append(f"- {v}: {n} of {len(expected)} expected runs are here.")
    for v in variants:
        missing = [e for e in expected if e not in have.get(v, set())]
        if not missing:
            continue
        lines += ["", f"Missing, {v}:", "", "| missing run | reason |", "|---|---|"]
        for s, m, k in missing:
            label = f"{s}/{m}-s{k}"
            short = "paper" if v == "paper settings" else "toolkit"
            reason = reasons.get(f"{short}|{label}") or reasons.get(label) or reasons.get(f"{short}|{s}") or reasons.get(s) or "not run"
            lines.append(f"| {label} | {reason} |")
    lines.append("")
    return lines


def markdown_report(
    records: Sequence[RunRecord],
    *,
    title: str = "Results",
    figures: Mapping[str, str] | None = None,
    sections: Sequence[str] = (),
    expected: Sequence[tuple[str, str, int]] | None = None,
    missing_reasons: Mapping[str, str] | None = None,
) -> str:
    """A report: ``sections`` (markdown, e.g. the paper's claims tables of
    :func:`mjx_robust.paper.report.claims_markdown`), which expected runs are missing and why, then
    one section per matrix with its table, its figures and the runs it used."""
    lines = [f"# {title}", "", "Generated by `mjx-robust report` from the run folders listed under each table.", ""]
    lines += list(sections)
    if expected is not None:
        lines += _runs_section(records, expected, missing_reasons or {})
    for name, group in _groups(records).items():
        scen = group[0].scenario
        lines += [f"## {name} ({scen})", ""]
        cfg = group[0].summary.get("config", {})
        budget = ", ".join(f"{k} {cfg.get(k)}" for k in ("rounds", "substeps", "n_designs", "n_failures") if k in cfg)
        lines += [f"Failure: {group[0].summary.get('failure', 'J >= failure level')}. Budget: {budget}.", ""]
        lines.append(markdown_table(group))
        for label, path in (figures or {}).items():
            if label.startswith(name + ":"):
                lines += [f"![{label}]({path})", ""]
        if figures and any(r.stress for r in group) and not any(r.stress and "histogram" in r.stress for r in group):
            lines += ["No histogram in these stress tests (written before histograms were kept): only the numbers above.", ""]
        lines += ["Runs:", ""] + [f"- `{r.folder}`" for r in group] + [""]
    return "\n".join(lines)


# -- figures ------------------------------------------------------------------------------------
COLOURS = {"mala": "tab:orange", "rmh": "tab:blue", "gd": "tab:green", "dr": "tab:gray"}


def _panels(n: int):
    """A figure with ``n`` panels side by side (matplotlib without a display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(1, n, figsize=(5.0 * n, 3.6), squeeze=False)


def _save(fig, out: str | os.PathLike) -> Path:
    """Draw ``fig`` in memory, then write it like every run file (atomically: a full disk leaves
    no partial figure, and an older figure at ``out`` stays)."""
    import matplotlib.pyplot as plt

    out = Path(out)
    buf = BytesIO()
    try:
        fig.tight_layout()
        fig.savefig(buf, format=out.suffix.lstrip(".").lower() or None, dpi=110)
    finally:
        plt.close(fig)
    io.atomic_write_bytes(out, buf.getvalue(), links=False)
    return out


def _curves(records: Sequence[RunRecord], metric: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    by_method: dict[str, list[np.ndarray]] = {}
    for r in records:
        if metric in r.history:
            by_method.setdefault(r.method, []).append(np.asarray(r.history[metric], dtype=float))
    out = {}
    for method, curves in by_method.items():
        n = min(len(c) for c in curves)
        out[method] = (np.arange(1, n + 1), np.stack([c[:n] for c in curves]))
    return out


def plot_curves(
    records: Sequence[RunRecord], out: str | os.PathLike, metric: str = "test_cost_mean", log_scale: bool | None = None
) -> Path:
    """Training curves, one panel per matrix: mean over seeds with the min/max band, per method (PNG)."""
    check_figure_path(out)
    if not any(metric in r.history for r in records):
        known = sorted({k for r in records for k in r.history})
        raise ConfigError(f"no run has the metric {metric!r} in its history; known: {', '.join(known) or '(no history)'}")
    groups = _groups(records)
    fig, axes = _panels(len(groups))
    for ax, (name, group) in zip(axes[0], groups.items()):
        for method, (rounds, values) in _curves(group, metric).items():
            mean = np.nanmean(values, axis=0)
            colour = COLOURS.get(method)
            ax.plot(rounds, mean, color=colour, label=f"{method} ({values.shape[0]} seeds)")
            ax.fill_between(rounds, np.nanmin(values, axis=0), np.nanmax(values, axis=0), color=colour, alpha=0.2, linewidth=0)
        ax.set_title(name)
        ax.set_xlabel("round")
        ax.set_ylabel(metric.replace("_", " "))
        positive = all(np.all(v[1] > 0) for v in _curves(group, metric).values())
        if log_scale or (log_scale is None and positive):
            ax.set_yscale("log")
        ax.legend(fontsize=8)
    return _save(fig, out)


def plot_histograms(records: Sequence[RunRecord], out: str | os.PathLike) -> Path:
    """Stress-test cost histograms of the initial design (one per seed) and the repaired design, per run of
    each matrix, with each run's predicted worst cost as a dashed line (PNG)."""
    check_figure_path(out, "--histograms")
    groups = {k: [r for r in g if r.stress and "histogram" in r.stress] for k, g in _groups(records).items()}
    groups = {k: g for k, g in groups.items() if g}
    if not groups:
        raise RunDirError("no stress test with a histogram among these runs (run `mjx-robust stress-test` first)")
    fig, axes = _panels(len(groups))
    for ax, (name, group) in zip(axes[0], groups.items()):
        before_seeds: set[int] = set()
        for r in group:
            h = r.stress["histogram"]
            edges = np.asarray(h["edges"], dtype=float)
            centres = 0.5 * (edges[1:] + edges[:-1])
            if "before" in h and r.seed not in before_seeds:  # the initial design is the same for every method of a seed
                label = "initial design" if not before_seeds else None
                ax.step(centres, np.asarray(h["before"]) / max(1, sum(h["before"])), where="mid", color="black", alpha=0.6, label=label)
                before_seeds.add(r.seed)
            ax.step(
                centres,
                np.asarray(h["after"]) / max(1, sum(h["after"])),
                where="mid",
                color=COLOURS.get(r.method),
                alpha=0.7,
                label=f"{r.method} s{r.seed}",
            )
            pred = (r.stress.get("predicted") or {}).get("max")  # the paper's red: the cost on the predicted failures
            if isinstance(pred, (int, float)) and math.isfinite(pred):
                ax.axvline(pred, color=COLOURS.get(r.method), linestyle="--", linewidth=0.8, alpha=0.8)
        level = group[0].stress.get("failure_level")
        if level is not None:
            ax.axvline(level, color="red", linestyle=":", label="failure level")
        ax.set_yscale("log")
        ax.set_title(name)
        ax.set_xlabel("cost J on prior samples (dashed: each run's predicted worst)")
        ax.set_ylabel("fraction")
        ax.legend(fontsize=6, ncol=2)
    return _save(fig, out)


def reproduce(
    scenario_names: Sequence[str],
    *,
    methods: Sequence[str] | str = MATRIX_METHODS,
    seeds: Sequence[int] | str = MATRIX_SEEDS,
    runs: str | os.PathLike = "runs",
    out: str | os.PathLike | None = None,
    overrides: Mapping[str, Any] | None = None,
    quick: bool = False,
    stress_samples: int | None = None,
    jobs: int = 1,
    title: str = "Results",
    imports: Sequence[str] = (),
    log: Log = print,
) -> Path:
    """``mjx-robust reproduce``: an experiment end to end: the matrix of each scenario
    (:func:`run_matrix`), its stress tests, the curves and histograms (:func:`report_figures`)
    and a markdown report in ``out`` (default ``RUNS/report``, ``RUNS/report-quick``); returns the report's path.

    ``stress_samples`` None: each run's own, as in :func:`run_matrix`. ``quick`` runs each
    scenario at its tiny smoke size in ``RUNS/SCENARIO-quick`` (``QUICK_STRESS_SAMPLES`` stress
    samples unless its smoke size says), to see the whole pipeline work before a full run.
    """
    out = Path(runs) / ("report-quick" if quick else "report") if out is None else Path(out)
    folders = []
    for name in scenario_names:
        spec = registry.spec(name)
        extra = {k: v for k, v in spec.smoke.items() if k != "method"} if quick else {}
        extra.update(overrides or {})
        n = stress_samples
        if n is None and quick and "stress_samples" not in extra:
            n = QUICK_STRESS_SAMPLES
        folders += run_matrix(
            name,
            methods,
            seeds,
            runs=runs,
            tag="quick" if quick else "",
            overrides=extra,
            stress_samples=n,
            jobs=jobs,
            imports=imports,
            log=log,
        )
    records = collect([f for f in folders if RunFolder(f).is_finished()])
    figures = report_figures(records, out, link_base=out)
    report = out / "REPORT.md"
    io.atomic_write_bytes(report, markdown_report(records, title=title, figures=figures).encode())
    log(f"wrote {report}")
    return report
