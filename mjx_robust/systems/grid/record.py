"""The grid's rerun drawing: the network under the design and each predicted failure, before and after."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.recording import cost_colors
from mjx_robust.systems.grid.dispatch import DispatchProblem
from mjx_robust.systems.grid.layout import spring_layout
from mjx_robust.systems.grid.setup import dispatch_problem

__all__ = ["record"]


def _snapshot_fn(dispatch: DispatchProblem):
    """One compiled function giving what a drawing needs, for a design and line multipliers."""

    def snapshot(x, s):
        r = dispatch.evaluate(x, None, s)
        return {
            "cost": r["cost"],
            "generation_cost": r["generation_cost"],
            "violation": r["violation"],
            "violations": r["violations"],
            "vm": r["flow"].vm,
            "converged": r["flow"].converged,
            "iterations": r["flow"].iterations,
            "loading": dispatch.line_loading(r),
        }

    return jax.jit(snapshot)


def _draw(prefix: str, dispatch: DispatchProblem, snapshot, pos: np.ndarray, x, y, label: str) -> None:
    import rerun as rr

    net = dispatch.network
    ones = np.ones(net.n_line, dtype=np.float32)
    s = ones if y is None else (1.0 / (1.0 + np.exp(-np.asarray(y, dtype=np.float64)))).astype(np.float32)
    intact = jax.device_get(snapshot(x, ones))
    result = jax.device_get(snapshot(x, s))
    loading = np.asarray(result["loading"], dtype=float)
    rated = (net.rate_a > 0) & (net.rate_a < 9000)  # MATPOWER's 9900 means "no rating"
    reference = max(float(np.max(intact["loading"])), 1e-9)
    ratio = np.where(rated, loading * net.base_mva / np.where(rated, net.rate_a, 1.0), loading / reference)
    failed = s < 0.5
    strips = np.stack([pos[net.line_from], pos[net.line_to]], axis=1)
    colors = cost_colors(ratio, lo=0.0, hi=max(1.0, float(np.nanmax(ratio))))
    colors[failed] = (90, 90, 90)
    radii = np.where(failed, 0.002, 0.004 + 0.004 * np.clip(ratio, 0, 2))
    labels = [
        f"{net.bus_ids[a]}-{net.bus_ids[b]} {'FAILED ' if bad else ''}s={sv:.2f} loading={r:.2f}"
        for a, b, bad, sv, r in zip(net.line_from, net.line_to, failed, s, ratio)
    ]
    rr.log(f"{prefix}/lines", rr.LineStrips2D(strips, colors=colors, radii=radii, labels=labels, show_labels=False))
    vm = np.asarray(result["vm"], dtype=float)
    over = np.maximum(vm - net.vmax, 0) + np.maximum(net.vmin - vm, 0)
    bus_colors = np.where(over[:, None] > 1e-6, np.array([230, 40, 40]), np.array([40, 160, 70])).astype(np.uint8)
    is_gen = np.zeros(net.n_bus, dtype=bool)
    is_gen[net.gen_bus] = True
    rr.log(
        f"{prefix}/buses",
        rr.Points2D(
            pos,
            colors=bus_colors,
            radii=np.where(is_gen, 0.02, 0.012),
            labels=[f"{b}{' G' if g else ''} |V|={v:.3f}" for b, g, v in zip(net.bus_ids, is_gen, vm)],
        ),
    )
    parts = {k: float(v) for k, v in result["violations"].items()}
    failed_names = [
        f"{net.bus_ids[a]}-{net.bus_ids[b]} (s={sv:.3f})" for a, b, sv, bad in zip(net.line_from, net.line_to, s, failed) if bad
    ]
    text = "\n".join(
        [
            f"# {label}",
            f"cost J = {float(result['cost']):.4f} (generation {float(result['generation_cost']):.4f}, "
            f"violation {float(result['violation']):.4f} p.u. x L = {dispatch.penalty:g})",
            f"power flow converged: {bool(result['converged'])} ({int(result['iterations'])} Newton iterations)",
            "violations (p.u.): " + ", ".join(f"{k} {v:.4f}" for k, v in parts.items()),
            f"failed lines (admittance below 50 %): {', '.join(failed_names) if failed_names else 'none'}",
            "line colour: loading relative to the intact network's most loaded line (blue low, red high); grey = failed",
            "bus colour: red = voltage outside [VMIN, VMAX]; large dots = generator buses",
        ]
    )
    rr.log(f"{prefix}/summary", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))


def record(scenario, artifacts) -> None:
    """Draw the network for the design and each predicted failure, before and after repair.

    Entities: ``{before,after}/design/{lines,buses,summary}`` (the design on the intact
    network) and ``{before,after}/failure_{i}/...`` (the design under predicted failure i).
    """
    dispatch = dispatch_problem(scenario.params)
    snapshot = _snapshot_fn(dispatch)
    pos = spring_layout(dispatch.network)
    for stage, design, failures in (
        ("before", artifacts.initial_design, artifacts.before_failures),
        ("after", artifacts.design, artifacts.failures),
    ):
        x = jax.tree.map(jnp.asarray, design)
        _draw(f"{stage}/design", dispatch, snapshot, pos, x, None, f"{stage} repair: design on the intact network")
        ys = np.asarray(failures)
        for i in range(ys.shape[0]):
            _draw(f"{stage}/failure_{i}", dispatch, snapshot, pos, x, ys[i], f"{stage} repair: predicted failure {i}")
