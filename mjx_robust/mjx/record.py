"""Rerun drawing of episodes of any :class:`~mjx_robust.mjx.MjxSystem`, replayed on CPU MuJoCo.

Each episode is a subtree ``{path}``: ``bodies/<body>`` gets a ``Transform3D`` per control step
on the ``sim_time`` timeline with its geoms under it (capsules, boxes, spheres, cylinders as
capsules, ellipsoids as spheres, meshes; planes are drawn as a flat box), static; ``info`` a
text with the sample's exogenous values, the cost and the outcome class. Geoms of the world
body are drawn once, static. Bodies are coloured by the episode's cost (blue: fine, red:
failed) unless the model gives them a colour of their own.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from mjx_robust.mjx.cpu import cpu_trajectories, evaluate, mjx_trajectories

__all__ = ["log_episode", "record_designs"]


def _xyzw(wxyz) -> np.ndarray:
    wxyz = np.asarray(wxyz, dtype=np.float64)
    return np.concatenate([wxyz[..., 1:], wxyz[..., :1]], axis=-1)


def _geoms(rr, path: str, model, body: int) -> None:
    import mujoco

    for g in range(model.ngeom):
        if model.geom_bodyid[g] != body:
            continue
        name = model.geom(g).name or f"geom{g}"
        pos, quat, size = model.geom_pos[g], model.geom_quat[g], model.geom_size[g]
        rgba = (np.clip(model.geom_rgba[g], 0, 1) * 255).astype(np.uint8)
        kind = int(model.geom_type[g])
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        axis = rot.reshape(3, 3)[:, 2]
        if kind in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
            rr.log(
                f"{path}/{name}",
                rr.Capsules3D(
                    lengths=[2 * size[1]], radii=[size[0]], translations=[pos - axis * size[1]], quaternions=[_xyzw(quat)], colors=[rgba]
                ),
                static=True,
            )
        elif kind == int(mujoco.mjtGeom.mjGEOM_BOX):
            rr.log(
                f"{path}/{name}",
                rr.Boxes3D(half_sizes=[size], centers=[pos], quaternions=[_xyzw(quat)], colors=[rgba], fill_mode="solid"),
                static=True,
            )
        elif kind in (int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)):
            rr.log(
                f"{path}/{name}", rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], centers=[pos], colors=[rgba], fill_mode="solid"), static=True
            )
        elif kind == int(mujoco.mjtGeom.mjGEOM_PLANE):
            half = [size[0] if size[0] > 0 else 5.0, size[1] if size[1] > 0 else 5.0, 0.001]
            rr.log(
                f"{path}/{name}",
                rr.Boxes3D(half_sizes=[half], centers=[pos], quaternions=[_xyzw(quat)], colors=[[200, 200, 200, 255]]),
                static=True,
            )
        elif kind == int(mujoco.mjtGeom.mjGEOM_MESH):
            mesh = model.geom_dataid[g]
            va, vn = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            fa, fn = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
            verts = model.mesh_vert[va : va + vn] @ rot.reshape(3, 3).T + pos
            rr.log(f"{path}/{name}", rr.Mesh3D(vertex_positions=verts, triangle_indices=model.mesh_face[fa : fa + fn]), static=True)


def log_episode(rr, path: str, system, x, y: dict[str, Any], offset=(0.0, 0.0, 0.0)) -> dict[str, Any]:
    """Replay design ``x`` against one sample ``y`` on CPU MuJoCo and log it under ``path``."""

    ys = {k: np.asarray(v)[None] for k, v in y.items()}
    traj, (xpos, xquat) = cpu_trajectories(system, x, ys, keep_bodies=True)
    res = evaluate(system, traj)
    cost, code = float(res["cost"][0]), int(res["code"][0])
    model = system.mj_model
    times = np.arange(1, system.steps + 1) * system.timestep
    rr.log(path, rr.Transform3D(translation=offset), static=True)
    _geoms(rr, f"{path}/world", model, 0)
    for b in range(1, model.nbody):
        bpath = f"{path}/bodies/{model.body(b).name or f'body{b}'}"
        _geoms(rr, bpath, model, b)
        rr.send_columns(
            bpath,
            indexes=[rr.TimeColumn("sim_time", duration=times)],
            columns=rr.Transform3D.columns(translation=xpos[0, :, b], quaternion=_xyzw(xquat[0, :, b])),
        )
    values = ", ".join(f"{k}={np.array2string(np.asarray(v), precision=3)}" for k, v in sorted(y.items()))
    outcome = system.outcomes[code] if 0 <= code < len(system.outcomes) else str(code)
    rr.log(f"{path}/info", rr.TextDocument(f"exogenous: {values}\noutcome (CPU MuJoCo): {outcome}; J = {cost:.3f}"), static=True)
    return {"cost": cost, "outcome": outcome}


def record_designs(system, artifacts, k: int, spacing: float = 1.5) -> None:
    """The worst ``k`` predicted failures (by the MJX cost) before and after repair, side by side."""
    import rerun as rr

    if k <= 0:
        return
    for stage, design, failures, shift in (
        ("before", artifacts.initial_design, artifacts.before_failures, 0.0),
        ("after", artifacts.design, artifacts.failures, 2 * spacing * max(k, 1)),
    ):
        ys = jax.tree.map(np.asarray, failures)
        n = int(np.shape(next(iter(ys.values())))[0])
        costs = evaluate(system, mjx_trajectories(system, design, ys))["cost"]
        order = np.argsort(-np.where(np.isfinite(costs), costs, np.inf))[: min(k, n)]
        for rank, i in enumerate(order):
            y = {name: v[i] for name, v in ys.items()}
            log_episode(rr, f"{stage}/episode_{rank}", system, design, y, (0.0, shift + spacing * rank, 0.0))
