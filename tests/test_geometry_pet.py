"""Closed-form and brute-force checks of the predicted PET (strip occupancy of constant-velocity paths)."""

import math

import pytest
import torch

from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
from drs_torchrl.geometry import pet_from_kinematics, strip_occupancy, swept_box_pet


def _t(v):
    return torch.tensor([float(v)], dtype=torch.float64)


def _pet(a, b, **kw):
    return swept_box_pet(*map(_t, a), *map(_t, b), **kw).item()


EGO_L, EGO_W = 4.0, 2.0
PED = 0.5


def _ego(x0=-30.0, v=10.0):
    return (x0, 0.0, 0.0, v, EGO_L, EGO_W)  # driving east along y = 0


def _ped_north(y0, v=1.5):
    return (0.0, y0, math.pi / 2, v, PED, PED)  # walking north along x = 0


def test_strip_occupancy_closed_form_and_degenerate_cases():
    t_in, t_out = strip_occupancy(*map(_t, _ego()), _t(0.0), _t(0.0), _t(math.pi / 2), _t(PED))
    # front reaches x = -0.25 after 27.75 m; rear clears x = 0.25 after 32.25 m
    assert (t_in.item(), t_out.item()) == pytest.approx((2.775, 3.225))
    # moving parallel to the strip, inside it: always; outside it: never
    t_in, t_out = strip_occupancy(*map(_t, _ego()), _t(0.0), _t(0.5), _t(0.0), _t(2.0))
    assert t_in.item() == -math.inf and t_out.item() == math.inf
    t_in, t_out = strip_occupancy(*map(_t, _ego()), _t(0.0), _t(5.0), _t(0.0), _t(2.0))
    assert t_in.item() > t_out.item()


@pytest.mark.parametrize("y0", [-8.0, -9.0, -12.0])
def test_pedestrian_arriving_after_the_car_closed_form(y0):
    ego_out = (30.0 + EGO_L / 2 + PED / 2) / 10.0  # 3.225 s: the ego's rear clears the pedestrian's strip
    ped_in = (-y0 - EGO_W / 2 - PED / 2) / 1.5  # the pedestrian's front enters the ego's strip
    assert _pet(_ego(), _ped_north(y0)) == pytest.approx(ped_in - ego_out, abs=1e-9)
    assert _pet(_ped_north(y0), _ego()) == pytest.approx(ped_in - ego_out, abs=1e-9)  # symmetric


def test_pedestrian_arriving_before_the_car_and_simultaneous_arrival():
    # pedestrian 1.5 m south: in the ego's strip during [(1.5-1.25)/1.5, (1.5+1.25)/1.5] = [0.167, 1.833] s,
    # the ego enters the pedestrian's strip at 2.775 s: PET = 2.775 - 1.833
    assert _pet(_ego(), _ped_north(-1.5)) == pytest.approx(2.775 - 2.75 / 1.5, abs=1e-9)
    # pedestrian 6 m south: both occupy the conflict area around t = 3 s
    assert _pet(_ego(), _ped_north(-6.0)) == 0.0


def test_pedestrian_stepping_into_the_lane_gives_zero_pet_and_horizon_cuts_far_conflicts():
    # stepping in from the kerb 3 m off the lane centre, the car 20 m away at 10 m/s: both in the area near t=2 s
    assert _pet(_ego(x0=-20.0), (0.0, -3.0, math.pi / 2, 1.5, PED, PED)) == 0.0
    # the same conflict 60 m away (6 s) is beyond a 5 s horizon
    assert math.isinf(_pet(_ego(x0=-60.0), (0.0, -9.5, math.pi / 2, 1.5, PED, PED), horizon=5.0))
    assert _pet(_ego(x0=-60.0), (0.0, -9.5, math.pi / 2, 1.5, PED, PED)) == 0.0


