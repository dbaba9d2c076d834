#!/usr/bin/env python3
"""The GPU campaign: the paper's matrix built over many bounded GPU jobs, each resuming what the last left.

    python scripts/campaign.py plan [--variant defaults|paper] [--runs DIR] [--json]
    python scripts/campaign.py next --seconds 540 --runs DIR [--card-gib 80] [--json]
    python scripts/campaign.py pack --runs DIR [--out benchmarks/campaign] [--max-files 8] [--max-mib 16]
    python scripts/campaign.py unpack --runs DIR [ARCHIVE ...]
    python scripts/campaign.py measure --log FILE -- mjx-robust matrix SCENARIO ...

- ``plan`` lists every expected run of a settings variant (``mjx-robust report --expect paper``'s
  set: :func:`mjx_robust.experiments.expected_runs` of the paper's scenarios with the matrix's methods
  and seeds) as finished, partial (its checkpoint's round of K) or missing, whether a finished run
  has its stress test at the run's own size and, for push-franka, its CPU MuJoCo validation. It
  reads the committed archives (:data:`ARCHIVES` and the campaign folder's ``campaign-*.tar.gz``)
  member by member, without unpacking them, or a runs folder (``--runs``). Where several copies of a
  run exist, the one furthest along counts (finished; then a partial copy the code can resume before
  one it cannot; then rounds done, its stress test and validation; the first copy on a tie). A run
  whose recorded configuration or parameters differ from what the code builds now is marked stale:
  ``mjx-robust matrix`` refuses to resume or report it, so ``next`` leaves it alone.
- ``next`` turns the plan into one GPU job's command lines: one ``mjx-robust matrix SCENARIO --methods M
  --seeds ... --batch`` process per scenario and method (runs to resume first, then runs that only
  lack their stress test, then new ones), each with a GPU memory cap
  (``XLA_PYTHON_CLIENT_MEM_FRACTION``) from the measured peaks in the campaign folder's
  ``memory.jsonl`` or, where none is measured, from :data:`MEMORY_GUESSES` (said so in the output),
  as many as the card's memory holds; each under ``timeout -s INT`` so that its rounds stop at a round
  boundary (the checkpoint of the last finished round stays) before the job's time is up, and with
  ``--deadline-s`` so that no stress test starts that cannot finish. Finished push-franka runs
  without a CPU MuJoCo validation get a ``mjx-robust validate`` line on the host's CPU cores.
- ``pack`` tars the run folders of a runs directory (finished ones and those with a checkpoint; no
  recordings) into at most ``--max-files`` files of at most ``--max-mib`` MiB, split by scenario and
  then by size, each written atomically; files of an earlier pack that this one did not write are
  removed after the new ones are in place. The archives are byte-identical for identical run folders
  (sorted members, fixed times), so an unchanged scenario's file does not change. It prints how many
  runs are finished and partial and the GPU seconds of each (``wall_time_s`` of its summary, or the
  checkpoint's ``elapsed``).
- ``unpack`` merges archives into a runs directory, each run at ``RUNS/SCENARIO[-paper]/METHOD-sSEED``
  (what ``mjx-robust matrix --runs RUNS [--tag paper]`` uses): a later archive's copy of a run (or
  the archive's against the folder's own) replaces it only if it is further along; a folder is
  replaced whole (written beside it, then renamed). ``--drop-stale`` leaves out the partial copies
  the code cannot resume, so that those runs start again.
- ``measure`` runs ``mjx-robust ARGS`` in this process and appends one JSON line to ``--log``: the
  command, its exit status, its seconds and the device's peak memory in use (JAX's memory stats;
  none on a CPU), or that it ran out of memory under its cap. ``next`` reads these lines.

``scripts/gpu_matrix.sh`` runs the job: unpack, ``next``'s commands, pack into ``$OUT``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import gzip
import io
import json
import math
import os
import shlex
import shutil
import signal
import statistics
import sys
import tarfile
import time
import zipfile
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from mjx_robust.config import MATRIX_METHODS, MATRIX_SEEDS, RunConfig, as_dict, config_defaults, paper_settings, settings_variant  # noqa: E402
from mjx_robust.errors import MjxRobustError  # noqa: E402
from mjx_robust.paper.claims import PAPER_SCENARIOS  # noqa: E402
from mjx_robust.runfolder import KNOWN_FILES, LOCK_FILE, atomic_write_bytes, fsync_dir, jsonable  # noqa: E402

__all__ = ["main", "read_versions", "merge_versions", "plan_rows", "next_job", "pack", "unpack", "ARCHIVES", "MEMORY_GUESSES"]

#: the committed archives of run folders, oldest first (a campaign archive comes after them)
ARCHIVES = ("benchmarks/claims/runs.tar.gz", "benchmarks/efficacy/runs.tar.gz", "benchmarks/paper/runs.tar.gz")
#: the campaign's own archive folder: ``campaign-*.tar.gz`` and ``memory.jsonl``
CAMPAIGN_DIR = "benchmarks/campaign"
ARCHIVE_PREFIX = "campaign-"
MEMORY_LOG = "memory.jsonl"
#: the files of a run folder that travel (every file a run writes but its recordings and lock)
PACKED = tuple(f for f in KNOWN_FILES if not f.endswith(".rrd") and f != LOCK_FILE)
VARIANTS = ("defaults", "paper")
GIB = 1 << 30

#: GPU memory of one ``matrix --batch`` process where no peak is measured yet (benchmarks/campaign/memory.jsonl):
#: (GiB for one seed, GiB for each further seed batched, what the guess rests on); on the safe side.
MEMORY_GUESSES: dict[str, tuple[float, float, str]] = {
    "search-6v10": (3.2, 1.0, "a process of one run capped at 4 % of an 80 GiB H100 (3.2 GiB) finished (benchmarks/efficacy/README.md)"),
    "search-12v20": (4.0, 1.5, "16 processes of one run each shared a 141 GiB H200 uncapped (benchmarks/efficacy/README.md)"),
    "grid-14": (3.2, 1.0, "not run on a GPU at the defaults; grid-57's one-run processes fit in 3.2 GiB"),
    "grid-57": (3.2, 1.0, "a process of one run capped at 3.2 GiB (4 % of an H100) finished (benchmarks/efficacy/README.md)"),
    "f16-gcas": (3.2, 1.0, "a process of one run capped at 3.2 GiB ran its rounds (benchmarks/efficacy/README.md)"),
    "formation-5": (6.0, 2.0, "one-run processes ran out of memory at 3.2 GiB with 4x the prior samples of today's defaults"),
    "formation-10": (8.0, 3.0, "as formation-5, twice the drones"),
    "push-franka": (12.0, 4.0, "no GPU round has finished yet (its first compile took more than 300 s: benchmarks/gpu/README.md)"),
}
DEFAULT_GUESS = (4.0, 2.0, "nothing known")
#: seconds per round of one run on a GPU where the archives hold no GPU run of the scenario:
#: (first round, compile included; each later round; where the figure comes from)
ROUND_FIGURES: dict[str, tuple[float | None, float | None, str]] = {
    "f16-gcas": (69.0, 3.8, "MALA alone on an H200 (benchmarks/gpu/README.md)"),
    "push-franka": (None, None, "its first round's compile did not finish in 300 s on an H200 (benchmarks/gpu/README.md)"),
}
#: seconds kept at the end of a process's window for its stress tests (no stress test starts later)
STRESS_RESERVE_S = {"push-franka": 120.0}
STRESS_RESERVE_DEFAULT_S = 60.0
#: seconds between a process's SIGINT and its SIGKILL (the checkpoint of the last round is written by then)
KILL_GRACE_S = 20
VALIDATE_SAMPLES = 1000


class CampaignError(MjxRobustError):
    """A campaign request that cannot be met (bad input, archives that do not fit their limits)."""


# -- copies of runs -----------------------------------------------------------------------------


@dataclasses.dataclass
class Version:
    """One copy of a run folder, in an archive or in a runs directory."""

    source: str  # the archive or folder it is in
    order: int  # its place among the sources (a tie goes to the lower)
    where: str  # its folder inside the source
    files: tuple[str, ...]  # the run files it holds
    request: dict[str, Any] | None = None
    summary: dict[str, Any] | None = None
    stress_samples: int | None = None
    next_round: int | None = None
    elapsed: float | None = None
    damaged: str | None = None
    resumable: bool = True  # False: a partial copy the code cannot resume (stale); set by merge_versions

    @property
    def record(self) -> dict[str, Any]:
        return self.summary if self.summary is not None else (self.request or {})

    @property
    def scenario(self) -> str | None:
        return self.record.get("scenario")

    @property
    def method(self) -> str | None:
        return self.record.get("method") or (self.record.get("config") or {}).get("method")

    @property
    def seed(self) -> int | None:
        seed = self.record.get("seed")
        return seed if isinstance(seed, int) and not isinstance(seed, bool) else None

    @property
    def config(self) -> dict[str, Any]:
        cfg = self.record.get("config")
        return cfg if isinstance(cfg, dict) else {}

    @property
    def state(self) -> str:
        if self.summary is not None:
            return "finished"
        if self.next_round is not None:
            return "partial"
        return "started"

    @property
    def rounds(self) -> int | None:
        k = self.config.get("rounds")
        return k if isinstance(k, int) else None

    @property
    def rounds_done(self) -> int:
        if self.state == "finished":
            return self.rounds or 0
        return self.next_round or 0

    @property
    def stress_wanted(self) -> int | None:
        n = self.config.get("stress_samples")
        return n if isinstance(n, int) else None

    @property
    def stress_ok(self) -> bool:
        return self.stress_samples is not None and self.stress_samples == self.stress_wanted

    @property
    def validated(self) -> bool:
        return "validation.json" in self.files

    @property
    def seconds(self) -> float | None:
        """GPU (or CPU) seconds the run has had: its summary's wall time, or the checkpoint's elapsed."""
        value = (self.summary or {}).get("wall_time_s") if self.summary is not None else self.elapsed
        return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None

    @property
    def device(self) -> str:
        dev = (self.summary or {}).get("device")
        if isinstance(dev, dict):
            return str(dev.get("kind") or dev.get("platform") or "?")
        return "?"

    @property
    def progress(self) -> tuple:
        """What "further along" compares: finished; then a partial copy the code can resume before one it
        cannot; rounds done, stress test at the run's size, stress samples, validated."""
        return (self.state == "finished", self.resumable, self.rounds_done, self.stress_ok, self.stress_samples or 0, self.validated)


