"""Shared multi-robot physics: Bezier curves, tracking integrators, smooth minima, graph Laplacians."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_robust.errors import ConfigError
from mjx_robust.systems.common import (
    algebraic_connectivity,
    bernstein_basis,
    bezier,
    bezier_points,
    complement_basis,
    eigvalsh_safe,
    laplacian,
    saturate,
    soft_adjacency,
    softmax,
    softmin,
    track_double_integrator,
    track_single_integrator,
)
from mjx_robust.systems.search.model import soft_closest_approach


# -- Bezier ---------------------------------------------------------------------------
@pytest.mark.parametrize("n_control", [2, 3, 5, 7])
def test_bezier_passes_through_its_end_points(n_control):
    pts = jax.random.normal(jax.random.key(n_control), (4, n_control, 2))
    ends = bezier(pts, np.array([0.0, 1.0]))  # (2, 4, 2)
    np.testing.assert_allclose(ends[0], pts[:, 0], atol=1e-6)
    np.testing.assert_allclose(ends[1], pts[:, -1], atol=1e-6)


def test_bernstein_basis_is_a_partition_of_unity_and_degree_one_is_a_segment():
    s = np.linspace(0, 1, 17)
    for n in (1, 2, 5, 9):
        np.testing.assert_allclose(bernstein_basis(n, s).sum(axis=1), 1.0, atol=1e-12)
    a, b = np.array([0.3, -1.0]), np.array([2.0, 0.5])
    seg = bezier_points(bernstein_basis(2, s), jnp.asarray(np.stack([a, b]), jnp.float32))
    np.testing.assert_allclose(seg, (1 - s)[:, None] * a + s[:, None] * b, atol=1e-6)


def test_bezier_rejects_bad_input():
    with pytest.raises(ConfigError, match="at least 1 control point"):
        bernstein_basis(0, np.array([0.5]))
    with pytest.raises(ConfigError, match=r"\[0, 1\]"):
        bernstein_basis(3, np.array([1.5]))


# -- tracking -------------------------------------------------------------------------
def test_saturate_caps_speed_and_leaves_slow_velocities_alone():
    v = jax.random.normal(jax.random.key(0), (1000, 2)) * 3.0
    out = saturate(v, 0.2)
    speed = np.linalg.norm(np.asarray(out), axis=-1)
    assert speed.max() <= 0.2 * (1 + 1e-6)
    slow = np.linalg.norm(np.asarray(v), axis=-1) < 0.2
    np.testing.assert_allclose(np.asarray(out)[slow], np.asarray(v)[slow], rtol=1e-5)
    assert np.all(np.isfinite(np.asarray(jax.grad(lambda x: saturate(x, 0.2).sum())(jnp.zeros((3, 2))))))


def test_single_integrator_speed_cap_holds_on_every_step_and_it_reaches_a_static_target():
    dt, vmax = 0.1, 0.2
    start = jnp.zeros((5, 2))
    targets = jax.random.uniform(jax.random.key(1), (300, 5, 2), minval=-3, maxval=3)  # far, jumpy targets
    path = np.asarray(track_single_integrator(start, targets, dt, 1.0, vmax))
    steps = np.diff(np.concatenate([np.zeros((1, 5, 2)), path]), axis=0)
    speeds = np.linalg.norm(steps, axis=-1) / dt
    assert speeds.max() <= vmax * (1 + 1e-5), speeds.max()
    assert speeds.max() > 0.99 * vmax  # the cap binds
    goal = jnp.array([[0.5, -0.3]])
    path = np.asarray(track_single_integrator(jnp.zeros((1, 2)), jnp.broadcast_to(goal, (200, 1, 2)), dt, 1.0, vmax))
    # 0.58 m at 0.2 m/s takes ~3 s; then the P-controller converges geometrically (factor 0.9 a step)
    np.testing.assert_allclose(path[-1], goal, atol=1e-4)


def test_double_integrator_pd_settles_at_the_offset_a_constant_force_predicts():
    kp, kd, m, dt = 10.0, 5.0, 0.2, 0.05
    force = jnp.array([0.5, -0.25])
    target = jnp.array([[1.0, 2.0]])
    path, vel = track_double_integrator(
        jnp.zeros((1, 2)), jnp.broadcast_to(target, (600, 1, 2)), dt, kp, kd, m, lambda p: jnp.broadcast_to(force, p.shape)
    )
    # equilibrium: kp (r - p) + F = 0  ->  p = r + F / kp
    np.testing.assert_allclose(np.asarray(path[-1]), np.asarray(target + force / kp), atol=1e-5)
    np.testing.assert_allclose(np.asarray(vel[-1]), 0.0, atol=1e-5)


# -- smooth minima --------------------------------------------------------------------
def test_softmin_and_softmax_bracket_the_true_extremes():
    v = jax.random.normal(jax.random.key(2), (50,))
    b = 100.0
    lo, hi = float(softmin(v, b)), float(softmax(v, b))
    assert float(v.min()) - np.log(50) / b - 1e-6 <= lo <= float(v.min()) + 1e-6
    assert float(v.max()) - 1e-6 <= hi <= float(v.max()) + np.log(50) / b + 1e-6


@pytest.mark.parametrize("steps,chunk", [(137, 50), (20, 50)])
def test_blocked_soft_closest_approach_equals_the_one_shot_formula(steps, chunk):
    a = jax.random.uniform(jax.random.key(3), (steps, 4, 2))
    b_ = jax.random.uniform(jax.random.key(4), (steps, 3, 2))

    def direct(a):
        d = jnp.sqrt(jnp.sum((a[:, :, None, :] - b_[:, None, :, :]) ** 2, axis=-1) + 1e-12)
        return -jax.nn.logsumexp(-100.0 * d, axis=(0, 2)) / 100.0

    blocked = jax.jit(lambda a: soft_closest_approach(a, b_, 100.0, chunk))
    np.testing.assert_allclose(blocked(a), jax.jit(direct)(a), rtol=1e-5, atol=1e-6)
    g1 = jax.jit(jax.grad(lambda a: blocked(a).sum()))(a)
    g2 = jax.jit(jax.grad(lambda a: direct(a).sum()))(a)
    np.testing.assert_allclose(g1, g2, rtol=1e-4, atol=1e-6)


# -- graphs ---------------------------------------------------------------------------
def _complete(n, w=1.0):
    return w * (np.ones((n, n)) - np.eye(n))


@pytest.mark.parametrize("n", [2, 3, 5, 8])
def test_lambda2_of_complete_graph_is_n_and_of_path_graph_matches_formula(n):
    lam = float(algebraic_connectivity(laplacian(jnp.asarray(_complete(n)))))
    assert lam == pytest.approx(n, rel=1e-5)
    path = np.zeros((n, n))
    idx = np.arange(n - 1)
    path[idx, idx + 1] = path[idx + 1, idx] = 1.0
    assert float(algebraic_connectivity(laplacian(jnp.asarray(path)))) == pytest.approx(2 * (1 - np.cos(np.pi / n)), rel=1e-4, abs=1e-6)


def test_lambda2_of_disconnected_graph_is_zero():
    a = np.zeros((6, 6))
    a[:3, :3] = _complete(3)
    a[3:, 3:] = _complete(3, 2.0)
    assert abs(float(algebraic_connectivity(laplacian(jnp.asarray(a))))) < 1e-5
    assert abs(float(algebraic_connectivity(laplacian(jnp.zeros((4, 4)))))) < 1e-6


def test_complement_basis_is_orthonormal_and_orthogonal_to_ones():
    for n in (2, 5, 10):
        q = complement_basis(n)
        np.testing.assert_allclose(q.T @ q, np.eye(n - 1), atol=1e-12)
        np.testing.assert_allclose(q.T @ np.ones(n), 0.0, atol=1e-12)


def test_lambda2_gradient_stays_finite_at_repeated_eigenvalues():
    # a complete graph with equal weights: lambda_2 = ... = lambda_n = n (a 4-fold repeat for n = 5)
    positions = jnp.zeros((5, 2)) + jnp.array([0.1, -0.2])  # all drones at one point: every pair in range
    strengths = jnp.asarray(_complete(5))

    @jax.jit
    def lam2(p, s):
        return algebraic_connectivity(laplacian(soft_adjacency(p, s, 0.5)))

    gp, gs = jax.jit(jax.grad(lam2, argnums=(0, 1)))(positions, strengths)
    assert np.all(np.isfinite(np.asarray(gp))) and np.all(np.isfinite(np.asarray(gs)))
    # forward mode too (jvp through the custom rule)
    _, tangent = jax.jvp(lambda s: lam2(positions, s), (strengths,), (jnp.ones_like(strengths),))
    assert np.isfinite(float(tangent))
    # L is linear in the strengths, so lambda_2(c s) = c lambda_2(s): even at the repeat, the derivative
    # along the strengths themselves is exactly lambda_2 (= 5 sigmoid(20 R^2) here)
    assert float(tangent) == pytest.approx(float(lam2(positions, strengths)), rel=1e-4)


def test_lambda2_gradient_matches_central_differences_away_from_repeats():
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        n = 6
        p = jnp.asarray(rng.uniform(0, 0.8, (n, 2)))
        w = rng.uniform(0.2, 1.0, (n, n))
        s = jnp.asarray(np.triu(w, 1) + np.triu(w, 1).T)

        @jax.jit
        def f(p):
            return algebraic_connectivity(laplacian(soft_adjacency(p, s, 0.5)))

        g = np.asarray(jax.grad(f)(p))
        h = 1e-6
        fd = np.zeros_like(g)
        for idx in np.ndindex(*g.shape):
            e = np.zeros(g.shape)
            e[idx] = h
            fd[idx] = (float(f(p + e)) - float(f(p - e))) / (2 * h)
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-8)


def test_eigvalsh_safe_agrees_with_jax_eigvalsh_and_its_gradient_when_eigenvalues_are_distinct():
    a = jax.random.normal(jax.random.key(5), (7, 7))
    m = a @ a.T
    np.testing.assert_allclose(eigvalsh_safe(m), jnp.linalg.eigvalsh(m), rtol=1e-5, atol=1e-5)
    weights = jnp.arange(7.0)
    g1 = jax.grad(lambda m: jnp.dot(weights, eigvalsh_safe(m)))(m)
    g2 = jax.grad(lambda m: jnp.dot(weights, jnp.linalg.eigvalsh(m)))(m)
    np.testing.assert_allclose(0.5 * (g1 + g1.T), 0.5 * (g2 + g2.T), rtol=1e-3, atol=1e-4)
