"""DCZRiskAnnotator and AlphaScheduler on synthetic kinematics (closed-form cases, specs, masks, batches)."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Binary, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import check_env_specs

from drs_torchrl.contract import EVENT_NAMES, KIN_FEATURES, N_ACTIONS, Keys, Kin, NodeKind
from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator, forbidden_under_low_ttc

L, W = 4.5, 1.8


def _kin(n_nodes=4, lead=()):
    """One agent's view: the ego at the origin heading east at 15 m/s; `lead` rows are dicts of column values."""
    kin = torch.zeros(n_nodes, KIN_FEATURES)
    kin[0, Kin.KIND], kin[0, Kin.SPEED], kin[0, Kin.LENGTH], kin[0, Kin.WIDTH] = NodeKind.AV, 15.0, L, W
    kin[0, Kin.ON_ROAD] = 1.0
    for i, row in enumerate(lead, start=1):
        kin[i, Kin.LENGTH], kin[i, Kin.WIDTH], kin[i, Kin.KIND], kin[i, Kin.ON_ROAD] = L, W, NodeKind.BV, 1.0
        for col, val in row.items():
            kin[i, col] = val
    return kin


def _td(kin, action_mask=None):
    kin = kin if kin.ndim >= 3 else kin.unsqueeze(0)
    obs = {"kinematics": kin, "node_mask": kin[..., Kin.KIND] != 0}
    agents = {"observation": obs}
    if action_mask is not None:
        agents["action_mask"] = action_mask
    return TensorDict({"agents": agents}, batch_size=kin.shape[:-3])


def _annotate(kin, **kw):
    return DCZRiskAnnotator(**kw)(_td(kin))["agents"]


def test_free_driving_sits_at_the_floor():
    kin = _kin(lead=[{Kin.X: 80.0, Kin.SPEED: 15.0}, {Kin.X: 30.0, Kin.Y: 3.2, Kin.LAT_OFFSET: 3.2, Kin.SPEED: 12.0}])
    out = _annotate(kin)
    assert out["risk"].item() == pytest.approx(0.1)
    assert math.isinf(out["ttc"].item()) and math.isinf(out["pet"].item())
    assert not out["events"].any()


@pytest.mark.parametrize("gap,v_lead", [(10.0, 5.0), (20.0, 5.0), (25.0, 10.0), (40.0, 0.0)])
def test_following_ttc_and_risk_closed_form(gap, v_lead):
    kin = _kin(lead=[{Kin.X: gap + L, Kin.SPEED: v_lead}])
    ann = DCZRiskAnnotator()
    out = ann(_td(kin))["agents"]
    ttc = gap / (15.0 - v_lead)
    assert out["ttc"].item() == pytest.approx(ttc, rel=1e-5)
    norm = min(1.0, 1.0 / ttc) if ttc <= 3.0 else 0.0  # defaults: ttc_scale 1 s, tau_v2v 3 s, lambda1 1
    assert out["risk"].item() == pytest.approx(max(0.1, norm), rel=1e-5)


def test_lead_emergency_braking_event_only_ahead_in_lane_and_hard_enough():
    far = {Kin.X: 45.0, Kin.SPEED: 15.0}  # far enough for TTC not to matter (same speed: no TTC at all)
    brake = {**far, Kin.ACCEL: -6.0}
    ev = lambda row: _annotate(_kin(lead=[row]))["events"][0].tolist()
    assert ev(brake) == [True, False, False]
    assert ev({**brake, Kin.ACCEL: -2.0}) == [False, False, False]  # mild braking
    assert ev({**brake, Kin.Y: 3.2, Kin.LAT_OFFSET: 3.2}) == [False, False, False]  # adjacent lane
    assert ev({**brake, Kin.X: -30.0}) == [False, False, False]  # behind the ego
    assert ev({**brake, Kin.X: 70.0}) == [False, False, False]  # beyond lead_range
    assert ev(brake) == ev({**brake, Kin.KIND: NodeKind.AV})  # another AV braking counts as well
    out = _annotate(_kin(lead=[brake]))
    assert out["risk"].item() == pytest.approx(0.5 * 1.0)  # lambda3 * beta_lead