def _checkpoint_numbers(data: bytes) -> tuple[int, float]:
    """``(next_round, elapsed)`` of a checkpoint's bytes (only those two arrays are read)."""
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        out = []
        for name in ("next_round", "elapsed"):
            with archive.open(f"{name}.npy") as fh:
                value = np.lib.format.read_array(fh, allow_pickle=False)
            if value.shape != () or value.dtype.kind not in "iuf":
                raise ValueError(f"{name} is not a number")
            out.append(value.item())
    return int(out[0]), float(out[1])


def _read_into(version: Version, name: str, data: bytes) -> None:
    try:
        if name == "run.json":
            version.request = json.loads(data)
        elif name == "summary.json":
            version.summary = json.loads(data)
        elif name == "stress_test.json":
            samples = json.loads(data).get("samples")
            version.stress_samples = samples if isinstance(samples, int) else None
        elif name == "checkpoint.npz":
            version.next_round, version.elapsed = _checkpoint_numbers(data)
    except (ValueError, KeyError, zipfile.BadZipFile, EOFError, AttributeError) as exc:
        version.damaged = f"{name}: {exc.__class__.__name__}: {exc}"


#: the files whose contents the plan reads (the others only count as present)
_READ = ("run.json", "summary.json", "stress_test.json", "checkpoint.npz")


def _member_run(name: str) -> tuple[str, str] | None:
    """``(run folder, file)`` of a tar member's name, if it names a run file safely."""
    parts = name.split("/")
    if len(parts) < 2 or name.startswith("/") or any(p in ("", ".", "..") for p in parts) or parts[-1] not in PACKED:
        return None
    return "/".join(parts[:-1]), parts[-1]


def _tar_versions(path: Path, order: int) -> list[Version]:
    """Every run folder in archive ``path`` (members read in the archive's order, nothing written to disk)."""
    found: dict[str, Version] = {}
    try:
        with tarfile.open(path, "r:*") as tf:
            for member in tf:
                hit = _member_run(member.name) if member.isfile() else None
                if hit is None:
                    continue
                folder, name = hit
                version = found.setdefault(folder, Version(str(path), order, folder, ()))
                version.files = (*version.files, name)
                if name in _READ:
                    fh = tf.extractfile(member)
                    _read_into(version, name, fh.read() if fh is not None else b"")
    except (OSError, tarfile.TarError, EOFError, zlib.error) as exc:
        raise CampaignError(f"{path} is not a readable tar archive ({exc.__class__.__name__}: {exc})") from exc
    return [v for v in found.values() if "run.json" in v.files or "summary.json" in v.files]


def _dir_versions(path: Path, order: int) -> list[Version]:
    """Every run folder under ``path`` (a folder holding ``run.json`` or ``summary.json``)."""
    out = []
    for dirpath, dirnames, filenames in os.walk(path):
        dirnames[:] = sorted(d for d in dirnames if not d.endswith((".unpack-new", ".unpack-old")))
        names = tuple(sorted(f for f in filenames if f in PACKED and Path(dirpath, f).is_file()))
        if "run.json" not in names and "summary.json" not in names:
            continue
        version = Version(str(path), order, os.path.relpath(dirpath, path), names)
        for name in names:
            if name in _READ:
                try:
                    _read_into(version, name, Path(dirpath, name).read_bytes())
                except OSError as exc:
                    version.damaged = f"{name}: {exc.strerror or exc}"
        out.append(version)
    return out


def default_sources(root: Path = ROOT, campaign_dir: str | os.PathLike = CAMPAIGN_DIR) -> list[Path]:
    """The committed archives, oldest first, then the campaign folder's archives (by name)."""
    sources = [root / a for a in ARCHIVES if (root / a).is_file()]
    camp = Path(campaign_dir) if Path(campaign_dir).is_absolute() else root / campaign_dir
    if camp.is_dir():
        sources += sorted(camp.glob(f"{ARCHIVE_PREFIX}*.tar.gz"))
    return sources


