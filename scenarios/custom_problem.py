#!/usr/bin/env python
"""Define your own system and predict/repair it, without touching the library.

A damped mass on a spring must stay within a band
while an unknown, smoothly varying force pushes it. The design is the controller's
(kp, kd) gains; the exogenous parameters are the force's Fourier coefficients.

    python scenarios/custom_problem.py [--rounds 30] [--out runs/custom]
"""

from __future__ import annotations

import argparse
import json
import sys

import jax
import jax.numpy as jnp

import mjx_robust as mr

DT, STEPS, BAND = 0.02, 200, 0.3


def simulate(gains, force_coeffs):
    """S(x, y): the mass's position over time under PD control and the disturbance."""
    kp, kd = gains[0], gains[1]
    t = jnp.arange(STEPS) * DT
    freqs = jnp.arange(1, force_coeffs.shape[0] + 1)
    force = jnp.sum(force_coeffs[:, None] * jnp.sin(freqs[:, None] * t[None, :]), axis=0)

    def step(state, f):
        pos, vel = state
        acc = f - kp * pos - kd * vel - 0.1 * vel
        vel = vel + DT * acc
        pos = pos + DT * vel
        return (pos, vel), pos

    _, path = jax.lax.scan(step, (0.0, 0.0), force)
    return path


def cost(gains, force_coeffs):
    """J: 10 x the smooth max of |position| over time relative to the band, plus an effort term.

    The scale matters: the failure posterior is p_y0(y) exp(J), so J must change by
    several units between benign and bad disturbances for prediction to focus on the bad ones.
    """
    path = simulate(gains, force_coeffs)
    peak = jax.nn.logsumexp(100.0 * jnp.abs(path)) / 100.0  # smooth max, within log(200)/100 of the max
    return 10.0 * peak / BAND + 0.02 * (gains[0] + gains[1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    problem = mr.Problem(
        cost=cost,
        design_prior=mr.priors.SmoothUniform(low=[0.5, 0.1], high=[40.0, 10.0]),
        failure_prior=mr.priors.Normal(0.0, 1.0, shape=(4,)),
        failure_level=10.0,  # J >= 10: the mass left the band
        name="spring-mass",
    )
    key = jax.random.key(args.seed)
    k_run, k_stress = jax.random.split(key)
    result = mr.predict_and_repair(
        problem,
        k_run,
        rounds=args.rounds,
        substeps=10,
        n_designs=8,
        n_failures=16,
        step_size_design=0.05,
        step_size_failure=0.02,
        quench_rounds=min(3, args.rounds),
    )
    report = mr.stress_test(problem, result.design, k_stress, n=20_000, predicted_failures=result.failures)
    print(
        json.dumps(
            {
                "gains": [float(v) for v in result.design],
                "test_cost_first_round": float(result.history["test_cost_mean"][0]),
                "test_cost_last_round": float(result.history["test_cost_mean"][-1]),
                "predicted_worst": report["predicted"]["max"],
                "observed_worst": report["observed"]["max"],
                "p_worse_than_predicted": report["p_worse_than_predicted"],
                "failure_rate": report["failure_rate"],
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
