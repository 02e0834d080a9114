"""The action mask's guarantees (issue 25), property-based: in every state that legal actions reach, whatever the
heading offsets and speeds, the mask of every AV is non-empty without its fallback, the backup manoeuvre's first
action is legal, no legal action takes an AV off the road, and no legal action takes an AV into an AV beside it.

The states are rolled out with the env's own bicycle model and mask on the scenarios' real drivable areas (read from
their nets with sumolib, no SUMO process), the AVs only: several AVs placed in lanes near the road edges, then
actions drawn by hypothesis among the legal ones, half of them adversarial (steer hardest towards the nearest AV or
road edge, or accelerate hardest). A contact of two AVs that were not side by side before the step (one runs into the
other from behind) is a longitudinal crash, which the mask does not promise to prevent; it ends the rollout.
"""

import functools

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st

from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
from drs_torchrl.envs._util import wrap
from drs_torchrl.envs.actions import ACTION_TABLE, bicycle_step
from drs_torchrl.envs.masks import CONSTRAINT_FNS, MaskState, action_mask, backup_action
from drs_torchrl.envs.road import Road
from drs_torchrl.envs.scenarios import get_scenario
from drs_torchrl.envs.world import World
from drs_torchrl.geometry.boxes import boxes_overlap

# the suite's examples are fixed (the "ci" profile of tests/conftest.py: derandomized, 20 per scenario, the same every
# run); a search for new counterexamples: pytest tests/test_mask_guarantees.py --hypothesis-profile=explore

CONSTRAINTS = ("a", "b", "c", "d", "f")
LENGTH, WIDTH = 4.5, 1.8  # the AV vType
_CORNERS = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])
#: where the rollouts start (x range of the AV road), per scenario: IJ just before its intersection
X_RANGE = {"lveb": (20.0, 300.0), "rpc": (20.0, 200.0), "opi": (20.0, 300.0), "ij": (-45.0, -10.0)}


@functools.cache
def _scenario(name: str):
    spec = get_scenario(name)
    return spec, Road.from_net(spec.net_file, spec.scenario.av_edges[0])


def _world(pose: np.ndarray) -> World:
    n = len(pose)
    w = np.zeros((n, KIN_FEATURES))
    w[:, Kin.X], w[:, Kin.Y], w[:, Kin.HEADING], w[:, Kin.SPEED] = pose.T
    w[:, Kin.LENGTH], w[:, Kin.WIDTH], w[:, Kin.KIND] = LENGTH, WIDTH, NodeKind.AV
    return World(w, [f"av_{i}" for i in range(n)], np.zeros(n, dtype=np.int64), np.arange(n), n, 0, 0,
                 np.zeros(n, dtype=bool))


def _corners(pose: np.ndarray):
    c, s = np.cos(pose[:, 2:3]), np.sin(pose[:, 2:3])
    dl, dw = _CORNERS[:, 0] * LENGTH, _CORNERS[:, 1] * WIDTH
    return pose[:, 0:1] + dl * c - dw * s, pose[:, 1:2] + dl * s + dw * c


def _overlaps(pose: np.ndarray) -> np.ndarray:
    x, y, h = pose[:, 0], pose[:, 1], pose[:, 2]
    ov = boxes_overlap(x[:, None], y[:, None], h[:, None], LENGTH, WIDTH, x[None], y[None], h[None], LENGTH, WIDTH)
    np.fill_diagonal(ov, False)
    return ov


def _mask_state(name: str, pose: np.ndarray, lc_timer: np.ndarray) -> MaskState:
    spec, road = _scenario(name)
    n = len(pose)
    return MaskState(pose, np.full(n, LENGTH), np.full(n, WIDTH), lc_timer, _world(pose), road, spec.scenario.v_max,
                     spec.road_heading, spec.step_length, goal_s=spec.scenario.goal_x)


def _pick(ms: MaskState, mask: np.ndarray, mode: int, k: int, i: int, road: Road) -> int:
    legal = np.flatnonzero(mask[i])
    if mode == 0:
        return int(legal[k % len(legal)])
    if mode == 1:  # the hardest acceleration allowed
        return int(legal[np.argmax(ACTION_TABLE[legal, 0])])
    # steer hardest towards the nearest other AV (lateral), or towards the nearer road edge
    y = ms.pose[:, 1]
    others = np.delete(np.arange(len(y)), i)
    if mode == 2 and len(others):
        j = others[np.argmin(np.abs(ms.pose[others, 0] - ms.pose[i, 0]))]
        side = np.sign(y[j] - y[i]) or 1.0
    else:
        side = 1.0 if y[i] > np.mean(road.lane_y) else -1.0
    return int(legal[np.argmax(side * ms.dev_s[i, legal])])