def read_versions(sources: Iterable[str | os.PathLike]) -> list[Version]:
    """Every copy of a run in ``sources`` (archives or runs folders), in their order."""
    versions = []
    for order, src in enumerate(sources):
        src = Path(src)
        if src.is_dir():
            versions += _dir_versions(src, order)
        elif src.is_file():
            versions += _tar_versions(src, order)
        else:
            raise CampaignError(f"{src} does not exist (an archive or a runs folder)")
    return versions


# -- variants and what the code builds now ---------------------------------------------------------

_LABELS: dict[str, str] = {}
_EXPECTED: dict[tuple, tuple[dict, dict]] = {}


def _default_label(scenario: str) -> str:
    """The settings label (:func:`mjx_robust.config.settings_variant`) of the scenario's defaults."""
    if scenario not in _LABELS:
        try:
            from mjx_robust import scenarios

            _LABELS[scenario] = settings_variant(RunConfig().replace(**dict(scenarios.spec(scenario).run)).to_dict())
        except MjxRobustError:  # a scenario of a plugin not imported here: the core's defaults
            _LABELS[scenario] = settings_variant(config_defaults())
    return _LABELS[scenario]


def variant_of(version: Version) -> str:
    """``defaults``, ``paper``, or ``other: LABEL`` (another settings variant)."""
    label = settings_variant(version.config)
    if label == "paper settings":
        return "paper"
    if version.scenario and label == _default_label(version.scenario):
        return "defaults"
    return f"other: {label}"


def run_key(version: Version) -> tuple[str, str, str, int] | None:
    if version.scenario is None or version.method is None or version.seed is None:
        return None
    return (variant_of(version), version.scenario, version.method, version.seed)


def merge_versions(versions: Sequence[Version], sets: Mapping[str, str] | None = None) -> dict[tuple, Version]:
    """Run key -> its copy furthest along (:attr:`Version.progress`; the first copy on a tie). A partial
    copy is resumable unless it is stale against what the code builds with ``sets``."""
    best: dict[tuple, Version] = {}
    for v in sorted(versions, key=lambda v: v.order):
        key = run_key(v)
        if key is None or v.damaged:
            continue
        if v.state == "partial" and key[0] in VARIANTS:
            v.resumable = stale_reason(v, key[0], dict(sets or {})) is None
        if key not in best or v.progress > best[key].progress:
            best[key] = v
    return best


def variant_overrides(variant: str, sets: Mapping[str, str]) -> dict[str, Any]:
    """The ``--set`` keys of a variant's runs: the paper's settings for ``paper``, then ``sets``."""
    base = dict(paper_settings()) if variant == "paper" else {}
    return {**base, **dict(sets)}


def _plain(value: Any) -> Any:
    return json.loads(json.dumps(jsonable(value)))


def expected_record(scenario: str, method: str, variant: str, sets: Mapping[str, str]) -> tuple[RunConfig, dict]:
    """``(config, params)`` that ``mjx-robust matrix SCENARIO --methods METHOD`` builds now for the variant."""
    key = (scenario, method, variant, tuple(sorted(sets.items())))
    if key not in _EXPECTED:
        from mjx_robust import scenarios

        item = scenarios.spec(scenario)
        run, params = scenarios.split_overrides(item, {**variant_overrides(variant, sets), "method": method})
        config = RunConfig().replace(**dict(item.run)).replace(**run)
        _EXPECTED[key] = (config, _plain(as_dict(params)))
    return _EXPECTED[key]


def stale_reason(version: Version, variant: str, sets: Mapping[str, str]) -> str | None:
    """Why ``mjx-robust matrix`` would refuse this copy (its configuration or parameters differ from what
    the code builds now, by the runner's own rule), or None."""
    from mjx_robust.runner import record_difference

    try:
        config, params = expected_record(version.scenario, version.method, variant, sets)
    except MjxRobustError as exc:
        return f"the code cannot build it ({exc})"
    for part in ("config", "params"):
        if not isinstance(version.record.get(part), dict):
            return f"its record lacks {part}"
    differs = record_difference(version.record, config, params)
    return None if differs is None else f"recorded with {differs.replace(', not ', ', the code now has ')}"


# -- plan -----------------------------------------------------------------------------------------


def expected_set(scenarios: Sequence[str], methods: Sequence[str], seeds: Sequence[int]) -> list[tuple[str, str, int]]:
    """The runs a complete experiment has: the definition ``mjx-robust report --expect paper`` uses."""
    from mjx_robust.experiments import expected_runs

    return expected_runs(scenarios, methods, seeds)


def plan_rows(
    versions: Sequence[Version],
    variant: str = "defaults",
    scenarios: Sequence[str] = PAPER_SCENARIOS,
    methods: Sequence[str] = MATRIX_METHODS,
    seeds: Sequence[int] = MATRIX_SEEDS,
    sets: Mapping[str, str] | None = None,
) -> list[dict[str, Any]]:
    """One row per expected run of ``variant``: its state (finished / partial / missing), round of K,
    stress test, validation (push-franka), seconds, where its copy is, and why it is stale if it is."""
    sets = dict(sets or {})
    best = merge_versions(versions, sets)
    rows = []
    for s, m, k in expected_set(scenarios, methods, seeds):
        v = best.get((variant, s, m, k))
        if v is not None and v.state == "started":
            v = None  # run.json only: nothing to resume
        row: dict[str, Any] = {"variant": variant, "scenario": s, "method": m, "seed": k, "state": "missing"}
        if v is None:
            config, _ = expected_record(s, m, variant, sets)
            row.update(round=0, rounds=config.rounds, stress=None, stress_wanted=config.stress_samples, seconds=None, device=None)
            row.update(source=None, stale=None)
        else:
            row.update(
                state=v.state,
                round=v.rounds_done,
                rounds=v.rounds,
                stress=v.stress_samples,
                stress_wanted=v.stress_wanted,
                seconds=v.seconds,
                device=v.device if v.state == "finished" else None,
                source=f"{_short(v.source)}:{v.where}",
                stale=stale_reason(v, variant, sets),
            )
        row["stress_ok"] = row["state"] == "finished" and row["stress"] is not None and row["stress"] == row["stress_wanted"]
        if s == "push-franka":
            row["validated"] = v is not None and v.validated
        rows.append(row)
    return rows


def _short(path: str) -> str:
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return path


def plan_counts(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    finished = [r for r in rows if r["state"] == "finished"]
    seconds = [r.get("seconds") for r in rows if isinstance(r.get("seconds"), (int, float))]
    return {
        "expected": len(rows),
        "finished": len(finished),
        "partial": sum(r["state"] == "partial" for r in rows),
        "missing": sum(r["state"] == "missing" for r in rows),
        "finished_without_stress_test": sum(not r["stress_ok"] for r in finished),
        "push_without_validation": sum(not r.get("validated", True) for r in finished),
        "stale": sum(bool(r.get("stale")) for r in rows),
        "recorded_seconds": round(sum(seconds), 1),
    }


def _cell_state(r: Mapping[str, Any]) -> str:
    if r["state"] == "partial":
        return f"partial {r['round']}/{r['rounds']}"
    return r["state"]


def plan_table(rows: Sequence[Mapping[str, Any]]) -> str:
    head = ("scenario", "method", "seed", "state", "stress", "validation", "seconds", "copy", "note")
    cells = []
    for r in rows:
        stress = "-"
        if r["state"] == "finished":
            stress = "ok" if r["stress_ok"] else (f"{r['stress']} of {r['stress_wanted']}" if r["stress"] is not None else "none")
        val = ("yes" if r["validated"] else "no") if "validated" in r and r["state"] == "finished" else "-"
        sec = f"{r['seconds']:.0f}" if isinstance(r.get("seconds"), (int, float)) else "-"
        note = f"stale: {r['stale']}" if r.get("stale") else ""
        cells.append((r["scenario"], r["method"], str(r["seed"]), _cell_state(r), stress, val, sec, r.get("source") or "-", note))
    widths = [max(len(c[i]) for c in [head, *cells]) for i in range(len(head) - 1)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)) + "  " + head[-1]]
    lines += ["  ".join(c.ljust(w) for c, w in zip(cell, widths)) + "  " + cell[-1] for cell in cells]
    return "\n".join(line.rstrip() for line in lines)


