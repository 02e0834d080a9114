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