def _rollout(name: str, pose: np.ndarray, choices: list, steps: int) -> None:
    spec, road = _scenario(name)
    n, dt = len(pose), spec.step_length
    lc_timer = np.full(n, 1e9)
    lane = road.lane_index(pose[:, 1])
    for t in range(steps):
        ms = _mask_state(name, pose, lc_timer)
        ok = np.ones((n, 23), dtype=bool)
        for c in CONSTRAINTS:
            ok &= CONSTRAINT_FNS[c](ms)
        assert ok.any(1).all(), f"step {t}: the constraints leave AV(s) {np.flatnonzero(~ok.any(1))} no action"
        b = backup_action(ms)
        assert ok[np.arange(n), b].all(), f"step {t}: the backup action {b.tolist()} is masked"
        mask = action_mask(ms, np.arange(n), n, CONSTRAINTS)
        assert (mask == ok).all()
        mode, k = choices[t % len(choices)]
        act = np.array([_pick(ms, mask, (mode + i) % 4, k + 7 * i, i, road) for i in range(n)])
        # side by side: overlapping along the road, apart across it (a contact then is a lateral one)
        half = 0.5 * LENGTH * np.abs(np.sin(pose[:, 2])) + 0.5 * WIDTH * np.cos(pose[:, 2])
        side_by_side = ((np.abs(pose[:, None, 0] - pose[None, :, 0]) < LENGTH)
                        & (np.abs(pose[:, None, 1] - pose[None, :, 1]) > half[:, None] + half[None, :]))
        x, y, p, v = bicycle_step(pose[:, 0], pose[:, 1], pose[:, 2], pose[:, 3], ACTION_TABLE[act, 0],
                                  ACTION_TABLE[act, 1], dt, spec.scenario.v_max)
        pose = np.stack([x, y, wrap(p), v], 1)
        cx, cy = _corners(pose)
        off = ~road.on_road(cx, cy).all(1)
        assert not off.any(), f"step {t}: AV(s) {np.flatnonzero(off)} left the road with legal actions {act.tolist()}"
        ov = _overlaps(pose)
        assert not (ov & side_by_side).any(), f"step {t}: AVs side by side touch: {np.argwhere(ov & side_by_side)}"
        if ov.any():  # a rear-end crash: the mask does not promise to prevent it
            return
        new_lane = road.lane_index(pose[:, 1])
        lc_timer = np.where(new_lane != lane, 0.0, lc_timer + dt)
        lane = new_lane
        on = pose[:, 0] < spec.scenario.goal_x  # an AV at its goal arrives and leaves, as in the env
        pose, lc_timer, lane, n = pose[on], lc_timer[on], lane[on], int(on.sum())
        if not n:
            return


def _placements(name: str):
    spec, road = _scenario(name)
    lanes = len(road.lane_y)
    lo, hi = X_RANGE[name]
    av = st.tuples(st.integers(0, lanes - 1), st.floats(lo, hi), st.floats(-0.6, 0.6), st.floats(0.0, 1.0))
    return st.lists(av, min_size=2, max_size=4)


def _pose(name: str, avs) -> np.ndarray:
    spec, road = _scenario(name)
    pose = np.array([[x, road.lane_y[lane] + dy, spec.road_heading, f * spec.scenario.v_max]
                     for lane, x, dy, f in avs])
    return pose


CHOICES = st.lists(st.tuples(st.integers(0, 3), st.integers(0, 1000)), min_size=1, max_size=40)