def counts_line(variant: str, counts: Mapping[str, Any]) -> str:
    return (
        f"{variant}: {counts['finished']} of {counts['expected']} expected runs finished, {counts['partial']} partial, "
        f"{counts['missing']} missing; {counts['finished_without_stress_test']} finished without a stress test at the run's size, "
        f"{counts['push_without_validation']} push-franka runs without CPU MuJoCo validation, {counts['stale']} stale; "
        f"{counts['recorded_seconds']:.0f} s recorded"
    )


# -- next: one GPU job ----------------------------------------------------------------------------


def read_memory_log(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The lines of a ``measure`` log (a torn or foreign line is skipped)."""
    path = Path(path)
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            entry = json.loads(line)
        except ValueError:
            continue
        if isinstance(entry, dict) and isinstance(entry.get("scenario"), str):
            out.append(entry)
    return out


def memory_cap(scenario: str, n_seeds: int, log: Sequence[Mapping[str, Any]], on: str = "gpu") -> tuple[float, str, bool]:
    """``(GiB, where it comes from, measured?)`` to cap one ``matrix --batch`` process of ``n_seeds`` seeds.

    Measured: 1.3 x the largest peak a process of the scenario reached (scaled up by seeds when this
    process batches more seeds than that one; never below it), and 1.5 x the cap of a process that ran
    out of memory under it. Otherwise :data:`MEMORY_GUESSES`."""
    peaks, ooms = [], []
    for e in log:
        if e.get("scenario") != scenario or e.get("platform", on) != on:
            continue
        n = max(int(e.get("seeds_batched") or 1), 1)
        if isinstance(e.get("peak_bytes"), (int, float)) and e["peak_bytes"] > 0:
            peaks.append((e["peak_bytes"] / GIB) * max(n_seeds / n, 1.0))
        if e.get("out_of_memory") and isinstance(e.get("limit_bytes"), (int, float)):
            ooms.append((e["limit_bytes"] / GIB) * max(n_seeds / n, 1.0))
    if peaks or ooms:
        gib = max([1.3 * p for p in peaks] + [1.5 * o for o in ooms])
        what = f"measured: peak {max(peaks):.2f} GiB" if peaks else "measured: out of memory"
        if ooms:
            what += f", out of memory under {max(ooms):.2f} GiB"
        return max(gib, 0.5), what + f" ({len(peaks) + len(ooms)} processes, {MEMORY_LOG})", True
    one, more, why = MEMORY_GUESSES.get(scenario, DEFAULT_GUESS)
    return one + more * max(n_seeds - 1, 0), f"GUESS, not measured: {why}", False


def round_seconds(scenario: str, method: str, variant: str, versions: Sequence[Version]) -> tuple[float | None, float | None, str]:
    """``(first round, later rounds, source)`` in seconds on a GPU: the archives' finished GPU runs of the
    scenario (wall time / rounds, compile included; the same variant and method first), else
    :data:`ROUND_FIGURES`."""
    gpu = [
        v
        for v in versions
        if v.scenario == scenario
        and v.state == "finished"
        and v.rounds
        and v.seconds
        and isinstance((v.summary or {}).get("device"), dict)
        and v.summary["device"].get("platform") == "gpu"
    ]
    for same_variant, same_method in ((True, True), (True, False), (False, True), (False, False)):
        per = [
            v.seconds / v.rounds for v in gpu if (variant_of(v) == variant or not same_variant) and (v.method == method or not same_method)
        ]
        if per:
            med = statistics.median(per)
            which = ("" if same_method else " of other methods") + ("" if same_variant else " of another settings variant")
            return med, med, f"median of {len(per)} finished GPU runs{which}, wall time / rounds"
    first, later, why = ROUND_FIGURES.get(scenario, (None, None, "no GPU run of it yet"))
    return first, later, why


@dataclasses.dataclass
class Process:
    scenario: str
    method: str
    variant: str
    seeds: list[int]
    kind: str  # resume, stress, new
    on: str  # gpu or cpu
    gib: float
    memory: str
    measured: bool
    est_s: float | None
    est_source: str
    fraction: float | None = None
    timeout_s: int = 0
    deadline_s: int = 0
    command: str = ""

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _estimate(rows: Sequence[Mapping[str, Any]], first: float | None, later: float | None) -> float | None:
    """Seconds until the batch's last run has its rounds: the first round's extra (compile) once, then
    the most rounds any of them lacks; None where the scenario's rounds were never timed."""
    if later is None:
        return None
    need = [r["rounds"] - r["round"] for r in rows if r["state"] != "finished" and r["rounds"]]
    return max((first or later) - later, 0.0) + later * max(need, default=0)


def next_job(
    rows: Sequence[Mapping[str, Any]],
    versions: Sequence[Version],
    *,
    seconds: float,
    runs: str,
    memory_log: Sequence[Mapping[str, Any]] = (),
    card_gib: float = 80.0,
    memory_share: float = 0.9,
    max_procs: int = 12,
    tail_s: float = 60.0,
    cpu_scenarios: Sequence[str] = (),
    cpu_slots: int = 4,
    sets: Mapping[str, str] | None = None,
    python: str = "python3",
    log_path: str | None = None,
    fractions: Mapping[str, float] | None = None,
    validate_samples: int = VALIDATE_SAMPLES,
) -> dict[str, Any]:
    """The processes of one GPU job of ``seconds`` (from now to the end of packing), as command lines.

    Every process gets ``timeout -s INT -k KILL_GRACE_S W`` with W + KILL_GRACE_S <= seconds - tail_s,
    so each stops at a round boundary, and ``--deadline-s`` W minus its stress reserve. They run at once;
    the GPU ones together stay within ``memory_share`` of ``card_gib``."""
    sets = dict(sets or {})
    window = int(seconds - tail_s)
    if window - KILL_GRACE_S < 30:
        raise CampaignError(f"--seconds {seconds:g} leaves {window} s after the tail of {tail_s:g} s: too little for a process")
    timeout_s = window - KILL_GRACE_S
    groups: dict[tuple[str, str, str], list[Mapping[str, Any]]] = {}
    for r in rows:
        if r.get("stale"):
            continue  # matrix refuses it: the plan says why
        need = r["state"] != "finished" or not r["stress_ok"]
        if need:
            groups.setdefault((r["variant"], r["scenario"], r["method"]), []).append(r)
    candidates: list[tuple[tuple, Process]] = []
    for (variant, scenario, method), members in groups.items():
        first, later, est_source = round_seconds(scenario, method, variant, versions)
        by_kind = {
            "resume": [r for r in members if r["state"] == "partial"],
            "stress": [r for r in members if r["state"] == "finished"],
            "new": [r for r in members if r["state"] == "missing"],
        }
        for kind, mine in by_kind.items():
            if not mine:
                continue
            on = "cpu" if scenario in cpu_scenarios else "gpu"
            seeds = sorted(r["seed"] for r in mine)
            gib, memory, measured = memory_cap(scenario, len(seeds), memory_log, on)
            est = _estimate(mine, first, later) if kind != "stress" else 0.0
            proc = Process(scenario, method, variant, seeds, kind, on, gib, memory, measured, est, est_source)
            done = max((r["round"] / r["rounds"] for r in mine if r["rounds"]), default=0.0)
            fits = est is not None and est <= timeout_s - _stress_reserve(scenario)
            rank = {"resume": 0, "stress": 1, "new": 2}[kind]
            order = (
                rank,
                variant != "defaults",
                -done if kind == "resume" else 0,
                not fits,
                math.inf if est is None else est,
                scenario,
                method,
            )
            candidates.append((order, proc))
    candidates.sort(key=lambda c: c[0])
    chosen: list[Process] = []
    left_out: list[dict[str, Any]] = []
    used_gib, cpu_used = 0.0, 0
    for _, proc in candidates:
        if len(chosen) >= max_procs:
            left_out.append({**_brief(proc), "why": f"{max_procs} processes already"})
            continue
        if proc.on == "cpu":
            if cpu_used >= cpu_slots:
                left_out.append({**_brief(proc), "why": f"{cpu_slots} CPU processes already"})
                continue
            cpu_used += 1
        else:
            fixed = (fractions or {}).get(proc.scenario, (fractions or {}).get("*"))
            gib = fixed * card_gib if fixed else proc.gib
            if used_gib + gib > memory_share * card_gib:
                asked = list(proc.seeds)
                while len(proc.seeds) > 1 and used_gib + gib > memory_share * card_gib and not fixed:  # fewer seeds may fit
                    proc.seeds = proc.seeds[: len(proc.seeds) // 2]
                    proc.gib, proc.memory, proc.measured = memory_cap(proc.scenario, len(proc.seeds), memory_log)
                    gib = proc.gib
                room = f"the {memory_share * card_gib - used_gib:.1f} GiB of GPU memory left"
                if used_gib + gib > memory_share * card_gib:
                    left_out.append(
                        {**_brief(proc), "seeds": asked, "why": f"{gib:.1f} GiB for {len(proc.seeds)} seed(s) is more than {room}"}
                    )
                    continue
                if len(proc.seeds) < len(asked):
                    rest = [k for k in asked if k not in proc.seeds]
                    left_out.append({**_brief(proc), "seeds": rest, "why": f"only {len(proc.seeds)} of its seeds fit {room}"})
            proc.gib = gib
            proc.fraction = math.ceil(gib / card_gib * 1000) / 1000
            used_gib += gib
        proc.timeout_s = timeout_s
        proc.deadline_s = max(int(timeout_s - _stress_reserve(proc.scenario)), 1)
        proc.command = _command(proc, runs, sets, python, log_path)
        chosen.append(proc)
    validations = []
    for r in rows:
        if r["scenario"] == "push-franka" and r["state"] == "finished" and not r.get("validated") and not r.get("stale"):
            folder = _folder(runs, r["scenario"], r["method"], r["seed"], r["variant"])
            cmd = (
                f"JAX_PLATFORMS=cpu timeout -s INT -k {KILL_GRACE_S} {timeout_s} {python} -m mjx_robust.cli validate "
                f"{shlex.quote(folder)} --backend cpu --samples {validate_samples}"
            )
            validations.append({"folder": folder, "timeout_s": timeout_s, "command": cmd})
    return {
        "seconds": seconds,
        "tail_s": tail_s,
        "window_s": window,
        "card_gib": card_gib,
        "gpu_gib": round(used_gib, 2),
        "processes": [p.as_dict() for p in chosen],
        "validations": validations,
        "left_out": left_out,
        "stale": [f"{r['variant']} {r['scenario']}/{r['method']}-s{r['seed']}: {r['stale']}" for r in rows if r.get("stale")],
    }


def _brief(p: Process) -> dict[str, Any]:
    return {"scenario": p.scenario, "method": p.method, "variant": p.variant, "seeds": p.seeds, "kind": p.kind}


def _stress_reserve(scenario: str) -> float:
    return STRESS_RESERVE_S.get(scenario, STRESS_RESERVE_DEFAULT_S)


def _folder(runs: str, scenario: str, method: str, seed: int, variant: str) -> str:
    from mjx_robust.experiments import matrix_folder

    return str(matrix_folder(runs, scenario, method, seed, "paper" if variant == "paper" else ""))


def _command(p: Process, runs: str, sets: Mapping[str, str], python: str, log_path: str | None) -> str:
    env = "JAX_PLATFORMS=cpu" if p.on == "cpu" else f"XLA_PYTHON_CLIENT_MEM_FRACTION={p.fraction:.3f}"
    matrix = ["matrix", p.scenario, "--methods", p.method, "--seeds", ",".join(map(str, p.seeds)), "--runs", runs, "--batch"]
    matrix += ["--deadline-s", str(p.deadline_s)]
    if p.variant == "paper":
        matrix += ["--tag", "paper"]
    for k, v in variant_overrides(p.variant, sets).items():
        matrix += ["--set", f"{k}={str(v).lower() if isinstance(v, bool) else v}"]
    if log_path:
        runner = [python, "scripts/campaign.py", "measure", "--log", log_path, "--", "mjx-robust"]
    else:
        runner = [python, "-m", "mjx_robust.cli"]
    return f"{env} timeout -s INT -k {KILL_GRACE_S} {p.timeout_s} " + " ".join(shlex.quote(a) for a in runner + matrix)


def job_text(job: Mapping[str, Any]) -> str:
    """``next``'s output: comment lines (#) saying what each process is and why, then one command a line."""
    lines = [
        f"# one GPU job: {job['seconds']:.0f} s from now; processes stop by {job['window_s']} s, "
        f"{job['tail_s']:.0f} s kept for validation and packing; {job['gpu_gib']:.1f} of {job['card_gib']:.0f} GiB of GPU memory capped"
    ]
    for p in job["processes"]:
        est = "unknown" if p["est_s"] is None else f"{p['est_s']:.0f} s"
        ends = "finishes" if p["est_s"] is not None and p["est_s"] <= p["deadline_s"] else "continues in a later job"
        where = f"{p['fraction']:.3f} of the card ({p['gib']:.1f} GiB; {p['memory']})" if p["on"] == "gpu" else "the host's CPU cores"
        lines.append(
            f"# {p['kind']}: {p['variant']} {p['scenario']} {p['method']} seeds {','.join(map(str, p['seeds']))}: "
            f"estimate {est} ({p['est_source']}), {ends}; memory {where}"
        )
    for p in job["left_out"]:
        lines.append(f"# not in this job: {p['kind']} {p['variant']} {p['scenario']} {p['method']} seeds {p['seeds']}: {p['why']}")
    by_reason: dict[str, list[str]] = {}
    for s in job["stale"]:
        run, _, why = s.partition(": ")
        by_reason.setdefault(why, []).append(run)
    for why, runs in by_reason.items():
        lines.append(f"# stale, left alone (move the folder away to start it again): {len(runs)} runs {why}: {', '.join(runs)}")
    lines += [p["command"] for p in job["processes"]]
    lines += [v["command"] for v in job["validations"]]
    return "\n".join(lines)


# -- pack and unpack --------------------------------------------------------------------------------


def _run_folders(runs: Path) -> list[Version]:
    """The run folders of ``runs`` worth keeping: finished ones and those with a checkpoint."""
    if not runs.is_dir():
        raise CampaignError(f"{runs} is not a folder of runs")
    keep = []
    for v in _dir_versions(runs, 0):
        if v.damaged:
            raise CampaignError(f"{runs / v.where}: {v.damaged}; nothing was packed")
        if v.state in ("finished", "partial"):
            keep.append(v)
    return keep


def _tar_bytes(runs: Path, versions: Sequence[Version], prefix: str = "runs") -> bytes:
    """A deterministic ``.tar.gz`` of the folders (members sorted, times and owners fixed)."""
    raw = io.BytesIO()
    with (
        gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=9, mtime=0) as gz,
        tarfile.open(fileobj=gz, mode="w", format=tarfile.PAX_FORMAT) as tf,
    ):
        for v in sorted(versions, key=lambda v: v.where):
            for name in sorted(v.files):
                data = (runs / v.where / name).read_bytes()
                info = tarfile.TarInfo(f"{prefix}/{v.where}/{name}")
                info.size, info.mtime, info.mode = len(data), 0, 0o644
                tf.addfile(info, io.BytesIO(data))
    return raw.getvalue()


def _split(pieces: list[tuple[str, list[Version], int]], cap: int, max_files: int) -> list[tuple[str, list[Version]]]:
    """Scenario pieces (each under ``cap``) into at most ``max_files`` files: one a piece when they are few
    enough, else the two smallest that fit together are merged, again and again (large scenarios keep
    their own file, so a job that changes one scenario changes few files)."""
    files = [([label], list(vs), size) for label, vs, size in pieces]
    while len(files) > max_files:
        files.sort(key=lambda f: f[2])
        pair = next(((a, b) for a in range(len(files)) for b in range(a + 1, len(files)) if files[a][2] + files[b][2] <= cap), None)
        if pair is None:
            break  # the caller says they do not fit
        a, b = pair
        merged = (files[a][0] + files[b][0], files[a][1] + files[b][1], files[a][2] + files[b][2])
        files = [f for i, f in enumerate(files) if i not in pair] + [merged]
    out = []
    for labels, vs, _ in files:
        labels = sorted(labels)
        out.append(("+".join(labels) if len(labels) <= 3 else f"{labels[0]}+{len(labels) - 1}-more", vs))
    return sorted(out, key=lambda f: f[0])


def pack(
    runs: str | os.PathLike,
    out: str | os.PathLike = CAMPAIGN_DIR,
    *,
    max_files: int = 8,
    max_mib: float = 16.0,
    log: Callable[[str], None] = print,
) -> list[Path]:
    """Pack ``runs`` into ``out``/campaign-*.tar.gz (see the module's docstring); returns the files written."""
    if max_files < 1 or not (max_mib > 0):
        raise CampaignError(f"--max-files must be >= 1 and --max-mib > 0; got {max_files} and {max_mib}")
    runs, out = Path(runs), Path(out)
    limit = int(max_mib * (1 << 20))
    versions = _run_folders(runs)
    if not versions:
        raise CampaignError(f"{runs} holds no finished or checkpointed run: nothing to pack")
    sizes = {v.where: len(_tar_bytes(runs, [v])) for v in versions}
    too_big = [w for w, n in sizes.items() if n > limit]
    if too_big:
        raise CampaignError(f"{runs / too_big[0]} alone packs to {sizes[too_big[0]] / (1 << 20):.2f} MiB, more than --max-mib {max_mib:g}")
    by_scenario: dict[str, list[Version]] = {}
    for v in versions:
        by_scenario.setdefault(v.scenario or "other", []).append(v)
    margin = 0.97
    for _ in range(6):
        cap = int(limit * margin)
        pieces = []
        for label, vs in sorted(by_scenario.items()):
            chunk, size, part = [], 0, 1
            for v in sorted(vs, key=lambda v: v.where):
                if chunk and size + sizes[v.where] > cap:
                    pieces.append((f"{label}-{part}", chunk, size))
                    chunk, size, part = [], 0, part + 1
                chunk.append(v)
                size += sizes[v.where]
            pieces.append((label if part == 1 else f"{label}-{part}", chunk, size))
        files = _split(pieces, cap, max_files)
        if len(files) > max_files:
            raise CampaignError(
                f"the {len(versions)} runs of {runs} need {len(files)} files of at most {max_mib:g} MiB; --max-files is {max_files}"
            )
        blobs = [(f"{ARCHIVE_PREFIX}{label}.tar.gz", _tar_bytes(runs, vs), vs) for label, vs in files]
        if all(len(b) <= limit for _, b, _ in blobs):
            break
        margin *= 0.85
    else:
        raise CampaignError(f"could not split the runs of {runs} into files of at most {max_mib:g} MiB")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, blob, _ in blobs:
        atomic_write_bytes(out / name, blob, links=False)
        written.append(out / name)
    for old in out.glob(f"{ARCHIVE_PREFIX}*.tar.gz"):  # an earlier pack's files that this one replaced
        if old not in written:
            old.unlink()
    fsync_dir(out)
    for (_name, blob, vs), path in zip(blobs, written):
        log(f"wrote {path} ({len(blob) / (1 << 20):.2f} MiB, {len(vs)} runs)")
    log(pack_summary(versions))
    return written


def pack_summary(versions: Sequence[Version]) -> str:
    finished = [v for v in versions if v.state == "finished"]
    partial = [v for v in versions if v.state == "partial"]
    lines = [f"{len(finished)} runs finished, {len(partial)} partial; seconds per run (summary wall time or checkpoint elapsed):"]
    for v in sorted(versions, key=lambda v: (v.scenario or "", variant_of(v), v.method or "", v.seed or 0)):
        sec = f"{v.seconds:.0f} s" if v.seconds is not None else "? s"
        where = v.device if v.state == "finished" else f"round {v.next_round} of {v.rounds}"
        lines.append(f"  {variant_of(v).split(':')[0]} {v.scenario} {v.method} seed {v.seed}: {v.state}, {sec} ({where})")
    total = sum(v.seconds or 0.0 for v in versions)
    lines.append(f"total {total:.0f} s over {len(versions)} runs")
    return "\n".join(lines)


def _canonical(runs: Path, version: Version) -> Path:
    from mjx_robust.experiments import matrix_folder

    variant = variant_of(version)
    tag = "paper" if variant == "paper" else "" if variant == "defaults" else "other-" + _slug(variant)
    return matrix_folder(runs, version.scenario, version.method, version.seed, tag)


def _slug(text: str) -> str:
    import hashlib

    return hashlib.sha1(text.encode()).hexdigest()[:8]


def _recover(runs: Path) -> None:
    """Undo what a kill during an earlier unpack left: a folder moved aside comes back, a half-written one goes."""
    for old in sorted(runs.rglob("*.unpack-old")):
        target = old.with_name(old.name[: -len(".unpack-old")])
        if not target.exists():
            old.rename(target)
        else:
            shutil.rmtree(old)
    for new in sorted(runs.rglob("*.unpack-new")):
        shutil.rmtree(new)


def unpack(
    archives: Sequence[str | os.PathLike], runs: str | os.PathLike, *, drop_stale: bool = False, log: Callable[[str], None] = print
) -> dict[str, int]:
    """Merge ``archives`` (in order) into the runs folder ``runs``; returns counts. ``drop_stale``: leave out
    the archives' partial copies that the code cannot resume, so that those runs start again (a fresh copy
    then wins over the stale one in later merges, however far that one got)."""
    runs = Path(runs)
    runs.mkdir(parents=True, exist_ok=True)
    _recover(runs)
    here = [v for v in _dir_versions(runs, -1) if v.state != "started"]
    incoming = []
    for order, a in enumerate(archives):
        if not Path(a).is_file():
            raise CampaignError(f"{a} is not an archive file")
        incoming += [v for v in _tar_versions(Path(a), order) if v.state != "started"]
    dropped = 0
    if drop_stale:
        keep = []
        for v in incoming:
            key = run_key(v)
            stale = v.state == "partial" and key is not None and key[0] in VARIANTS and stale_reason(v, key[0], {})
            if stale:
                log(f"left out {v.source}:{v.where} (round {v.next_round} of {v.rounds}): stale, {stale}")
                dropped += 1
            else:
                keep.append(v)
        incoming = keep
    best = merge_versions(here + incoming)
    existing = {run_key(v): v for v in here if run_key(v) is not None}
    wanted: dict[str, dict[str, Path]] = {}  # archive -> {member folder: destination}
    for key, v in best.items():
        if v.order == -1:
            continue
        dest = runs / existing[key].where if key in existing else _canonical(runs, v)
        wanted.setdefault(v.source, {})[v.where] = dest
    written = 0
    for source, folders in wanted.items():
        staged: dict[str, Path] = {}
        with tarfile.open(source, "r:*") as tf:
            for member in tf:
                hit = _member_run(member.name) if member.isfile() else None
                if hit is None or hit[0] not in folders:
                    continue
                folder, name = hit
                dest = folders[folder]
                stage = staged.setdefault(folder, dest.with_name(dest.name + ".unpack-new"))
                fh = tf.extractfile(member)
                atomic_write_bytes(stage / name, fh.read() if fh is not None else b"", durable=False, links=False)
        for folder, stage in staged.items():
            dest = folders[folder]
            old = dest.with_name(dest.name + ".unpack-old")
            if dest.exists():
                dest.rename(old)
            stage.rename(dest)
            fsync_dir(dest.parent)
            if old.exists():
                shutil.rmtree(old)
            written += 1
    final = [v for v in _dir_versions(runs, 0) if v.state != "started"]
    counts = {
        "unpacked": written,
        "kept": sum(1 for key, v in best.items() if v.order == -1),
        "dropped": dropped,
        "finished": sum(v.state == "finished" for v in final),
        "partial": sum(v.state == "partial" for v in final),
    }
    log(
        f"unpacked {counts['unpacked']} runs from {len(archives)} archives into {runs} (kept {counts['kept']} already there): "
        f"{counts['finished']} finished, {counts['partial']} partial"
    )
    return counts


# -- measure ---------------------------------------------------------------------------------------


def _matrix_fields(argv: Sequence[str]) -> dict[str, Any]:
    fields: dict[str, Any] = {"command": argv[0] if argv else None}
    if len(argv) > 1 and argv[0] == "matrix":
        fields["scenario"] = argv[1]
    for flag, key in (("--methods", "methods"), ("--seeds", "seeds"), ("--tag", "tag")):
        if flag in argv[:-1]:
            fields[key] = argv[argv.index(flag) + 1]
    if "seeds" in fields:
        fields["seeds_batched"] = len([s for s in fields["seeds"].split(",") if s.strip()])
    return fields


def _device_memory() -> dict[str, Any]:
    if "jax" not in sys.modules:
        return {"platform": None}
    import jax

    try:
        dev = jax.local_devices()[0]
        stats = dev.memory_stats() or {}
    except Exception as exc:  # noqa: BLE001 - a backend that failed to start: said in the line
        return {"platform": None, "memory_error": f"{exc.__class__.__name__}: {str(exc)[:200]}"}
    return {
        "platform": dev.platform,
        "device_kind": dev.device_kind,
        "peak_bytes": stats.get("peak_bytes_in_use"),
        "limit_bytes": stats.get("bytes_limit"),
    }


def measure(log_path: str | os.PathLike, argv: Sequence[str]) -> int:
    """Run ``mjx-robust argv`` here, then append its line to ``log_path``; returns its exit status."""
    argv = list(argv)
    if argv and argv[0] in ("mjx-robust", "mjx_robust"):
        argv = argv[1:]
    if not argv:
        raise CampaignError("measure: give the mjx-robust command after --, e.g. -- mjx-robust matrix toy-gaussian")
    from mjx_robust.cli import main as cli_main

    t0 = time.perf_counter()
    status, oom, error = 1, False, None
    try:
        status = cli_main(argv)
    except SystemExit as exc:
        status = exc.code if isinstance(exc.code, int) else 2
    except BaseException as exc:
        text = str(exc)
        oom = "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()
        error = f"{exc.__class__.__name__}: {next((ln for ln in text.splitlines() if ln.strip()), '')[:300]}"
        if not isinstance(exc, Exception):
            raise
        print(f"campaign.py measure: {error}", file=sys.stderr)
    finally:
        entry = {
            **_matrix_fields(argv),
            "args": argv,
            "exit": status,
            "seconds": round(time.perf_counter() - t0, 1),
            "out_of_memory": oom,
            "error": error,
            "memory_fraction": os.environ.get("XLA_PYTHON_CLIENT_MEM_FRACTION"),
            "when": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            **_device_memory(),
        }
        with contextlib.suppress(OSError), open(log_path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(entry, sort_keys=True) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
    return int(status)


# -- command line ----------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        sys.stderr.write(f"campaign.py: error: {message}\n")
        raise SystemExit(2)


def _list(text: str, kind, what: str) -> list:
    items = [s.strip() for s in text.split(",") if s.strip()]
    try:
        return [kind(i) for i in items]
    except ValueError:
        raise CampaignError(f"{what}: could not read {text!r}") from None


def _sets(items: Sequence[str] | None) -> dict[str, str]:
    out = {}
    for item in items or []:
        if "=" not in item or not item.split("=", 1)[0].strip():
            raise CampaignError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _sources(args) -> list[Path]:
    if args.runs and Path(args.runs).is_dir() and not args.archives:
        return [Path(args.runs)]
    return default_sources(ROOT, args.campaign_dir)


def _selection(args) -> tuple[list[str], list[str], list[int]]:
    from mjx_robust.config import METHODS

    scen = _list(args.scenarios, str, "--scenarios") if args.scenarios else list(PAPER_SCENARIOS)
    methods = _list(args.methods, str, "--methods") if args.methods else list(MATRIX_METHODS)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise CampaignError(f"--methods: unknown {', '.join(bad)}; known: {', '.join(METHODS)}")
    seeds = _list(args.seeds, int, "--seeds") if args.seeds else list(MATRIX_SEEDS)
    return scen, methods, seeds


def _cmd_plan(args) -> int:
    versions = read_versions(_sources(args))
    sets = _sets(args.set)
    scen, methods, seeds = _selection(args)
    out = {}
    for variant in VARIANTS if args.variant == "both" else (args.variant,):
        rows = plan_rows(versions, variant, scen, methods, seeds, sets)
        out[variant] = {"counts": plan_counts(rows), "runs": rows}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    for variant, part in out.items():
        print(plan_table(part["runs"]))
        print(counts_line(variant, part["counts"]))
        print()
    return 0


def _cmd_next(args) -> int:
    versions = read_versions(_sources(args))
    sets = _sets(args.set)
    scen, methods, seeds = _selection(args)
    rows = []
    for variant in VARIANTS if args.variant == "both" else (args.variant,):
        rows += plan_rows(versions, variant, scen, methods, seeds, sets)
    camp = Path(args.campaign_dir) if Path(args.campaign_dir).is_absolute() else ROOT / args.campaign_dir
    memory_log = read_memory_log(camp / MEMORY_LOG)
    if args.memory_log:
        memory_log += read_memory_log(args.memory_log)
    fractions = {}
    for item in args.fraction or []:
        name, _, value = item.partition("=")
        try:
            fractions[name or "*"] = float(value)
        except ValueError:
            raise CampaignError(f"--fraction expects SCENARIO=F or *=F, got {item!r}") from None
    job = next_job(
        rows,
        versions,
        seconds=args.seconds,
        runs=args.runs or "runs/campaign",
        memory_log=memory_log,
        card_gib=args.card_gib,
        memory_share=args.memory_share,
        max_procs=args.max_procs,
        tail_s=args.tail_s,
        cpu_scenarios=_list(args.cpu_scenarios, str, "--cpu-scenarios") if args.cpu_scenarios else (),
        cpu_slots=args.cpu_slots,
        sets=sets,
        python=args.python,
        log_path=args.memory_log,
        fractions=fractions,
        validate_samples=args.validate_samples,
    )
    print(json.dumps(job, indent=1) if args.json else job_text(job))
    return 0


def _cmd_pack(args) -> int:
    pack(args.runs, args.out, max_files=args.max_files, max_mib=args.max_mib)
    return 0


def _cmd_unpack(args) -> int:
    archives = args.archives or [str(p) for p in default_sources(ROOT, args.campaign_dir)]
    unpack(archives, args.runs, drop_stale=args.drop_stale)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="campaign.py", description="Plan, run, pack and resume the paper's matrix over bounded GPU jobs.")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    sub.required = True

    def selection(p):
        p.add_argument("--variant", choices=(*VARIANTS, "both"), default="defaults", help="settings variant (default: defaults)")
        p.add_argument("--scenarios", default=None, help="comma-separated (default: the paper's eight)")
        p.add_argument("--methods", default=None, help="comma-separated (default: the matrix's, `mjx-robust defaults methods`)")
        p.add_argument("--seeds", default=None, help="comma-separated (default: the matrix's, `mjx-robust defaults seeds`)")
        p.add_argument("--set", action="append", metavar="KEY=VALUE", help="an override every run of the variant has (repeatable)")
        p.add_argument("--runs", default=None, help="read this runs folder instead of the archives")
        p.add_argument("--archives", action="store_true", help="read the archives even when --runs is a folder")
        p.add_argument("--campaign-dir", default=CAMPAIGN_DIR, help=f"the campaign's archive folder (default {CAMPAIGN_DIR})")

    p = sub.add_parser("plan", help="every expected run: finished, partial (round of K) or missing")
    selection(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_plan)

    p = sub.add_parser("next", help="the command lines of one GPU job")
    selection(p)
    p.add_argument("--seconds", type=float, default=540.0, help="seconds from now to the end of the job, packing included (default 540)")
    p.add_argument("--tail-s", type=float, default=60.0, help="seconds kept after the processes for validation and packing (default 60)")
    p.add_argument("--card-gib", type=float, default=80.0, help="the GPU's memory in GiB (default 80)")
    p.add_argument("--memory-share", type=float, default=0.9, help="share of the card the capped processes may take together (default 0.9)")
    p.add_argument("--max-procs", type=int, default=12, help="processes at most (default 12)")
    p.add_argument(
        "--fraction", action="append", metavar="SCENARIO=F", help="a fixed memory fraction for a scenario's processes (*=F: all)"
    )
    p.add_argument("--cpu-scenarios", default=None, help="comma-separated scenarios run on the host's CPU cores (JAX_PLATFORMS=cpu)")
    p.add_argument("--cpu-slots", type=int, default=4, help="CPU processes at most (default 4)")
    p.add_argument("--python", default="python3", help="the Python of the command lines (default python3)")
    p.add_argument("--memory-log", default=None, help="run each process under `measure`, appending its peak memory here")
    p.add_argument(
        "--validate-samples", type=int, default=VALIDATE_SAMPLES, help=f"push-franka CPU MuJoCo objects (default {VALIDATE_SAMPLES})"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_next)

    p = sub.add_parser("pack", help="the run folders of a runs directory into at most 8 archives of at most 16 MiB")
    p.add_argument("--runs", required=True)
    p.add_argument("--out", default=CAMPAIGN_DIR, help=f"archive folder (default {CAMPAIGN_DIR})")
    p.add_argument("--max-files", type=int, default=8)
    p.add_argument("--max-mib", type=float, default=16.0)
    p.set_defaults(func=_cmd_pack)

    p = sub.add_parser("unpack", help="merge archives into a runs directory (the copy furthest along wins)")
    p.add_argument("archives", nargs="*", help="default: the committed archives, then the campaign folder's")
    p.add_argument("--runs", required=True)
    p.add_argument("--campaign-dir", default=CAMPAIGN_DIR)
    p.add_argument("--drop-stale", action="store_true", help="leave out partial copies the code cannot resume (their runs start again)")
    p.set_defaults(func=_cmd_unpack)

    p = sub.add_parser("measure", help="run `mjx-robust ARGS` in this process and log its peak device memory")
    p.add_argument("--log", required=True, help="JSON lines file to append to")
    p.add_argument("argv", nargs=argparse.REMAINDER, help="-- mjx-robust ARGS")
    p.set_defaults(func=None)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "measure":
        rest = list(args.argv)
        if rest and rest[0] == "--":
            rest = rest[1:]
        try:
            return measure(args.log, rest)
        except CampaignError as exc:
            sys.stderr.write(f"campaign.py: error: {' '.join(str(exc).split())}\n")
            return 2
    try:
        return int(args.func(args) or 0)
    except MjxRobustError as exc:
        sys.stderr.write(f"campaign.py: error: {' '.join(str(exc).split())}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("campaign.py: interrupted; archives and run folders are replaced whole, never half-written\n")
        return 130


if __name__ == "__main__":
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)  # `campaign.py plan | head` ends quietly
    sys.exit(main())