def test_pedestrian_stepping_into_the_lane():
    def ped(y, on_road):
        return {Kin.KIND: NodeKind.PED, Kin.X: 25.0, Kin.Y: y, Kin.HEADING: math.pi / 2, Kin.SPEED: 1.5,
                Kin.LENGTH: 0.5, Kin.WIDTH: 0.5, Kin.ON_ROAD: on_road, Kin.LAT_OFFSET: y}

    on_kerb = _annotate(_kin(lead=[ped(-4.5, 0.0)]))
    stepping = _annotate(_kin(lead=[ped(-2.0, 1.0)]))
    # on the kerb, 4.5 m out: it reaches the ego's strip at (4.5 - 1.15) / 1.5 = 2.23 s, the ego clears x = 25 at
    # (25 + 2.25 + 0.25) / 15 = 1.83 s -> PET 0.4 s; in the DCZ (<= 2 s) but no event
    assert on_kerb["pet"].item() == pytest.approx((4.5 - 1.15) / 1.5 - 27.5 / 15, abs=1e-5)
    assert on_kerb["events"][0].tolist() == [False, False, False]
    assert on_kerb["risk"].item() == pytest.approx(min(1.0, 0.5 / on_kerb["pet"].item()), abs=1e-5)
    # on the carriageway 2 m out: the two occupancy windows overlap -> PET 0 and the pedestrian event
    assert stepping["pet"].item() == 0.0
    assert stepping["events"][0].tolist() == [False, True, False]
    assert stepping["risk"].item() == 1.0
    assert math.isinf(stepping["ttc"].item())  # pedestrians are not in the V2V TTC


def test_cut_in_event_from_heading_and_from_yaw_rate():
    side = {Kin.X: 20.0, Kin.Y: 3.2, Kin.LAT_OFFSET: 3.2, Kin.SPEED: 15.0}
    ev = lambda row: _annotate(_kin(lead=[row]))["events"][0, 2].item()
    assert ev({**side, Kin.HEADING: -0.1})  # heading into the ego lane: 1.5 m/s lateral
    assert not ev({**side, Kin.HEADING: 0.1})  # heading away
    assert not ev(side)  # driving straight in its own lane
    assert ev({**side, Kin.YAW_RATE: -0.3})  # starting to turn in
    assert not ev({**side, Kin.HEADING: -0.1, Kin.SPEED: 0.0})  # parked
    assert not ev({**side, Kin.HEADING: -0.1, Kin.X: -20.0})  # behind the ego
    right = {**side, Kin.Y: -3.2, Kin.LAT_OFFSET: -3.2}
    assert ev({**right, Kin.HEADING: 0.1}) and not ev({**right, Kin.HEADING: -0.1})  # mirrored on the right


def test_cut_in_is_measured_in_the_road_frame_not_the_ego_heading():
    kin = _kin(lead=[{Kin.X: 20.0, Kin.Y: 3.2, Kin.LAT_OFFSET: 3.2, Kin.SPEED: 15.0}])  # straight, adjacent lane
    kin[0, Kin.HEADING] = 0.2  # the ego itself steers left
    assert not _annotate(kin)["events"][0, 2]  # road frame (heading 0): the neighbour is not cutting in
    assert _annotate(kin, road_heading=None)["events"][0, 2]  # in the ego's own frame it would look like one


def test_padding_and_masked_nodes_never_count():
    kin = _kin(n_nodes=5, lead=[{Kin.X: 100.0, Kin.SPEED: 15.0}])
    # padding rows (kind 0) full of values that would be a crash, a braking lead and a pedestrian on the road
    kin[2:, Kin.X], kin[2:, Kin.LENGTH], kin[2:, Kin.WIDTH] = 3.0, 4.0, 2.0
    kin[2:, Kin.ACCEL], kin[2:, Kin.ON_ROAD] = -9.0, 1.0
    out = _annotate(kin)
    assert out["risk"].item() == pytest.approx(0.1) and not out["events"].any()
    # a real, crashing node that the env masks out does not count either
    kin[2, Kin.KIND] = NodeKind.BV
    td = _td(kin)
    td["agents", "observation", "node_mask"][..., 2] = False
    assert DCZRiskAnnotator()(td)["agents", "risk"].item() == pytest.approx(0.1)
    kin_td = _td(kin)
    assert DCZRiskAnnotator()(kin_td)["agents", "ttc"].item() == 0.0  # once unmasked it is a crash


