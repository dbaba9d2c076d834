"""Sanity table: is each scenario a benchmark with failures to find and a gradient worth following?

For one scenario at its defaults (plus overrides) :func:`sanity` reports

* the **initial design** the runner would start from for ``seed`` (the initial population's
  best design by its posterior on the initial failures, as ``mjx-robust run`` picks it);
* its **failure rate** on ``n`` prior samples of ``y`` (the problem's own failure: its
  predicate, else ``J >= failure_level``), with a 95 % Wilson interval, and whether it lies in
  the band [0.5 %, 60 %] where a benchmark has failures to find but is not hopeless;
* the **cost spread** on those samples (mean, std, quantiles, the number of non-finite costs);
* at ``grad_points`` prior samples ``y_i``: the norm of ``dJ/d(x, y)`` at (initial design, ``y_i``)
  and its **finite-difference agreement**: the directional derivative along a random unit
  direction against central differences at steps ``h`` in ``FD_STEPS``, in float64 where the
  scenario runs in it (``rel_err`` is the best over the steps: a kinked or chaotic cost agrees
  only at some step; every step's value is reported).

Everything is a pure function of the scenario and the seed; ``mjx-robust sanity`` prints and
writes it as JSON.
"""

from __future__ import annotations

import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust import scenarios
from mjx_robust.config import STRESS_SAMPLES
from mjx_robust.engine import Engine
from mjx_robust.errors import ConfigError
from mjx_robust.stress import QUANTILES, stress_costs, wilson_interval

__all__ = ["sanity", "BAND", "FD_STEPS", "initial_design", "gradient_check"]

BAND = (0.005, 0.60)
FD_STEPS = (1e-2, 1e-3, 1e-4)
SANITY_KEY_SALT = 0x5A17


def initial_design(scenario, seed: int = 0):
    """The design ``mjx-robust run`` starts from for ``seed`` (host arrays)."""
    engine = Engine(scenario.problem, scenario.config.replace(devices="1"))
    state = engine.init(jax.random.key(seed))  # its kept design is the run's design "before repair"
    return jax.tree.map(lambda leaf: np.asarray(leaf[0]), state.kept_design)


def _flat(tree):
    leaves, treedef = jax.tree.flatten(tree)
    sizes = [int(np.size(leaf)) for leaf in leaves]
    shapes = [np.shape(leaf) for leaf in leaves]
    vec = np.concatenate([np.asarray(leaf, np.float64).ravel() for leaf in leaves])

    def unflat(v, dtype):
        out, i = [], 0
        for n, s in zip(sizes, shapes):
            out.append(jnp.asarray(v[i : i + n].reshape(s), dtype))
            i += n
        return jax.tree.unflatten(treedef, out)

    return vec, unflat


def gradient_check(problem, x, ys, key, x64: bool = True) -> list[dict[str, Any]]:
    """Gradient norm and central-difference agreement of ``J`` at ``(x, y_i)`` along random unit directions."""
    rows = []
    ctx = jax.enable_x64(True) if x64 else _null()
    with ctx:
        dtype = jnp.float64 if x64 else jnp.float32
        unflat = _flat((x, ys[0]))[1] if len(ys) else None

        def value(v):
            return problem.value(*unflat(v, dtype))

        f, grad = jax.jit(value), jax.jit(jax.grad(value))
        for i, y in enumerate(ys):
            vec = _flat((x, y))[0]
            g = np.asarray(grad(jnp.asarray(vec, dtype)), np.float64)
            u = np.asarray(jax.random.normal(jax.random.fold_in(key, i), vec.shape), np.float64)
            u = u / np.linalg.norm(u)
            ad = float(g @ u)
            j0 = float(f(jnp.asarray(vec, dtype)))
            fds = {}
            for h in FD_STEPS:
                jp, jm = float(f(jnp.asarray(vec + h * u, dtype))), float(f(jnp.asarray(vec - h * u, dtype)))
                fds[h] = (jp - jm) / (2 * h)
            errs = {h: abs(fd - ad) / max(abs(ad), abs(fd), 1e-8) for h, fd in fds.items()}
            nx = int(np.size(_flat(x)[0]))
            rows.append(
                {
                    "cost": j0,
                    "grad_norm": float(np.linalg.norm(g)),
                    "grad_norm_x": float(np.linalg.norm(g[:nx])),
                    "grad_norm_y": float(np.linalg.norm(g[nx:])),
                    "grad_finite": bool(np.all(np.isfinite(g))),
                    "directional_ad": ad,
                    "directional_fd": {f"{h:g}": v for h, v in fds.items()},
                    "rel_err": min(errs.values()) if all(math.isfinite(e) for e in errs.values()) else float("nan"),
                    "rel_err_by_step": {f"{h:g}": e for h, e in errs.items()},
                }
            )
    return rows


