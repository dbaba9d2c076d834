"""The episode's host call (``physics_call=host``) against the inline episode: same values and gradients.

For the (plan, object) cases of ``scripts/push_gradcheck.py`` (100-step episodes, the scenario's
settings), ``J`` and ``dJ/d(z, F, h, r, m, mu, h_com)`` through :meth:`PushEpisode.cost` with the
episode traced into the caller (``inline``) and run as one separately compiled host call
(``host``); prints both, the largest differences and each mode's first-call (compile) time.

    python scripts/push_host_check.py --out runs/push_host_check.json
"""

from __future__ import annotations

import argparse
import json
import os
import time

from mjx_robust.xla_cpu import cpu_xla_flags

os.environ["XLA_FLAGS"] = cpu_xla_flags(os.environ.get("XLA_FLAGS"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

CASES = np.array(
    [
        [0.05, 8.0, 0.15, 0.15, 0.5, 0.6, 0.06],
        [0.05, 12.0, 0.15, 0.15, 0.5, 0.4, 0.06],
        [0.04, 3.0, 0.12, 0.2, 0.8, 0.9, 0.05],
        [0.18, 22.0, 0.2, 0.1, 1.0, 1.0, 0.17],
    ],
    dtype=np.float32,
)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--modes", default="host,inline")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from mjx_robust.systems.push.scenarios import make_push
    from mjx_robust.systems.push.scene import ObjectParams

    res = {}
    for mode in args.modes.split(","):
        ep = make_push({"physics_call": mode}).episode

        def cost(v, ep=ep):
            return ep.cost((v[0], v[1]), ObjectParams(*(v[i] for i in range(2, 7))))

        t0 = time.perf_counter()
        values, grads = jax.jit(jax.vmap(jax.value_and_grad(cost)))(jnp.asarray(CASES))
        jax.block_until_ready(grads)
        res[mode] = {
            "first_call_s": round(time.perf_counter() - t0, 1),
            "J": np.asarray(values).tolist(),
            "grad": np.asarray(grads).tolist(),
        }
        print(mode, json.dumps(res[mode]), flush=True)
    doc = {"cases": CASES.tolist(), "results": res, "load_after": os.getloadavg()}
    if len(res) == 2:
        a, b = (res[m] for m in args.modes.split(","))
        doc["max_abs_diff_J"] = float(np.max(np.abs(np.subtract(a["J"], b["J"]))))
        doc["max_abs_diff_grad"] = float(np.max(np.abs(np.subtract(a["grad"], b["grad"]))))
        doc["max_abs_grad"] = float(np.max(np.abs(b["grad"])))
        print({k: doc[k] for k in ("max_abs_diff_J", "max_abs_diff_grad", "max_abs_grad")})
    if args.out:
        tmp = args.out + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(doc, fh, indent=1)
        os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