def test_batched_offline_forward_matches_per_sample_and_stays_in_bounds():
    g = torch.Generator().manual_seed(0)
    B, A, N = 6, 3, 8
    kin = torch.zeros(B, A, N, KIN_FEATURES)
    kin[..., Kin.X] = torch.rand(B, A, N, generator=g) * 80 - 20
    kin[..., Kin.Y] = torch.rand(B, A, N, generator=g) * 12 - 6
    kin[..., Kin.HEADING] = torch.randn(B, A, N, generator=g) * 0.5
    kin[..., Kin.SPEED] = torch.rand(B, A, N, generator=g) * 15
    kin[..., Kin.ACCEL] = torch.randn(B, A, N, generator=g) * 3
    kin[..., Kin.LENGTH], kin[..., Kin.WIDTH] = 4.5, 1.8
    kin[..., Kin.KIND] = torch.randint(0, 4, (B, A, N), generator=g).float()
    kin[..., 0, Kin.KIND] = NodeKind.AV
    kin[..., Kin.ON_ROAD] = (torch.rand(B, A, N, generator=g) > 0.5).float()
    kin[..., Kin.YAW_RATE] = torch.randn(B, A, N, generator=g) * 0.2
    kin[..., Kin.LAT_OFFSET] = kin[..., Kin.Y] - kin[..., :1, Kin.Y]
    ann = DCZRiskAnnotator(vehicle_pet=True)
    out = ann(_td(kin))["agents"]
    assert out["risk"].shape == (B, A, 1) and out["events"].shape == (B, A, len(EVENT_NAMES))
    assert out["events"].dtype == torch.bool
    assert torch.isfinite(out["risk"]).all() and (out["risk"] >= 0.1).all() and (out["risk"] <= 1).all()
    assert out["risk"].gt(0.1).any() and out["risk"].eq(0.1).any()  # the sample covers both regimes
    for b in range(B):
        single = ann(_td(kin[b].clone()))["agents"]
        for key in ("risk", "ttc", "pet", "events"):
            torch.testing.assert_close(single[key], out[key][b])


def _table():
    accel = torch.arange(-5, 6).float()
    steer = torch.arange(-6, 7).float() * 0.5 / 6
    return torch.cat([torch.zeros(1, 2), torch.stack([accel[accel != 0], torch.zeros(10)], -1),
                      torch.stack([torch.zeros(12), steer[steer != 0]], -1)])


def test_forbidden_actions_from_the_table():
    table = _table()
    assert table.shape == (N_ACTIONS, 2)
    forb = forbidden_under_low_ttc(table)
    assert forb.tolist() == [True] + [bool(a > 0) for a in table[1:11, 0]] + [False] * 12
    with pytest.raises(ValueError, match=r"\[n_actions, 2\]"):
        forbidden_under_low_ttc(torch.zeros(23))


def test_constraint_e_masks_accelerating_only_under_low_front_ttc():
    ann = DCZRiskAnnotator(ttc_mask_threshold=1.5, action_table=_table())
    forb = forbidden_under_low_ttc(_table())
    kin = torch.stack([
        _kin(lead=[{Kin.X: 10.0 + L, Kin.SPEED: 5.0}]),  # TTC 1.0 s ahead: masked
        _kin(lead=[{Kin.X: 30.0 + L, Kin.SPEED: 5.0}]),  # TTC 3.0 s: not masked
        _kin(lead=[{Kin.X: -10.0 - L, Kin.SPEED: 25.0}]),  # closing fast from behind: accelerating stays legal
    ])
    full = torch.ones(3, N_ACTIONS, dtype=torch.bool)
    out = ann(_td(kin.unsqueeze(0), full.unsqueeze(0)))["agents"]
    mask = out["action_mask"][0]
    assert out["ttc"][0, 2].item() == pytest.approx(1.0)
    assert mask[0].tolist() == (~forb).tolist()
    assert mask[1].all() and mask[2].all()
    # never all-False: if only forbidden actions were legal, the env's mask stays as it was
    only_forb = forb.clone().unsqueeze(0).expand(3, -1).clone()
    out = ann(_td(kin.unsqueeze(0), only_forb.unsqueeze(0)))["agents"]
    assert torch.equal(out["action_mask"][0], only_forb)
    # disabled by default
    out = DCZRiskAnnotator()(_td(kin.unsqueeze(0), full.unsqueeze(0)))["agents"]
    assert out["action_mask"].all()


