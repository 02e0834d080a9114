"""neighbour_features of the first rows only (``n_rows``) and without the six slots (``slots=False``), what the
core computes between the sub-steps of a decision (issue 17), equal the full computation's rows exactly."""

from __future__ import annotations

import numpy as np
import pytest

from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
from drs_torchrl.envs.observation import neighbour_features


def _world(rng, m):
    w = np.zeros((m, KIN_FEATURES))
    w[:, Kin.X] = rng.uniform(0.0, 80.0, m)
    w[:, Kin.Y] = rng.choice([-4.8, -1.6, 1.6], m) + rng.normal(0.0, 0.5, m)
    w[:, Kin.HEADING] = rng.normal(0.0, 0.2, m)
    w[:, Kin.SPEED] = rng.uniform(0.0, 15.0, m)
    w[:, Kin.LENGTH], w[:, Kin.WIDTH] = rng.uniform(3.5, 5.0, m), rng.uniform(1.6, 2.0, m)
    w[:, Kin.KIND] = rng.choice([NodeKind.AV, NodeKind.BV, NodeKind.PED], m)
    w[:, Kin.ON_ROAD] = rng.random(m) < 0.9
    return w


@pytest.mark.parametrize("seed", range(20))
def test_rows_and_no_slots_equal_the_full_rows(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(2, 15))
    n = int(rng.integers(1, m + 1))
    w = _world(rng, m)
    full = neighbour_features(w, 3.2)
    for part in (neighbour_features(w, 3.2, n), neighbour_features(w, 3.2, n, slots=False)):
        np.testing.assert_array_equal(part.front_gap, full.front_gap[:n])
        for k in ("gap", "closing", "lat"):
            np.testing.assert_array_equal(part.obstacle[k], full.obstacle[k][:n])
    np.testing.assert_array_equal(neighbour_features(w, 3.2, n).features, full.features[:n])
    assert neighbour_features(w, 3.2, n, slots=False).features is None


def test_the_random_worlds_have_fronts_and_obstacles():
    """The comparison above is not between all-inf arrays: the random worlds have participants in front."""
    found_front = found_obstacle = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        w = _world(rng, int(rng.integers(2, 15)))
        nb = neighbour_features(w, 3.2, slots=False)
        found_front += np.isfinite(nb.front_gap).sum()
        found_obstacle += np.isfinite(nb.obstacle["gap"]).sum()
    assert found_front > 10 and found_obstacle > 10, (found_front, found_obstacle)


def test_no_rows_asked_for():
    w = _world(np.random.default_rng(0), 5)
    nb = neighbour_features(w, 3.2, 0, slots=False)
    assert nb.features is None and nb.front_gap.shape == (0,) and nb.obstacle["gap"].shape == (0,)
