"""Shared test settings: CPU only, no rerun analytics, quiet logs, one XLA compilation cache for the run."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
# XLA CPU work-arounds for jaxlib 0.10.x (slow fusion emitters, two hangs): mjx_robust/xla_cpu.py
from mjx_robust import xla_cpu  # noqa: E402  (imports no JAX backend)

xla_cpu.apply()

# --- one persistent XLA compilation cache for the whole run ------------------------------------------
# Many tests build the same small programs again (every CLI command of a tiny run compiles its round
# function anew, subprocesses start from nothing): with one on-disk cache they compile once per run.
# MJX_ROBUST_CACHE_DIR is the library's own cache setting (a folder, or "off"); when it is not set,
# the run gets a temporary folder, removed at its end. The same folder is given to JAX directly
# (jax.config and JAX_* variables, which subprocesses inherit), whatever the library does with it.
import shutil  # noqa: E402
import tempfile  # noqa: E402

_CACHE_ENV = "MJX_ROBUST_CACHE_DIR"
_OWN_CACHE: list[str] = []  # the temporary folder this run made (removed at its end)


def _session_cache_dir() -> str | None:
    """The folder of the run's XLA cache (None: the cache is off); made here unless the user chose one."""
    chosen = os.environ.get(_CACHE_ENV, "").strip()
    if chosen.lower() == "off":
        return None
    if chosen:
        os.makedirs(chosen, exist_ok=True)
        return chosen
    folder = tempfile.mkdtemp(prefix="mjx_robust_test_xla_")
    _OWN_CACHE.append(folder)
    os.environ[_CACHE_ENV] = folder
    return folder


def pytest_configure(config):
    folder = _session_cache_dir()
    if folder is None:
        return
    # every program, however quick to compile (the defaults skip those under 1 s and small ones)
    settings = {
        "jax_compilation_cache_dir": folder,
        "jax_persistent_cache_min_compile_time_secs": 0.0,
        "jax_persistent_cache_min_entry_size_bytes": 0,
    }
    for name, value in settings.items():
        os.environ[name.upper()] = str(value)  # subprocesses (JAX reads JAX_* at import)
    import jax

    for name, value in settings.items():
        jax.config.update(name, value)


def pytest_unconfigure(config):
    for folder in _OWN_CACHE:
        shutil.rmtree(folder, ignore_errors=True)
    if _OWN_CACHE:
        os.environ.pop(_CACHE_ENV, None)
    _OWN_CACHE.clear()


# --- one small finished run of toy-gaussian, shared by the run-folder tests (copy it before changing it) ---
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

#: the run's command line after ``run`` (without --out); tiny sizes: the whole run costs about a second
TINY_RUN = [
    "toy-gaussian",
    "--seed",
    "2",
    "--quiet",
    *("--set rounds=4 --set substeps=2 --set n_designs=4 --set n_failures=4 --set test_samples=8 --set before_rounds=1".split()),
]


@pytest.fixture(scope="session")
def finished_run(tmp_path_factory) -> Path:
    """A finished tiny toy-gaussian run with its recording and a 64-sample stress test (read-only by
    convention: ``shutil.copytree`` it before changing anything)."""
    from mjx_robust.cli import main

    out = tmp_path_factory.mktemp("shared") / "finished"
    assert main(["run", *TINY_RUN, "--out", str(out)]) == 0
    assert main(["stress-test", str(out), "--samples", "64"]) == 0
    return out


@pytest.fixture(scope="session")
def interrupted_run(tmp_path_factory) -> Path:
    """The same tiny run interrupted by Ctrl-C after its second of 4 rounds: run.json, checkpoint.npz
    and rounds.jsonl (copy it before changing it)."""
    from mjx_robust.cli import parse_sets
    from mjx_robust.runner import run_scenario

    out = tmp_path_factory.mktemp("shared") / "interrupted"
    sets = [a for a in TINY_RUN[TINY_RUN.index("--quiet") + 1 :] if a != "--set"]

    def stop(k, total, hist):
        if k == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_scenario(TINY_RUN[0], out, seed=int(TINY_RUN[2]), overrides=parse_sets(sets), on_round=stop)
    assert {"checkpoint.npz", "run.json"} <= {p.name for p in out.iterdir()}  # and rounds.jsonl, the round log
    return out


@pytest.fixture(scope="module")
def xla_cache():
    """The test run's persistent XLA compilation cache (see :func:`pytest_configure`), asked for by name
    by modules that run the same tiny scenario through the CLI many times: with it, each program
    compiles once. Kept as a fixture so that such a module still says what it relies on."""
    import jax

    yield jax.config.jax_compilation_cache_dir