def test_bad_parameters_raise_clear_errors():
    with pytest.raises(ValueError, match="w0.*1.5"):
        DCZRiskAnnotator(w0=1.5)
    with pytest.raises(ValueError, match="tau_v2v.*-1"):
        DCZRiskAnnotator(tau_v2v=-1.0)
    with pytest.raises(ValueError, match="betas"):
        DCZRiskAnnotator(betas=(1.0, 1.0))
    with pytest.raises(ValueError, match="lead_decel_threshold"):
        DCZRiskAnnotator(lead_decel_threshold=4.0)


@pytest.mark.parametrize("alpha0", [0.5, 1.0, 0.3, 1.2])
def test_alpha_scheduler_rejects_alpha0_outside_open_interval(alpha0):
    with pytest.raises(ValueError, match=rf"alpha0={alpha0}"):
        AlphaScheduler(alpha0=alpha0)


@pytest.mark.parametrize("tau", [0.0, -0.1, 1.01])
def test_alpha_scheduler_rejects_tau_risk_outside_range(tau):
    with pytest.raises(ValueError, match=rf"tau_risk={tau}"):
        AlphaScheduler(tau_risk=tau)


def test_alpha_piecewise_and_smooth():
    risk = torch.linspace(0.1, 1.0, 91).reshape(-1, 1)
    td = TensorDict({"agents": {"risk": risk}}, batch_size=[])
    pw = AlphaScheduler(alpha0=0.9, tau_risk=0.6)(td.clone())["agents", "alpha"]
    expected = torch.where(risk >= 0.6, 0.9, 1 - 0.9)
    torch.testing.assert_close(pw, expected)
    sm = AlphaScheduler(alpha0=0.9, tau_risk=0.6, mode="smooth", temperature=0.05)(td.clone())["agents", "alpha"]
    assert (sm.diff(dim=0) >= 0).all() and (sm > 0.1 - 1e-6).all() and (sm < 0.9 + 1e-6).all()
    mid = AlphaScheduler(alpha0=0.9, tau_risk=0.6, mode="smooth").alpha(torch.tensor([0.6]))
    assert mid.item() == pytest.approx(0.5)
    steep = AlphaScheduler(alpha0=0.9, tau_risk=0.6, mode="smooth", temperature=1e-4)(td.clone())["agents", "alpha"]
    far = (risk - 0.6).abs() > 0.01
    torch.testing.assert_close(steep[far], expected[far])
    with pytest.raises(ValueError, match="mode"):
        AlphaScheduler(mode="sigmoid")
    with pytest.raises(ValueError, match="temperature"):
        AlphaScheduler(mode="smooth", temperature=0.0)