class _null:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


def sanity(
    name: str,
    *,
    n: int = STRESS_SAMPLES,
    seed: int = 0,
    grad_points: int = 3,
    batch: int = 2_000,
    overrides: dict[str, Any] | None = None,
    x64: bool = True,
    design: Any = None,
    design_label: str = "initial",
) -> dict[str, Any]:
    """The sanity row of scenario ``name`` (JSON-ready; see the module docstring).

    ``design`` replaces the run's initial design (e.g. a case's own dispatch); ``design_label``
    names it in the row.
    """
    if n < 1 or grad_points < 0:
        raise ConfigError(f"sanity: n must be >= 1 and grad_points >= 0; got n={n}, grad_points={grad_points}")
    t0 = time.perf_counter()
    sc = scenarios.load(name, **(overrides or {}))
    problem = sc.problem
    x0 = initial_design(sc, seed) if design is None else jax.tree.map(np.asarray, design)
    key = jax.random.fold_in(jax.random.key(seed), SANITY_KEY_SALT)
    costs, failed = stress_costs(problem, x0, key, n, batch=min(batch, n))
    t_rate = time.perf_counter() - t0
    finite = costs[np.isfinite(costs)]
    k = int(failed.sum())
    lo, hi = wilson_interval(k, n)
    rate = k / n
    row: dict[str, Any] = {
        "scenario": name,
        "overrides": {k_: str(v) for k_, v in (overrides or {}).items()},
        "seed": seed,
        "design": design_label,
        "dims": list(problem.dims()),
        "failure": sc.spec.failure,
        "failure_predicate": problem.failure_fn is not None,
        "samples": n,
        "failures": k,
        "failure_rate": rate,
        "failure_rate_ci95": [lo, hi],
        "in_band": bool(BAND[0] <= rate <= BAND[1]),
        "cost": {
            "nonfinite": int(costs.size - finite.size),
            "mean": float(finite.mean()) if finite.size else float("nan"),
            "std": float(finite.std()) if finite.size else float("nan"),
            "min": float(finite.min()) if finite.size else float("nan"),
            **{f"q{q:g}": float(np.percentile(finite, q)) if finite.size else float("nan") for q in (5.0, *QUANTILES)},
            "max": float(finite.max()) if finite.size else float("nan"),
        },
        "rate_seconds": round(t_rate, 1),
    }
    if grad_points:
        keys = jax.random.split(jax.random.fold_in(key, 1), grad_points + 1)
        ys = [jax.tree.map(np.asarray, problem.failure_prior.sample(keys[i])) for i in range(grad_points)]
        try:
            checks = gradient_check(problem, x0, ys, keys[-1], x64=x64)
        except Exception as exc:  # float64 unsupported by a model: fall back to its own precision
            if not x64:
                raise
            checks = gradient_check(problem, x0, ys, keys[-1], x64=False)
            row["gradient_note"] = f"float32 (float64 failed: {type(exc).__name__})"
        row["gradient"] = checks
        errs = [c["rel_err"] for c in checks]
        row["grad_norm_median"] = float(np.median([c["grad_norm"] for c in checks]))
        row["fd_rel_err_max"] = float(np.max(errs)) if errs else float("nan")
    row["seconds"] = round(time.perf_counter() - t0, 1)
    return row


def markdown_row(row: dict[str, Any]) -> str:
    """One line of the sanity table."""
    lo, hi = row["failure_rate_ci95"]
    c = row["cost"]
    grad = f"{row['grad_norm_median']:.3g}" if "grad_norm_median" in row else "-"
    fd = f"{row['fd_rel_err_max']:.1e}" if "fd_rel_err_max" in row else "-"
    over = " ".join(f"{k}={v}" for k, v in row["overrides"].items())
    name = (
        row["scenario"]
        + (f" ({over})" if over else "")
        + ("" if row.get("design", "initial") == "initial" else f", {row['design']} design")
    )
    return (
        f"| {name} | {row['samples']} | {100 * row['failure_rate']:.2f} % [{100 * lo:.2f}, {100 * hi:.2f}] | "
        f"{'yes' if row['in_band'] else 'no'} | {c['q5']:.4g} / {c['q50']:.4g} / {c['q99']:.4g} (std {c['std']:.3g}, "
        f"{c['nonfinite']} non-finite) | {grad} | {fd} |"
    )


MARKDOWN_HEADER = (
    "| scenario | n | initial-design failure rate [95 % CI] | in 0.5-60 % | J q5 / q50 / q99 | median abs(dJ/d(x,y)) | FD rel. err (worst of points) |\n"
    "|---|---|---|---|---|---|---|"
)
