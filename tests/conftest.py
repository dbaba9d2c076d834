"""Shared test settings: CPU only, no rerun analytics, quiet logs."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
# XLA CPU work-arounds for jaxlib 0.10.x (slow fusion emitters, two hangs): mjx_robust/xla_cpu.py
from mjx_robust import xla_cpu  # noqa: E402  (imports no JAX backend)

xla_cpu.apply()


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
def xla_cache(tmp_path_factory):
    """A persistent XLA compilation cache in a temporary folder, for one module: tests that run the
    same tiny scenario through the CLI many times compile each program once. Restored afterwards."""
    import jax

    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs", "jax_persistent_cache_min_entry_size_bytes")
    before = {name: getattr(jax.config, name) for name in names}
    jax.config.update("jax_compilation_cache_dir", str(tmp_path_factory.mktemp("xla_cache")))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    _reset_compilation_cache()  # JAX decides once per process whether the cache is used: ask again
    yield
    for name, value in before.items():
        jax.config.update(name, value)
    _reset_compilation_cache()


def _reset_compilation_cache() -> None:
    try:
        from jax._src import compilation_cache
    except ImportError:  # pragma: no cover - a JAX without it: the tests only run slower
        return
    getattr(compilation_cache, "reset_cache", lambda: None)()