class _ToyFollowEnv(EnvBase):
    """A tiny TorchRL env emitting the kinematics contract: each agent follows a lead that brakes at step 5."""

    def __init__(self, n_agents=2, n_nodes=4):
        super().__init__(batch_size=[])
        self.A, self.N = n_agents, n_nodes
        A, N = n_agents, n_nodes
        self.observation_spec = Composite(
            agents=Composite(
                observation=Composite(kinematics=Unbounded((A, N, KIN_FEATURES)),
                                      node_mask=Binary(n=N, shape=(A, N), dtype=torch.bool), shape=(A,)),
                action_mask=Binary(n=N_ACTIONS, shape=(A, N_ACTIONS), dtype=torch.bool), shape=(A,)))
        self.action_spec = Composite(agents=Composite(action=Categorical(N_ACTIONS, shape=(A,)), shape=(A,)))
        self.reward_spec = Composite(agents=Composite(reward=Unbounded((A, 1)), shape=(A,)))

    def _obs(self):
        kin = torch.zeros(self.A, self.N, KIN_FEATURES)
        kin[:, :2, Kin.LENGTH], kin[:, :2, Kin.WIDTH] = L, W
        kin[:, 0, Kin.KIND], kin[:, 1, Kin.KIND] = NodeKind.AV, NodeKind.BV
        kin[:, 0, Kin.X], kin[:, 0, Kin.SPEED] = self.x_ego, 15.0
        kin[:, 1, Kin.X], kin[:, 1, Kin.SPEED], kin[:, 1, Kin.ACCEL] = self.x_lead, self.v_lead, self.a_lead
        obs = TensorDict({"kinematics": kin, "node_mask": kin[..., Kin.KIND] != 0}, [self.A])
        agents = TensorDict({"observation": obs, "action_mask": torch.ones(self.A, N_ACTIONS, dtype=torch.bool)},
                            [self.A])
        return TensorDict({"agents": agents}, [])

    def _reset(self, td):
        self.t, self.x_ego, self.x_lead, self.v_lead, self.a_lead = 0, 0.0, 40.0, 15.0, 0.0
        return self._obs().update({"done": torch.zeros(1, dtype=torch.bool),
                                   "terminated": torch.zeros(1, dtype=torch.bool)})

    def _step(self, td):
        self.t += 1
        self.a_lead = -8.0 if 5 <= self.t and self.v_lead > 0 else 0.0
        self.v_lead = max(0.0, self.v_lead + 0.1 * self.a_lead)
        self.x_ego += 1.5
        self.x_lead += 0.1 * self.v_lead
        out = self._obs()
        out["agents", "reward"] = torch.zeros(self.A, 1)
        done = torch.tensor([self.t >= 20])
        return out.update({"done": done, "terminated": done})

    def _set_seed(self, seed):
        return seed


def test_specs_reset_and_step_in_a_transformed_env():
    env = TransformedEnv(_ToyFollowEnv(), DCZRiskAnnotator(ttc_mask_threshold=1.5, action_table=_table()))
    env.append_transform(AlphaScheduler(alpha0=0.8, tau_risk=0.5))
    check_env_specs(env)
    spec = env.observation_spec
    assert spec[Keys.risk].shape == (2, 1) and spec[Keys.events].shape == (2, 3) and spec[Keys.alpha].shape == (2, 1)
    td = env.reset()
    assert td[Keys.risk].eq(0.1).all() and td[Keys.alpha].eq(0.2).all()
    roll = env.rollout(20, break_when_any_done=False)
    risk = roll["next", *Keys.risk][:, 0, 0]
    events = roll["next", *Keys.events][:, 0]
    assert events[5:, 0].any() and not events[:4, 0].any()  # the braking shows up as the event
    assert risk[:4].eq(0.1).all() and risk[6:].max() > 0.5
    alpha = roll["next", *Keys.alpha][:, 0, 0]
    torch.testing.assert_close(alpha, torch.where(risk >= 0.5, 0.8, 0.2))


def test_outputs_are_ordinary_tensors_usable_in_autograd():
    kin = _kin(lead=[{Kin.X: 10.0 + L, Kin.SPEED: 5.0}])
    td = AlphaScheduler()(DCZRiskAnnotator()(_td(kin)))
    w = torch.ones(1, requires_grad=True)
    (td["agents", "alpha"] * w * td["agents", "risk"]).sum().backward()  # would fail on inference-mode tensors
    assert w.grad is not None and not td["agents", "risk"].is_inference()


