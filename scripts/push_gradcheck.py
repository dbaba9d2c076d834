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
benchmarks/push/README.md.

    python scripts/push_gradcheck.py --out benchmarks/push/push_gradcheck.json
"""

from __future__ import annotations

import argparse
import sys
import time

from mjx_robust import xla_cpu

xla_cpu.apply()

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

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rel-step", type=float, default=1e-2, help="central-difference step, fraction of each input's range")
    ap.add_argument("--window", type=float, default=0.05, help="regression half-window, fraction of each input's range")
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--out", default="benchmarks/push/push_gradcheck.json")
    args = ap.parse_args(argv)

    setup = make_push({})
    p, pol = setup.params, setup.policy
    ranges = np.array(
        [
            pol.z_max - pol.z_min,
            pol.f_max - pol.f_min,
            p.objects.height[1] - p.objects.height[0],
            p.objects.radius[1] - p.objects.radius[0],
            p.objects.mass[1] - p.objects.mass[0],
            p.objects.friction[1] - p.objects.friction[0],
            (p.objects.com[1] - p.objects.com[0]) * p.objects.height[1],
        ],
        np.float32,
    )
    ep = setup.episode
    task = ep.task

    # every input vector in one batch of the episode's compiled lanes (values and one tangent
    # each): per case and input, 2 central points + the window's points, each with the
    # direction of that input, so the pathwise derivative is known at every window point too
    n_case, n_in, k = len(CASES), 7, args.points
    offsets = np.linspace(-args.window, args.window, k)
    rows, dirs = [], []
    for c in range(n_case):
        for i in range(n_in):
            for s in (0.0, -args.rel_step, args.rel_step, *offsets):
                v = CASES[c].copy()
                v[i] += s * ranges[i]
                rows.append(v)
                dirs.append(np.eye(7, dtype=np.float32)[i])
    t0 = time.perf_counter()
    out, tan = ep.host_lanes(np.stack(rows), np.stack(dirs))
    t_lanes = time.perf_counter() - t0
    out, tan = np.asarray(out, np.float64), np.asarray(tan, np.float64)
    from mjx_robust.systems.push.episode import TIP_CAP, Outcome, cost_from_outcome

    j_all = cost_from_outcome(Outcome(out[:, 0], out[:, 1]), task)
    # dJ along the direction: the active branch of J = max(min(tilt / level, 4), 2 - d / clear)
    tip = out[:, 0] / task.tilt_level
    tip_active = np.minimum(tip, TIP_CAP) >= 2.0 - out[:, 1] / task.clear_distance
    dj_all = np.where(tip_active, np.where(tip < TIP_CAP, tan[:, 0] / task.tilt_level, 0.0), -tan[:, 1] / task.clear_distance)
    shape = (n_case, n_in, 3 + k)
    j_all, dj_all = j_all.reshape(shape), dj_all.reshape(shape)
    values = j_all[:, 0, 0]
    grads = dj_all[:, :, 0]
    j = j_all[:, :, 1:]
    dj_window = dj_all[:, :, 3:]
    t_grad = t_fwd = t_lanes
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
    print(
        f"{'case':>4} {'input':>6} {'J':>7} {'autodiff':>10} {'ad-mean':>10} {'central':>10} {'lsq':>10} {'theil-sen':>10}  (per unit of the input)"
    )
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
            ad_mean = float(np.mean(dj_window[c, i]))
            entry["derivatives"][NAMES[i]] = {
                "autodiff": ad,
                "autodiff_window_mean": ad_mean,
                "autodiff_window": dj_window[c, i].tolist(),
                "central": central,
                "lsq": lsq,
                "theil_sen": ts,
                "j_window": ys.tolist(),
            }
            print(f"{c:4d} {NAMES[i]:>6} {values[c]:7.3f} {ad:10.3g} {ad_mean:10.3g} {central:10.3g} {lsq:10.3g} {ts:10.3g}")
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
    # the stated tolerance (benchmarks/push/README.md): the window-averaged pathwise derivative
    # has the sign of the window's least-squares slope and is within a factor 2 of it, for
    # every compared (case, input) pair whose slope moves J by > 0.02 across the input's range
    checked = []
    for c, entry in enumerate(report["cases"]):
        for name, d in entry["derivatives"].items():
            if abs(d["lsq"]) * ranges[NAMES.index(name)] > 0.02:
                r = d["autodiff_window_mean"] / d["lsq"]
                checked.append({"case": c, "input": name, "ratio_window_mean_over_lsq": r, "ok": bool(0.5 <= r <= 2.0)})
    report["summary"]["window_mean_vs_lsq"] = {
        "tolerance": "same sign and ratio in [0.5, 2]",
        "pairs": checked,
        "met": int(sum(p["ok"] for p in checked)),
        "of": len(checked),
    }
    print(report["summary"])
    results.write_json(args.out, report)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