def test_conflicts_already_over_and_diverging_paths_give_inf():
    assert math.isinf(_pet(_ego(x0=10.0), _ped_north(5.0)))  # both past the crossing point
    # walking away south, having left the ego's strip 0.5 s ago: the ego still has to cross the pedestrian's path,
    # so the conflict is not over and PET = ego entry - pedestrian exit (observed-PET semantics)
    away = _pet(_ego(), (0.0, -2.0, -math.pi / 2, 1.5, PED, PED))
    assert away == pytest.approx(2.775 - (-(2.0 - 1.25) / 1.5), abs=1e-9)
    # a pedestrian walking on the sidewalk parallel to the road never shares the ego's path
    assert math.isinf(_pet(_ego(), (-10.0, 4.0, 0.0, 1.5, PED, PED)))


def test_degenerate_paths_parallel_and_standing():
    # walking along the lane ahead of the car: no crossing, but the car will reach it: PET 0 (encroachment)
    assert _pet(_ego(), (0.0, 0.0, 0.0, 1.5, PED, PED)) == 0.0
    assert math.isinf(_pet(_ego(), (0.0, 0.0, 0.0, 1.5, PED, PED), crossing_only=True))
    # standing in the lane ahead: 0; standing behind the car or beside the lane: inf
    assert _pet(_ego(), (0.0, 0.5, 1.0, 0.0, PED, PED)) == 0.0
    assert math.isinf(_pet(_ego(), (-40.0, 0.0, 1.0, 0.0, PED, PED)))
    assert math.isinf(_pet(_ego(), (0.0, 3.0, 1.0, 0.0, PED, PED)))


@pytest.mark.parametrize("offset", [0.5, 1.0, 2.0, 3.0])
def test_vehicle_crossing_pet_at_offsets(offset):
    """Car B reaches the crossing `offset` s after car A has cleared it."""
    l, w, v = 4.5, 1.8, 10.0
    a = (-30.0, 0.0, 0.0, v, l, w)
    clear_a = (30.0 + l / 2 + w / 2) / v
    # B drives north along x = 0 and enters A's strip (|y| <= w/2) at clear_a + offset
    y0 = -(w / 2 + l / 2 + v * (clear_a + offset))
    b = (0.0, y0, math.pi / 2, v, l, w)
    assert _pet(a, b, crossing_only=True) == pytest.approx(offset, abs=1e-9)


def _corner_window(x, y, h, v, l, w, xs, ys, hs, ws, ts):
    """Brute force: times at which any part of the box is inside the strip, from its four corners."""
    c, s = math.cos(h), math.sin(h)
    nx, ny = -math.sin(hs), math.cos(hs)
    inside = []
    for t in ts:
        cx, cy = x + v * c * t, y + v * s * t
        d = [((cx + a * l / 2 * c - b * w / 2 * s) - xs) * nx + ((cy + a * l / 2 * s + b * w / 2 * c) - ys) * ny
             for a in (-1, 1) for b in (-1, 1)]
        inside.append(min(d) <= ws / 2 and max(d) >= -ws / 2)
    hits = [t for t, i in zip(ts, inside) if i]
    return (hits[0], hits[-1]) if hits else None


def test_pet_matches_brute_force_time_stepping():
    g = torch.Generator().manual_seed(0)
    dt = 0.002
    ts = [i * dt for i in range(int(12 / dt))]
    checked = 0
    for _ in range(12):
        r = torch.rand(8, generator=g).tolist()
        a = (-25 - 10 * r[0], 0.0, 0.0, 6 + 8 * r[1], 4.5, 1.8)
        ang = math.radians(30 + 120 * r[2])
        dist = 10 + 25 * r[3]
        b = (-dist * math.cos(ang) + 4 * (r[4] - 0.5), -dist * math.sin(ang), ang, 1 + 9 * r[5], 0.5 + 4 * r[6],
             0.5 + r[7])
        wa = _corner_window(*a, b[0], b[1], b[2], b[5], ts)
        wb = _corner_window(*b, a[0], a[1], a[2], a[5], ts)
        pet = _pet(a, b)
        if wa is None or wb is None or wa[0] == 0.0 or wb[0] == 0.0 or wa[1] >= ts[-1] or wb[1] >= ts[-1]:
            continue
        if wa[1] < wb[0]:
            ref = wb[0] - wa[1]
        elif wb[1] < wa[0]:
            ref = wa[0] - wb[1]
        else:
            ref = 0.0
        assert pet == pytest.approx(ref, abs=2 * dt), (a, b)
        checked += 1
    assert checked >= 6