def test_numpy_and_torch_backends_agree():
    """CPU steps run the DCZ code on NumPy views, other tensors (grad, devices) on torch: same numbers."""
    g = torch.Generator().manual_seed(5)
    B, A, N = 4, 2, 10
    kin = torch.zeros(B, A, N, KIN_FEATURES)
    kin[..., Kin.X] = torch.rand(B, A, N, generator=g) * 60 - 10
    kin[..., Kin.Y] = torch.rand(B, A, N, generator=g) * 10 - 5
    kin[..., Kin.HEADING] = torch.randn(B, A, N, generator=g)
    kin[..., Kin.SPEED] = torch.rand(B, A, N, generator=g) * 15
    kin[..., Kin.ACCEL] = torch.randn(B, A, N, generator=g) * 4
    kin[..., Kin.LENGTH], kin[..., Kin.WIDTH] = 4.5, 1.8
    kin[..., Kin.KIND] = torch.randint(0, 4, (B, A, N), generator=g).float()
    kin[..., 0, Kin.KIND] = NodeKind.AV
    kin[..., Kin.ON_ROAD] = 1.0
    kin[..., Kin.LAT_OFFSET] = kin[..., Kin.Y]
    am = torch.rand(B, A, N_ACTIONS, generator=g) > 0.3
    for vehicle_pet in (True, False):
        ann = DCZRiskAnnotator(ttc_mask_threshold=2.0, action_table=_table(), vehicle_pet=vehicle_pet)
        fast = ann._compute(kin, None, am)
        slow = ann._compute(kin.clone().requires_grad_(), None, am)  # autograd input: the torch path
        for key in ("risk", "ttc", "pet", "events", "action_mask", "ttc_nodes", "pet_nodes"):
            torch.testing.assert_close(fast[key], slow[key].detach(), msg=key)
        no_ped = kin.clone()
        no_ped[..., Kin.KIND] = no_ped[..., Kin.KIND].clamp(max=float(NodeKind.BV))  # the TTC-only fast path
        torch.testing.assert_close(ann._compute(no_ped, None)["risk"],
                                   ann._compute(no_ped.requires_grad_(), None)["risk"])
    assert all(fast[key].dtype == torch.float32 for key in ("risk", "ttc", "pet", "ttc_nodes", "pet_nodes"))
    assert fast["events"].dtype == torch.bool and fast["action_mask"].dtype == torch.bool
    assert (fast["risk"] > 0.1).any() and torch.isfinite(fast["pet"]).any() and fast["events"].any()


def _random_traffic(seed=0, batch=64):
    """``[batch, 2, 6]`` views of traffic along +x (headings within a few degrees of 0) and a random action mask."""
    g = torch.Generator().manual_seed(seed)
    kin = torch.zeros(batch, 2, 6, KIN_FEATURES)
    kin[..., Kin.KIND] = torch.randint(0, 4, (batch, 2, 6), generator=g).float()
    kin[..., 0, Kin.KIND] = NodeKind.AV
    kin[..., Kin.X] = torch.rand(batch, 2, 6, generator=g) * 60 - 10
    kin[..., Kin.Y] = torch.rand(batch, 2, 6, generator=g) * 6 - 3
    kin[..., Kin.SPEED] = torch.rand(batch, 2, 6, generator=g) * 20
    kin[..., Kin.HEADING] = torch.randn(batch, 2, 6, generator=g) * 0.1
    kin[..., Kin.LENGTH], kin[..., Kin.WIDTH] = L, W
    amask = torch.rand(batch, 2, N_ACTIONS, generator=g) < 0.6
    amask[..., 0] = True
    return kin, amask


def _rotated(kin, theta):
    """The same scene on a road of heading ``theta``: positions and headings turned by ``theta`` about the origin
    (the road-frame columns, lateral offset and yaw rate, are unchanged)."""
    out = kin.clone()
    c, s = math.cos(theta), math.sin(theta)
    x, y = kin[..., Kin.X], kin[..., Kin.Y]
    out[..., Kin.X], out[..., Kin.Y] = c * x - s * y, s * x + c * y
    out[..., Kin.HEADING] = kin[..., Kin.HEADING] + theta
    return out


def test_low_ttc_action_mask_alone_masks_as_the_annotator():
    """Constraint (e) as its own transform after a non-masking annotator = the annotator's own masking."""
    from drs_torchrl.transforms import LowTTCActionMask

    kin, amask = _random_traffic()
    for front_only in (True, False):
        both = DCZRiskAnnotator(ttc_mask_threshold=1.5, mask_front_only=front_only, action_table=_table())
        ref = both(_td(kin.clone(), amask.clone()))["agents", "action_mask"]
        alone = LowTTCActionMask(1.5, front_only=front_only, action_table=_table())
        got = alone(DCZRiskAnnotator()(_td(kin.clone(), amask.clone())))["agents", "action_mask"]
        assert torch.equal(got, ref) and not torch.equal(ref, amask)  # the sample exercises the constraint
        # the torch path (what a GPU batch takes: here a tensor that requires grad) gives the same mask
        td = _td(kin.clone().requires_grad_(True), amask.clone())
        assert torch.equal(alone(DCZRiskAnnotator()(td))["agents", "action_mask"], ref)
    with pytest.raises(ValueError, match="threshold"):
        LowTTCActionMask(0.0)


