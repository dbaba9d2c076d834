"""Your own MuJoCo model in 30 lines: dm-control's pendulum, held upright by a PD controller.

    python scenarios/own_mujoco_model.py [--kp 6 --kd 1]     # build it, replay 200 samples on MJX and CPU MuJoCo
    mjx-robust run pendulum-pd --import scenarios/own_mujoco_model.py --out runs/pendulum
    mjx-robust validate runs/pendulum --backend cpu --samples 1000 --import scenarios/own_mujoco_model.py

The motor gives at most 1 N m, gravity about 4.9 N m per radian of lean: a push tips it over.
"""

from mjx_robust import xla_cpu

xla_cpu.apply()  # MJX's XLA flags on CPU: before anything creates a JAX array (no effect on GPUs)

import dataclasses  # noqa: E402
import functools  # noqa: E402

import jax.numpy as jnp  # noqa: E402

import mjx_robust as mr  # noqa: E402
from mjx_robust import mjx as mrx  # noqa: E402
from mjx_robust.systems.suite.scenes import no_energy, suite_xml  # noqa: E402


@dataclasses.dataclass(frozen=True)
class Params:
    duration: float = 2.0  # s
    fall: float = 0.25  # rad: failure when the pendulum leans further


@functools.lru_cache(maxsize=4)
def pendulum(p: Params = Params()) -> mrx.MjxSystem:
    def lean(traj):  # the largest lean over the episode, in units of the failure angle
        return jnp.max(jnp.abs(traj.qpos[:, 0])) / p.fall

    return mrx.build(
        suite_xml("pendulum"),  # any MJCF file, string, MjSpec or MjModel
        edit=no_energy,  # MJX does not implement the energy flag the suite sets
        policy=lambda k, obs, t: jnp.clip(-k[0] * obs[0] - k[1] * obs[1], -1.0, 1.0)[None],  # PD, obs = (qpos, qvel)
        design_prior=mr.priors.SmoothUniform(0.0, 10.0, (2,)),  # (kp, kd)
        perturbations=[
            mrx.body_mass("pole", mr.priors.SmoothUniform(0.7, 1.3, ())),  # x the model's mass
            mrx.joint_damping("hinge", mr.priors.SmoothUniform(0.0, 0.2, ())),  # N m s/rad
            mrx.actuator_gain("torque", mr.priors.SmoothUniform(0.8, 1.0, ())),  # a weaker motor
            mrx.initial_qpos("hinge", mr.priors.Normal(0.0, 1.0, ()), unit=0.02),  # rad
            mrx.push("pole", mr.priors.Normal(0.0, 1.0, (1,)), start=0.5, duration=0.1, unit=1.0),  # N along x
        ],
        cost=lambda traj: jnp.minimum(lean(traj), 3.0),
        margin=lambda traj: lean(traj) - 1.0,  # failure iff >= 0
        duration=p.duration,
        failure_level=1.0,
        name="pendulum-pd",
    )


def _validate(scenario, artifacts, backend, samples, seed):
    designs = {"initial": artifacts.initial_design, "repaired": artifacts.design}
    return mrx.validate_designs(pendulum(scenario.params), designs, samples, seed)


mr.scenarios.register(
    mr.scenarios.ScenarioSpec(
        name="pendulum-pd",
        description="dm-control's pendulum held upright by a PD controller (MJX builder example)",
        failure="J >= 1: it leans past 0.25 rad",
        params=Params(),
        make_problem=lambda p: pendulum(p).problem,
        run={"rounds": 5, "substeps": 3, "n_designs": 4, "n_failures": 8, "step_size_design": 1e-2, "step_size_failure": 1e-3},
        validate=_validate,
    ),
    replace=True,
)


def main(argv=None) -> int:
    """Replay one PD design on MJX and on CPU MuJoCo over the same prior samples, and compare."""
    import argparse
    import json

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kp", type=float, default=6.0, help="proportional gain (default 6)")
    ap.add_argument("--kd", type=float, default=1.0, help="derivative gain (default 1)")
    ap.add_argument("--samples", type=int, default=200, help="prior samples replayed on both back ends (default 200)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    label = f"kp={args.kp:g}, kd={args.kd:g}"
    report = mrx.validate_designs(pendulum(), {label: jnp.asarray([args.kp, args.kd])}, n=args.samples, seed=args.seed)
    row = report[label]
    print(json.dumps({k: row[k] for k in ("cpu", "mjx", "class_agreement_per_class")}, indent=1))
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
