"""The uncovered-arena measure of a search plan: 0 when the seekers see everything, more for a plan that stays put."""

import dataclasses

import numpy as np
import pytest

from mjx_robust.errors import ConfigError
from mjx_robust.systems.search.coverage import arena_grid, env_from_params, uncovered_fraction
from mjx_robust.systems.search.model import SearchEnv

ENV = SearchEnv(n_seek=1, n_hide=1, width=2.0, height=1.0, duration=20.0, dt=0.5, sensing_range=0.25)


def test_arena_grid_covers_the_arena_evenly():
    pts = arena_grid(2.0, 1.0, 0.5)
    assert pts.shape == (8, 2) and np.allclose(pts.mean(axis=0), 0.0)
    assert pts[:, 0].min() == pytest.approx(-0.75) and pts[:, 1].max() == pytest.approx(0.25)


def test_a_sweeping_seeker_leaves_less_uncovered_than_a_parked_one():
    start = ENV.seeker_start()[0]
    parked = np.tile(start, (1, ENV.n_control, 1))
    sweep = np.array([[[-0.8, 0.0], [-0.3, 0.3], [0.2, -0.3], [0.6, 0.3], [0.8, 0.0]]])
    a, b = uncovered_fraction(ENV, parked, spacing=0.05), uncovered_fraction(ENV, sweep, spacing=0.05)
    disc = np.pi * 0.25**2 / 2.0  # the parked seeker's disc, as a fraction of the 2 x 1 arena (its centre inside)
    assert 1.0 - a == pytest.approx(disc, abs=0.01)
    assert b < a - 0.1
    wide = dataclasses.replace(ENV, sensing_range=5.0)
    assert uncovered_fraction(wide, parked) == 0.0


def test_bad_shape_and_params_round_trip():
    with pytest.raises(ConfigError, match="shape"):
        uncovered_fraction(ENV, np.zeros((2, 5, 2)))
    assert env_from_params({**dataclasses.asdict(ENV), "unknown": 1}) == ENV