def test_constraint_e_on_a_road_not_along_x_masks_as_on_the_unrotated_road():
    """On a road of heading 2 rad (the scene of a road along +x, turned), LowTTCActionMask and the annotator's own
    constraint (e) mask exactly as on the unrotated road once they are given the road's heading, and agree with each
    other; judged along x (road heading 0, what LowTTCActionMask used to default to on any env) the mask differs."""
    from drs_torchrl.transforms import LowTTCActionMask

    theta = 2.0
    kin, amask = _random_traffic(seed=1)
    kin[..., Kin.LAT_OFFSET], kin[..., Kin.ON_ROAD] = kin[..., Kin.Y], 1.0  # the ego lane centred on y = 0
    kin[..., Kin.ACCEL] = torch.linspace(-8.0, 1.0, kin[..., 0].numel()).reshape(kin.shape[:-1])  # some brake hard
    turned = _rotated(kin, theta)
    ref = LowTTCActionMask(1.5, action_table=_table())(_td(kin.clone(), amask.clone()))["agents", "action_mask"]
    assert not torch.equal(ref, amask)  # the sample exercises the constraint
    alone = LowTTCActionMask(1.5, road_heading=theta, action_table=_table())
    assert torch.equal(alone(_td(turned.clone(), amask.clone()))["agents", "action_mask"], ref)
    own = DCZRiskAnnotator(road_heading=theta, ttc_mask_threshold=1.5, action_table=_table())
    out = own(_td(turned.clone(), amask.clone()))["agents"]
    assert torch.equal(out["action_mask"], ref)
    unrotated = DCZRiskAnnotator(ttc_mask_threshold=1.5, action_table=_table())(_td(kin.clone(), amask.clone()))
    assert torch.equal(out["events"], unrotated["agents", "events"]) and unrotated["agents", "events"].any()
    torch.testing.assert_close(out["risk"], unrotated["agents", "risk"])
    along_x = LowTTCActionMask(1.5, road_heading=0.0, action_table=_table())
    assert not torch.equal(along_x(_td(turned.clone(), amask.clone()))["agents", "action_mask"], ref)
    # offline (no env to follow) both default to a road along +x
    assert LowTTCActionMask().road_heading == DCZRiskAnnotator().road_heading == 0.0
    with pytest.raises(ValueError, match=r"road_heading must be .* got 'north'"):
        LowTTCActionMask(road_heading="north")


def test_a_new_hazard_event_is_one_spec():
    from drs_torchrl.transforms import HazardEvent, default_hazard_events

    stopped = HazardEvent("stopped_ahead", "vehicle", {"lon": (1e-6, 40.0), "abs_lat": (0.0, 1.6), "accel": (-0.1, 0.1)})
    ann = DCZRiskAnnotator(events=(*default_hazard_events(), stopped), betas=(1.0, 1.0, 0.7, 0.6))
    kin = _kin(lead=[{Kin.X: 35.0, Kin.SPEED: 15.0}])  # a vehicle 35 m ahead at our speed: no TTC, not braking
    out = ann(_td(kin))["agents"]
    assert ann.event_names == (*EVENT_NAMES, "stopped_ahead")
    assert out["events"].squeeze(0).tolist() == [False, False, False, True]
    assert out["risk"].item() == pytest.approx(0.5 * 0.6)  # lambda3 * beta of the new event
    spec = ann.transform_observation_spec(Composite(
        {"agents": Composite({"observation": Composite(
            {"kinematics": Unbounded(shape=(2, 4, KIN_FEATURES))}, shape=(2,))}, shape=(2,))}))
    assert spec["agents", "events"].shape == (2, 4)
    # the defaults are the paper's three events, and the same results as before
    assert tuple(e.name for e in default_hazard_events()) == EVENT_NAMES
    base = DCZRiskAnnotator()(_td(kin))["agents"]
    assert base["events"].shape[-1] == 3 and base["risk"].item() == pytest.approx(0.1)
    with pytest.raises(ValueError, match="betas"):
        DCZRiskAnnotator(events=(*default_hazard_events(), stopped))
    with pytest.raises(ValueError, match="unknown features"):
        HazardEvent("x", "vehicle", {"speed": (0.0, 1.0)})
    with pytest.raises(ValueError, match="kind"):
        HazardEvent("x", "cyclist")