@pytest.mark.parametrize("name", ["lveb", "rpc", "opi", "ij"])
@settings(deadline=None, phases=(Phase.explicit, Phase.reuse, Phase.generate),  # no slow shrinking
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(data=st.data())
def test_legal_actions_keep_every_av_on_the_road_and_off_the_avs_beside(name, data):
    pose = _pose(name, data.draw(_placements(name), label="avs (lane, x, lateral offset, speed / v_max)"))
    assume(not _overlaps(pose).any())
    _rollout(name, pose, data.draw(CHOICES, label="choices (mode, k)"), steps=60)


def test_an_av_squeezed_between_the_road_edge_and_an_av_keeps_off_both():
    """The squeeze the soak found (RPC, 4 AVs, seed 47, at c87bfad): av_1 at the left road edge, av_2 beside it on
    the right, both at 14 m/s. Before the fix av_1, left with only the road-first fallback, drifted into av_2 (they
    touched at step 91, with 2 cm between the boxes and headings 2 and 1 mrad towards each other: a state with no
    safe continuation, which the mask now never enters). Here both start with those headings, 0.1 m from av_1's box
    to the edge and 0.1 m between the boxes, and play adversarially (each steering hardest towards the other or towards
    its road edge, or accelerating): the squeeze is reached (both gaps under 0.15 m for 10 steps or more), every
    step leaves both AVs a legal action, and no legal action closes a gap."""
    spec, road = _scenario("rpc")
    y1 = -0.1 - 0.5 * WIDTH
    pose0 = np.array([[185.5, y1, -0.002, 14.0], [185.3, y1 - WIDTH - 0.1, 0.001, 14.0]])  # the soak's headings
    counts = []
    for mode in range(4):
        pose, squeezed = pose0.copy(), 0
        for t in range(60):
            ms = _mask_state("rpc", pose, np.full(2, 1e9))
            mask = action_mask(ms, np.arange(2), 2, CONSTRAINTS)
            ok = np.logical_and.reduce([CONSTRAINT_FNS[c](ms) for c in CONSTRAINTS])
            assert ok.any(1).all() and ok[np.arange(2), backup_action(ms)].all(), (mode, t)
            # every pair of legal actions: no contact, no departure
            nxt = [np.stack(bicycle_step(*pose[i], ACTION_TABLE[mask[i], 0], ACTION_TABLE[mask[i], 1],
                                         spec.step_length, spec.scenario.v_max), 1) for i in range(2)]
            assert all(road.on_road(*_corners(q)).all() for q in nxt), (mode, t)
            (x0, y0, h0), (x1, y1_, h1) = nxt[0][:, :3].T, nxt[1][:, :3].T
            assert not boxes_overlap(x0[:, None], y0[:, None], h0[:, None], LENGTH, WIDTH,
                                     x1[None], y1_[None], h1[None], LENGTH, WIDTH).any(), (mode, t)
            act = np.array([_pick(ms, mask, (mode + i) % 4, t, i, road) for i in range(2)])
            x, y, p, v = bicycle_step(pose[:, 0], pose[:, 1], pose[:, 2], pose[:, 3], ACTION_TABLE[act, 0],
                                      ACTION_TABLE[act, 1], spec.step_length, spec.scenario.v_max)
            pose = np.stack([x, y, wrap(p), v], 1)
            cx, cy = _corners(pose)
            edge_gap = -cy[0].max()
            box_gap = cy[0].min() - cy[1].max()
            squeezed += bool(edge_gap < 0.15 and box_gap < 0.15)
        counts.append(squeezed)
    assert min(counts) >= 10, counts


def test_an_av_heading_across_the_intersection_cannot_reach_a_state_without_a_way_back():
    """The soak's off-road exit (IJ, 2 AVs, seed 196, at c87bfad): av_1 drove diagonally left across the oncoming
    lanes towards the intersection, where the drivable area narrows past the crossing road, until only the mask's
    "least off the road" fallback was left, which left the road at step 76. Replayed from its pose at step 50 (heading
    0.19 rad left, 9 m/s) with the same kind of driving (steering hardest left whenever legal), the mask now stops the
    drift in time: the AV never has an empty mask, never needs the fallback and never leaves the road."""
    pose = np.array([[-7.404, -2.101, 0.0, 11.246], [-20.293, 1.033, 0.193, 9.046]])
    spec, road = _scenario("ij")
    ms = _mask_state("ij", pose, np.full(2, 1e9))
    assert ms.dev_s0[1, 0] > 0.19 and road.on_road(*_corners(pose)).all()  # the state of the soak's episode
    for mode in (3, 0, 2):
        _rollout("ij", pose, [(mode, 5)], steps=80)
