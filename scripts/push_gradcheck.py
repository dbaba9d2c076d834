#!/usr/bin/env python
"""push-franka: autodiff derivatives of the episode cost against finite differences and regressions.

For a few (plan, object) cases, the derivative of ``J`` with respect to each of the seven
physics inputs ``(z, F, h, r, m, mu, h_com)`` by autodiff (forward mode through MJX inside the
episode's ``custom_vjp``, :mod:`mjx_robust.systems.push.episode`) is compared with

* central differences at a step of 1e-2 of the input's range (``--rel-step``), and
* least-squares and Theil-Sen (median of pairwise slopes) slopes of ``J`` over ``--points``
  points spanning +- ``--window`` of the range,

all from the same MJX episode (float32, the scenario's settings). The contact outcome is rough
at small scales (stick-slip, contact switching), so steps of 1e-4 are meaningless; see
benchmarks/push.md.

    python scripts/push_gradcheck.py --out benchmarks/push_gradcheck.json
"""

from __future__ import annotations

import argparse
import sys
import time

from mjx_robust import xla_cpu

xla_cpu.apply()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

NAMES = ("z", "F", "h", "r", "m", "mu", "h_com")

# (z, F, h, r, m, mu, h_com): the cases of tests/test_push.py (clear push, weak push, tipping,
# over the top) and its gradient case (a push that moves the object ~6 cm)
CASES = np.array(
    [
        [0.05, 8.0, 0.15, 0.15, 0.5, 0.6, 0.06],
        [0.05, 12.0, 0.15, 0.15, 0.5, 0.4, 0.06],
        [0.04, 3.0, 0.12, 0.2, 0.8, 0.9, 0.05],
        [0.18, 22.0, 0.2, 0.1, 1.0, 1.0, 0.17],
        [0.21, 10.0, 0.12, 0.15, 0.3, 0.5, 0.05],
    ],
    dtype=np.float32,
)


def _theil_sen(x, y):
    i, k = np.triu_indices(len(x), 1)
    return float(np.median((y[k] - y[i]) / (x[k] - x[i])))


def main(argv=None) -> int:
    from mjx_robust import runfolder as results
    from mjx_robust.runner import device_info, versions
    from mjx_robust.systems.push.scenarios import make_push
    from mjx_robust.systems.push.scene import ObjectParams

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rel-step", type=float, default=1e-2, help="central-difference step, fraction of each input's range")
    ap.add_argument("--window", type=float, default=0.05, help="regression half-window, fraction of each input's range")
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--out", default="benchmarks/push_gradcheck.json")
    args = ap.parse_args(argv)

    setup = make_push({})
    p, pol = setup.params, setup.policy
    ranges = np.array(
        [
            pol.z_max - pol.z_min,
            pol.f_max - pol.f_min,
            p["height_high"] - p["height_low"],
            p["radius_high"] - p["radius_low"],
            p["mass_high"] - p["mass_low"],
            p["friction_high"] - p["friction_low"],
            0.8 * p["height_high"],
        ],
        np.float32,
    )
    ep = setup.episode

    def cost(v):
        return ep.cost((v[0], v[1]), ObjectParams(*(v[i] for i in range(2, 7))))

    t0 = time.perf_counter()
    values, grads = jax.jit(jax.vmap(jax.value_and_grad(cost)))(jnp.asarray(CASES))
    values, grads = np.asarray(values, np.float64), np.asarray(grads, np.float64)
    t_grad = time.perf_counter() - t0
    outcome = jax.jit(jax.vmap(lambda v: ep.outcome(v)))

    # every perturbed input vector in one batch: per case and input, 2 central points + the window
    n_case, n_in, k = len(CASES), 7, args.points
    offsets = np.linspace(-args.window, args.window, k)
    rows = []
    for c in range(n_case):
        for i in range(n_in):
            for s in (-args.rel_step, args.rel_step, *offsets):
                v = CASES[c].copy()
                v[i] += s * ranges[i]
                rows.append(v)
    batch = np.stack(rows).astype(np.float32)
    t0 = time.perf_counter()
    out = np.asarray(outcome(jnp.asarray(batch)), np.float64)
    t_fwd = time.perf_counter() - t0
    from mjx_robust.systems.push.episode import Outcome, cost_from_outcome

    j = cost_from_outcome(Outcome(out[:, 0], out[:, 1]), ep.task).reshape(n_case, n_in, 2 + k)
    report = {
        "rel_step": args.rel_step,
        "window": args.window,
        "points": k,
        "ranges": dict(zip(NAMES, ranges.tolist())),
        "device": device_info(),
        "versions": versions(),
        "grad_seconds_with_compile": t_grad,
        "forward_seconds_with_compile": t_fwd,
        "cases": [],
    }
    print(f"{'case':>4} {'input':>6} {'J':>7} {'autodiff':>10} {'central':>10} {'lsq':>10} {'theil-sen':>10}  (per unit of the input)")
    for c in range(n_case):
        entry = {"inputs": dict(zip(NAMES, CASES[c].tolist())), "cost": values[c], "derivatives": {}}
        for i in range(n_in):
            h = args.rel_step * ranges[i]
            central = (j[c, i, 1] - j[c, i, 0]) / (2 * h)
            xs = offsets * ranges[i]
            ys = j[c, i, 2:]
            lsq = float(np.polyfit(xs, ys, 1)[0])
            ts = _theil_sen(xs, ys)
            ad = grads[c, i]
            entry["derivatives"][NAMES[i]] = {"autodiff": ad, "central": central, "lsq": lsq, "theil_sen": ts, "j_window": ys.tolist()}
            print(f"{c:4d} {NAMES[i]:>6} {values[c]:7.3f} {ad:10.3g} {central:10.3g} {lsq:10.3g} {ts:10.3g}")
        report["cases"].append(entry)

    # summary: sign agreement and ratio to the Theil-Sen slope where the slope is clearly nonzero
    agree, ratios = [], []
    for entry in report["cases"]:
        for name, d in entry["derivatives"].items():
            scale = abs(d["theil_sen"]) * ranges[NAMES.index(name)]
            if scale > 0.02:  # J changes by > 0.02 across the input's range at this slope
                agree.append(np.sign(d["autodiff"]) == np.sign(d["theil_sen"]))
                ratios.append(d["autodiff"] / d["theil_sen"])
    report["summary"] = {
        "compared": len(agree),
        "sign_agreement": float(np.mean(agree)) if agree else None,
        "ratio_autodiff_over_theil_sen": {
            "median": float(np.median(ratios)) if ratios else None,
            "q10": float(np.percentile(ratios, 10)) if ratios else None,
            "q90": float(np.percentile(ratios, 90)) if ratios else None,
        },
    }
    print(report["summary"])
    results.write_json(args.out, report)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
