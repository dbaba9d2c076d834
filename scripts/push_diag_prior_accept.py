#!/usr/bin/env python
"""push-franka diagnostic: MALA acceptance on the design and object priors alone (no physics).

Shows why the scenario uses design-prior walls of sharpness 4 and tau_y = 1e-4 (benchmarks/push.md):
64 chains, 20 blackjax MALA steps from prior samples.

    python scripts/push_diag_prior_accept.py
"""

from mjx_robust import xla_cpu

xla_cpu.apply()
import blackjax
import jax
import jax.numpy as jnp

from mjx_robust.push.policy import ObjectPrior, PolicyConfig, design_prior


def acc(logp, x0s, tau, steps=20):
    mala = blackjax.mala(logp, tau)

    def chain(x0, key):
        st = mala.init(x0)

        def body(st, k):
            st, info = mala.step(k, st)
            return st, info.acceptance_rate

        _, a = jax.lax.scan(body, st, jax.random.split(key, steps))
        return a.mean()

    return float(
        jnp.mean(jax.jit(jax.vmap(chain))(x0s, jax.random.split(jax.random.key(1), x0s.shape[0] if not isinstance(x0s, dict) else 64)))
    )


prior = ObjectPrior()
ys = jax.vmap(prior.sample)(jax.random.split(jax.random.key(0), 64))
for tau in (1e-2, 1e-3, 1e-4):
    print("y prior only, tau", tau, acc(prior.log_prob, ys, tau))
cfg = PolicyConfig()
for sh in (50.0, 4.0):
    dp = design_prior(cfg, sharpness=sh)
    xs = jax.vmap(dp.sample)(jax.random.split(jax.random.key(0), 64))
    for tau in (1e-2, 1e-3):
        print("x prior only, sharpness", sh, "tau", tau, acc(dp.log_prob, xs, tau))
