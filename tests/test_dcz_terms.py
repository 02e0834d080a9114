"""The DCZ annotator's typed term configs (TTCTerm, PETTerm) and the flat arguments that fill them."""

import dataclasses

import pytest
import torch
from tensordict import TensorDict

from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
from drs_torchrl.transforms import TERM_ARGUMENTS, DCZRiskAnnotator, PETTerm, TTCTerm, default_hazard_events


def _td():
    """Agent 0: a slow car 15 m ahead (TTC 1.5 s); agent 1: a pedestrian crossing 12 m ahead."""
    kin = torch.zeros(2, 3, KIN_FEATURES)
    kin[..., Kin.LENGTH], kin[..., Kin.WIDTH] = 4.5, 1.8
    kin[:, 0, Kin.KIND], kin[:, 0, Kin.SPEED] = NodeKind.AV, 15.0
    kin[0, 1, Kin.KIND], kin[0, 1, Kin.X], kin[0, 1, Kin.SPEED] = NodeKind.AV, 19.5, 5.0
    kin[1, 1, Kin.KIND], kin[1, 1, Kin.X], kin[1, 1, Kin.Y] = NodeKind.PED, 17.0, -3.0
    kin[1, 1, Kin.HEADING], kin[1, 1, Kin.SPEED], kin[1, 1, Kin.LENGTH], kin[1, 1, Kin.WIDTH] = 1.5708, 1.5, 0.5, 0.5
    return TensorDict({"agents": {"observation": {"kinematics": kin, "node_mask": kin[..., Kin.KIND] > 0}}})


def _out(ann):
    return ann(_td())["agents"]


def test_flat_arguments_and_term_objects_give_the_same_annotator():
    flat = DCZRiskAnnotator(tau_v2v=4.0, ttc_scale=2.0, tau_v2p=3.0, pet_scale=1.0, pet_horizon=4.0)
    typed = DCZRiskAnnotator(ttc=TTCTerm(tau=4.0, scale=2.0), pet=PETTerm(tau=3.0, scale=1.0, horizon=4.0))
    assert flat.ttc == typed.ttc == TTCTerm(4.0, 2.0) and flat.pet == typed.pet
    assert (flat.tau_v2v, flat.ttc_scale, flat.tau_v2p, flat.pet_scale, flat.pet_horizon) == (4.0, 2.0, 3.0, 1.0, 4.0)
    a, b, default = _out(flat), _out(typed), _out(DCZRiskAnnotator())
    assert torch.equal(a["risk"], b["risk"]) and torch.equal(a["pet"], b["pet"])
    assert a["risk"][0].item() == pytest.approx(1.0)  # 2 s / 1.5 s saturates the TTC term
    assert default["risk"][0].item() == pytest.approx(1.0 / 1.5)  # the defaults: 1 s / 1.5 s
    assert torch.isfinite(default["pet"][1]) and default["risk"][1].item() > 0.1  # the pedestrian is a PET conflict


def test_term_norms_match_the_annotator():
    ttc, pet = TTCTerm(), PETTerm()
    assert [ttc.norm(t) for t in (0.0, 0.5, 2.0, 3.0, 3.01)] == [1.0, 1.0, 0.5, pytest.approx(1 / 3), 0.0]
    assert [pet.norm(t) for t in (0.25, 1.0, 2.0, 2.5)] == [1.0, 0.5, 0.25, 0.0]
    ann = DCZRiskAnnotator(lambdas=(1.0, 0.0, 0.0), w0=0.0)
    for t in (0.5, 1.7, 2.9, 3.5):
        risk = ann.risk_from(torch.tensor([[t]]), torch.tensor([[float("inf")]]), torch.zeros(1, 3, dtype=torch.bool))
        assert risk.item() == pytest.approx(ttc.norm(t))


def test_terms_are_frozen_and_validated():
    with pytest.raises(dataclasses.FrozenInstanceError):
        TTCTerm().tau = 5.0
    with pytest.raises(ValueError, match=r"TTCTerm: tau must be a number > 0, got -1"):
        TTCTerm(tau=-1)
    with pytest.raises(ValueError, match=r"PETTerm: horizon must be a number > 0, got 0"):
        PETTerm(horizon=0)
    with pytest.raises(ValueError, match=r"min_crossing_angle must be >= 0"):
        PETTerm(min_crossing_angle=-0.1)
    with pytest.raises(ValueError, match=r"pet_scale='x'.*PETTerm: scale must be a number > 0"):
        DCZRiskAnnotator(pet_scale="x")


def test_conflicting_unknown_and_misplaced_arguments_are_refused():
    with pytest.raises(ValueError, match=r"tau_v2v=4.0 and ttc=TTCTerm.*pass ttc=TTCTerm\(tau=4.0"):
        DCZRiskAnnotator(ttc=TTCTerm(), tau_v2v=4.0)
    with pytest.raises(TypeError, match=r"unknown argument\(s\) \['tau_vv'\]"):
        DCZRiskAnnotator(tau_vv=4.0)
    with pytest.raises(TypeError, match=r"ttc= must be a TTCTerm, got 3.0"):
        DCZRiskAnnotator(ttc=3.0)
    with pytest.raises(ValueError, match=r"\['lead_range'\] shape the default events, but events= is given"):
        DCZRiskAnnotator(events=default_hazard_events(), lead_range=20.0)
    with pytest.raises(ValueError, match=r"lane_width must be > 0 \(m\) or 'env'.*got -3"):
        DCZRiskAnnotator(lane_width=-3)
    with pytest.raises(ValueError, match=r"road_heading must be .* got 'north'"):
        DCZRiskAnnotator(road_heading="north")
    assert set(TERM_ARGUMENTS) >= {"tau_v2v", "tau_v2p", "pet_horizon", "vehicle_pet", "lead_range", "cut_in_range"}


def test_flat_event_arguments_still_shape_the_default_events():
    ann = DCZRiskAnnotator(lead_range=10.0, lane_width=4.0)
    lead = ann.events[0]
    assert lead.bounds["lon"][1] == 10.0 and lead.bounds["abs_lat"][1] == 2.0
