"""Rerun drawing of push episodes: the arm and the object as shapes moving over time.

The predicted failures are replayed on CPU MuJoCo with the scene's own (MJX) settings, which
is cheaper to record step by step than MJX and follows the same physics to within the
tolerance :mod:`tests.test_push` checks. Each drawn episode is a subtree
``{stage}/episode_{i}`` (``stage`` = ``before`` / ``after``), shifted sideways so that all of
them are visible at once (``before`` at x = 0, ``after`` at x = 2 m):

* ``.../bodies/<body>``: a ``Transform3D`` per time step on the ``sim_time`` timeline, under it
  the body's collision and visual shapes (capsules, boxes, the scaled prism as a mesh), static;
* ``.../table``: the table top;
* ``.../info``: a text document with the object's parameters, the plan and the outcome.

The object is coloured by the episode's cost (blue: fine, red: failed).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from mjx_robust.recording import cost_colors
from mjx_robust.systems.push.cpu import CpuSettings, cpu_model, run_cpu_episode
from mjx_robust.systems.push.episode import OUTCOMES, classify, cost_from_outcome
from mjx_robust.systems.push.scene import ObjectParams
from mjx_robust.systems.push.setup import PushSetup, make_push
from mjx_robust.systems.push.validate import mjx_outcomes, plans

__all__ = ["record", "log_episode"]

_SKIP_GEOMS = {"push_table/table_top", "push_table/table_slab"}


def _xyzw(wxyz: np.ndarray) -> np.ndarray:
    wxyz = np.asarray(wxyz, dtype=np.float64)
    return np.concatenate([wxyz[..., 1:], wxyz[..., :1]], axis=-1)


def _short(name: str) -> str:
    return name.rstrip("/").split("/")[-1] or "body"


def _body_shapes(rr, path: str, model: mujoco.MjModel, body: int, color) -> None:
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != body or model.geom(g).name in _SKIP_GEOMS:
            continue
        name = _short(model.geom(g).name) or f"geom{g}"
        pos, quat, size = model.geom_pos[g], model.geom_quat[g], model.geom_size[g]
        rgba = (np.clip(model.geom_rgba[g], 0, 1) * 255).astype(np.uint8)
        kind = model.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, quat)
            start = pos - rot.reshape(3, 3)[:, 2] * size[1]
            rr.log(
                f"{path}/{name}",
                rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]], translations=[start], quaternions=[_xyzw(quat)], colors=[rgba]),
                static=True,
            )
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            rr.log(
                f"{path}/{name}",
                rr.Boxes3D(half_sizes=[size], centers=[pos], quaternions=[_xyzw(quat)], colors=[rgba], fill_mode="solid"),
                static=True,
            )
        elif kind == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = model.geom_dataid[g]
            va, vn = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            fa, fn = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, quat)
            verts = model.mesh_vert[va : va + vn] @ rot.reshape(3, 3).T + pos
            faces = model.mesh_face[fa : fa + fn]
            rr.log(f"{path}/{name}", rr.Mesh3D(vertex_positions=verts, triangle_indices=faces, albedo_factor=color), static=True)


def log_episode(
    rr,
    path: str,
    setup: PushSetup,
    y: np.ndarray,
    plan: np.ndarray,
    offset: tuple[float, float, float],
    settings: CpuSettings | None = None,
) -> dict[str, Any]:
    """Replay one episode on CPU and log it under ``path``; returns its outcome summary."""

    ep = setup.episode
    obj = ObjectParams(*(float(v) for v in y[:5]))
    model = cpu_model(ep, obj, settings or CpuSettings.like_mjx())
    res = run_cpu_episode(ep, model, plan, obj, keep=True)
    cost = float(cost_from_outcome(res.outcome, ep.task))
    code = int(classify(res.outcome, ep.task))
    color = cost_colors(np.array([cost]), lo=0.0, hi=2.0)[0]
    times = np.arange(1, res.qpos.shape[0] + 1) * res.timestep

    rr.log(path, rr.Transform3D(translation=offset), static=True)
    rr.log(
        f"{path}/table",
        rr.Boxes3D(half_sizes=[[0.8, 0.6, 0.01]], centers=[[0.45, 0.0, -0.01]], colors=[[150, 125, 100]], fill_mode="solid"),
        static=True,
    )
    sc = setup.scene
    bodies = list(sc.arm_body_ids) + [model.body("franka_like_arm/link0").id, sc.body_object]
    for b in bodies:
        bpath = f"{path}/bodies/{_short(model.body(b).name)}"
        object_color = np.append(color, 255).astype(np.uint8) if b == sc.body_object else None
        _body_shapes(rr, bpath, model, b, object_color)
        rr.send_columns(
            bpath,
            indexes=[rr.TimeColumn("sim_time", duration=times)],
            columns=rr.Transform3D.columns(translation=res.xpos[:, b], quaternion=_xyzw(res.xquat[:, b])),
        )
    tilt_deg = float(np.degrees(np.arccos(np.clip(1 - res.outcome.tilt, -1, 1))))
    text = (
        f"object: h={y[0]:.3f} m, r={y[1]:.3f} m, m={y[2]:.2f} kg, mu={y[3]:.2f}, h_com={y[4]:.3f} m\n"
        f"observed: h={y[5]:.3f} m, r={y[6]:.3f} m\n"
        f"plan: push height {plan[0]:.3f} m, force {plan[1]:.1f} N\n"
        f"outcome (CPU MuJoCo, MJX settings): {OUTCOMES[code]}; max tilt {tilt_deg:.1f} deg, moved {100 * res.outcome.displacement:.1f} cm; J = {cost:.3f}"
    )
    rr.log(f"{path}/info", rr.TextDocument(text), static=True)
    return {"cost": cost, "outcome": OUTCOMES[code]}


def record(scenario, artifacts) -> None:
    """The scenario's recorder: the worst predicted failures before and after repair."""
    import rerun as rr

    setup = make_push(scenario.params)
    k = int(setup.params.record_episodes)
    if k == 0:
        return
    for stage, design, failures, x_shift in (
        ("before", artifacts.initial_design, artifacts.before_failures, 0.0),
        ("after", artifacts.design, artifacts.failures, 2.0),
    ):
        ys = np.asarray(failures, dtype=np.float64).reshape(-1, 7)
        pl = plans(setup, design, ys)
        # rank by the MJX cost the engine saw, replay the k worst on CPU

        out = mjx_outcomes(setup, pl, ys, batch=ys.shape[0])
        costs = cost_from_outcome(out, setup.episode.task)
        order = np.argsort(-np.where(np.isfinite(costs), costs, np.inf))[:k]
        for rank, i in enumerate(order):
            log_episode(rr, f"{stage}/episode_{rank}", setup, ys[i], pl[i], (x_shift, 1.0 * rank, 0.0))