def test_pet_from_kinematics_batched_and_padding_never_counts():
    kin = torch.zeros(2, 3, 4, KIN_FEATURES)  # [B, A, N, K]
    kin[..., Kin.LENGTH], kin[..., Kin.WIDTH] = PED, PED
    kin[..., 0, Kin.LENGTH], kin[..., 0, Kin.WIDTH] = EGO_L, EGO_W
    kin[..., 0, Kin.KIND] = NodeKind.AV
    kin[..., 0, Kin.X], kin[..., 0, Kin.SPEED] = -30.0, 10.0
    kin[..., 1, Kin.KIND] = NodeKind.PED
    kin[..., 1, Kin.Y], kin[..., 1, Kin.HEADING], kin[..., 1, Kin.SPEED] = -8.0, math.pi / 2, 1.5
    # nodes 2, 3: zero padding that sits right on the ego's path (would be PET 0 if it counted)
    out = pet_from_kinematics(kin)
    assert out.shape == (2, 3, 4)
    assert torch.allclose(out[..., 1], torch.full((2, 3), (8 - 1.25) / 1.5 - 3.225))
    assert torch.isinf(out[..., 0]).all() and torch.isinf(out[..., 2:]).all()
    # a real node masked out does not count either
    mask = kin[..., Kin.KIND] != 0
    mask[..., 1] = False
    assert torch.isinf(pet_from_kinematics(kin, mask)).all()


def test_fused_ttc_pet_equals_the_separate_functions_and_per_pair_crossing_only():
    from drs_torchrl.geometry import swept_box_ttc, swept_box_ttc_pet, ttc_from_kinematics, ttc_pet_from_kinematics

    g = torch.Generator().manual_seed(3)
    kin = torch.zeros(5, 7, KIN_FEATURES, dtype=torch.float64)
    kin[..., Kin.X] = torch.rand(5, 7, generator=g, dtype=torch.float64) * 60 - 30
    kin[..., Kin.Y] = torch.rand(5, 7, generator=g, dtype=torch.float64) * 60 - 30
    kin[..., Kin.HEADING] = torch.rand(5, 7, generator=g, dtype=torch.float64) * 6.3
    kin[..., Kin.SPEED] = torch.rand(5, 7, generator=g, dtype=torch.float64) * 12
    kin[..., Kin.LENGTH], kin[..., Kin.WIDTH] = 4.5, 1.8
    kin[..., Kin.KIND] = NodeKind.BV
    ttc, pet = ttc_pet_from_kinematics(kin, horizon=6.0)
    torch.testing.assert_close(ttc, ttc_from_kinematics(kin))
    torch.testing.assert_close(pet, pet_from_kinematics(kin, horizon=6.0))
    per_node = torch.zeros(5, 7, dtype=torch.bool)
    per_node[:, 3:] = True  # crossing-only for nodes 3..6
    _, pet_mixed = ttc_pet_from_kinematics(kin, horizon=6.0, crossing_only=per_node)
    _, pet_cross = ttc_pet_from_kinematics(kin, horizon=6.0, crossing_only=True)
    torch.testing.assert_close(pet_mixed[:, :3], pet[:, :3])
    torch.testing.assert_close(pet_mixed[:, 3:], pet_cross[:, 3:])
    # the 12-argument forms agree with the kinematics forms
    cols = [kin[..., c] for c in (Kin.X, Kin.Y, Kin.HEADING, Kin.SPEED, Kin.LENGTH, Kin.WIDTH)]
    ego = [c[:, :1] for c in cols]
    t12, p12 = swept_box_ttc_pet(*ego, *cols, horizon=6.0)
    torch.testing.assert_close(t12[:, 1:], ttc[:, 1:])
    torch.testing.assert_close(p12[:, 1:], pet[:, 1:])
    torch.testing.assert_close(swept_box_ttc(*ego, *cols)[:, 1:], ttc[:, 1:])
    assert torch.isfinite(pet).any() and torch.isfinite(ttc).any()  # the random sample has conflicts of both kinds
