"""Closed-form checks of the single TTC implementation (swept oriented boxes)."""

import math

import pytest
import torch

from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
from drs_torchrl.geometry import swept_box_ttc, ttc_from_kinematics


def _ttc(a, b):
    t = lambda v: torch.tensor([float(v)])
    return swept_box_ttc(*map(t, a), *map(t, b)).item()


@pytest.mark.parametrize("gap,v_f,v_l", [(10.0, 20.0, 10.0), (30.0, 15.0, 5.0), (5.0, 12.0, 11.0)])
def test_following_ttc_is_gap_over_closing_speed(gap, v_f, v_l):
    length = 4.5
    follower = (0.0, 0.0, 0.0, v_f, length, 1.8)
    leader = (gap + length, 0.0, 0.0, v_l, length, 1.8)
    assert _ttc(follower, leader) == pytest.approx(gap / (v_f - v_l), rel=1e-5)


def test_diverging_and_parallel_motion_never_conflict():
    assert math.isinf(_ttc((0, 0, 0, 10, 5, 2), (20, 0, 0, 15, 5, 2)))  # leader faster
    assert math.isinf(_ttc((0, 0, 0, 10, 5, 2), (0, 3.5, 0, 10, 5, 2)))  # side by side, same speed
    assert math.isinf(_ttc((0, 0, 0, 10, 5, 2), (-20, 0, math.pi, 10, 5, 2)))  # moving apart


def test_perpendicular_crossing_closed_form():
    # ego east from x=-30 at 10 m/s; other north along x=0 from y=-30 at 10 m/s; boxes 4 x 2 m
    ttc = _ttc((-30, 0, 0, 10, 4, 2), (0, -30, math.pi / 2, 10, 4, 2))
    # x-overlap needs ego front (x+2) >= other left side (-1): t >= 2.7; y-overlap needs other front >= -1: t >= 2.7
    assert ttc == pytest.approx(2.7, abs=1e-5)


def test_overlap_now_is_zero_and_padding_is_inf():
    kin = torch.zeros(3, KIN_FEATURES)
    kin[:, Kin.LENGTH], kin[:, Kin.WIDTH] = 4.0, 2.0
    kin[0, Kin.KIND], kin[1, Kin.KIND] = NodeKind.AV, NodeKind.BV
    kin[1, Kin.X] = 2.0  # overlapping the ego
    out = ttc_from_kinematics(kin)
    assert out[1].item() == 0.0
    assert math.isinf(out[0].item()) and math.isinf(out[2].item())


def _boxes_overlap(p, q):
    """Brute-force SAT on the four corners of two oriented boxes (x, y, h, l, w)."""

    def corners(b):
        x, y, h, l, w = b
        c, s = math.cos(h), math.sin(h)
        return [(x + a * l / 2 * c - d * w / 2 * s, y + a * l / 2 * s + d * w / 2 * c)
                for a in (-1, 1) for d in (-1, 1)]

    cp, cq = corners(p), corners(q)
    for h in (p[2], p[2] + math.pi / 2, q[2], q[2] + math.pi / 2):
        ax, ay = math.cos(h), math.sin(h)
        pp, pq = [x * ax + y * ay for x, y in cp], [x * ax + y * ay for x, y in cq]
        if max(pp) < min(pq) or max(pq) < min(pp):
            return False
    return True


def test_cut_in_and_oblique_geometries_match_brute_force_time_stepping():
    g = torch.Generator().manual_seed(1)
    dt = 0.005
    checked = 0
    for _ in range(20):
        r = torch.rand(6, generator=g).tolist()
        ego = (0.0, 0.0, 0.0, 8 + 8 * r[0], 4.5, 1.8)
        # a vehicle ahead in the adjacent lane, heading into the ego lane (cut-in) or crossing obliquely
        other = (10 + 20 * r[1], 3.2 * (1 if r[2] > 0.5 else -1), -math.copysign(0.05 + 0.6 * r[3], r[2] - 0.5),
                 2 + 8 * r[4], 4.5, 1.8)
        ttc = _ttc(ego, other)
        ref = math.inf
        for i in range(int(8 / dt)):
            t = i * dt
            p = (ego[0] + ego[3] * t, 0.0, 0.0, 4.5, 1.8)
            q = (other[0] + other[3] * math.cos(other[2]) * t, other[1] + other[3] * math.sin(other[2]) * t,
                 other[2], 4.5, 1.8)
            if _boxes_overlap(p, q):
                ref = t
                break
        if math.isinf(ref):
            assert ttc > 8 - dt
        else:
            assert ttc == pytest.approx(ref, abs=dt)
            checked += 1
    assert checked >= 8


def test_ttc_from_kinematics_batched_shapes_and_mask():
    kin = torch.zeros(4, 2, 5, KIN_FEATURES)  # [B, A, N, K]
    kin[..., Kin.LENGTH], kin[..., Kin.WIDTH] = 4.5, 1.8
    kin[..., :2, Kin.KIND] = NodeKind.AV
    kin[..., 0, Kin.SPEED] = 20.0
    kin[..., 1, Kin.X], kin[..., 1, Kin.SPEED] = 14.5, 10.0  # 10 m bumper gap, closing 10 m/s
    out = ttc_from_kinematics(kin)
    assert out.shape == (4, 2, 5)
    assert torch.allclose(out[..., 1], torch.ones(4, 2))
    assert torch.isinf(out[..., 0]).all() and torch.isinf(out[..., 2:]).all()
    mask = kin[..., Kin.KIND] != 0
    mask[0, 0, 1] = False
    assert math.isinf(ttc_from_kinematics(kin, mask)[0, 0, 1].item())
