"""The scenario registry is the one seam for new scenarios: a scenario defined and registered in this file alone
(its own net built with netconvert in a tmp dir: a straight 2-lane road with a braking lead) runs through
MASCSSimulation and the TorchRL face without touching src/."""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import textwrap

import numpy as np
import pytest

from drs_torchrl.contract import Kin
from drs_torchrl.envs.core import EVAL_SEEDS, SCENARIOS, MASCSSimulation
from drs_torchrl.envs.road import Road, driving_lane_widths
from drs_torchrl.envs.scenarios import (
    CAR_LEN, SCENARIO_CLASSES, Placement, Scenario, ScenarioAPI, ScenarioSpec, Variant, check_lane_width, eval_seeds,
    formation, get_scenario, register_scenario, scenario_names, unregister_scenario,
)
from drs_torchrl.sumo_nets import NETS_DIR
from drs_torchrl.sumo_nets.build import SCENARIO_NETS, build_net

from conftest import registered_scenario, registry_state

NAME = "straight2"


@dataclasses.dataclass(kw_only=True)
class LeadVariant(Variant):
    speed: float
    brake_time: float
    lead: Placement


class BrakingLead(Scenario):
    """Two AVs behind a lead on a straight 2-lane road; the lead brakes at 6 m/s^2 at ``brake_time``."""

    hazard_steps = 60
    v_des = 12.0
    av_edges = ("AB",)
    goal_x = 280.0

    def max_participants(self, n_av):
        return n_av + 1

    def sample(self, rng, n_av):
        speed = self.u(rng, "speed")
        lanes, pos = formation(rng, n_av, 2, 60.0, 0, (12.0, 20.0), (-15.0, -5.0))
        return LeadVariant(speed=speed, brake_time=self.u(rng, "brake_time"),
                           av=[Placement(ln, x, speed) for ln, x in zip(lanes, pos)],
                           lead=Placement(0, 60.0 + self.u(rng, "gap") + CAR_LEN, speed), state={"v": speed})

    def populate(self, sim: ScenarioAPI, v):
        sim.place("lead", v.lead)

    def after_insert(self, sim: ScenarioAPI, v):
        sim.api.vehicle.setLaneChangeMode("lead", 0)
        sim.api.vehicle.setSpeed("lead", v.speed)

    def control(self, sim: ScenarioAPI, v):
        if sim.t * sim.step_length + 1e-9 < v.brake_time or "lead" not in sim.api.vehicle.getIDList():
            return
        v.state["v"] = max(v.state["v"] - 6.0 * sim.step_length, 0.0)
        sim.api.vehicle.setSpeedMode("lead", 0)
        sim.api.vehicle.setSpeed("lead", v.state["v"])


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    d = tmp_path_factory.mktemp("straight2")
    (d / f"{NAME}.nod.xml").write_text(textwrap.dedent("""\
        <nodes>
            <node id="A" x="0" y="0" type="priority"/>
            <node id="B" x="300" y="0" type="priority"/>
        </nodes>"""))
    (d / f"{NAME}.edg.xml").write_text(textwrap.dedent("""\
        <edges>
            <edge id="AB" from="A" to="B" numLanes="2" speed="20" width="3.5"/>
        </edges>"""))
    (d / f"{NAME}.add.xml").write_text('<additional><route id="r_main" edges="AB"/></additional>')
    s = ScenarioSpec(name=NAME, scenario=BrakingLead, net_file=d / f"{NAME}.net.xml",
                     additional_files=(NETS_DIR / "vtypes.add.xml", d / f"{NAME}.add.xml"), lane_width=3.5,
                     horizon=120, eval_offset=900_000, net_sources=d,
                     defaults={"speed": (10.0, 12.0), "gap": (20.0, 30.0), "brake_time": (1.0, 2.0)})
    with registered_scenario(s):
        build_net(NAME)
        yield s


def test_new_scenario_registers_and_builds(spec):
    assert get_scenario(NAME) is spec and get_scenario(NAME).lane_width == 3.5
    assert NAME in scenario_names() and SCENARIO_CLASSES[NAME] is BrakingLead
    assert BrakingLead.spec is spec and BrakingLead.horizon == 120 and BrakingLead.name == NAME
    assert spec.net_file.is_file()
    assert eval_seeds(NAME, 3) == (1_900_000, 1_900_001, 1_900_002)
    # the derived views are live: the new scenario is in every one of them while it is registered
    assert SCENARIOS == ("lveb", "opi", "rpc", "ij", NAME) and SCENARIOS.index(NAME) == 4
    assert EVAL_SEEDS[NAME][:3] == eval_seeds(NAME, 3) and SCENARIO_NETS[NAME] == ()
    road = Road.from_net(spec.net_file, "AB")
    assert road.lane_width == spec.lane_width and len(road.lane_y) == 2


def test_new_scenario_runs_an_episode(spec):
    sim = MASCSSimulation(NAME, n_av=2, obs_mode="local", decision_interval=2)
    try:
        obs = sim.reset(seed=eval_seeds(NAME, 1)[0])
        assert sim.max_nodes == 3 and obs["node_mask"][:, :3].all()
        ids, w = sim.world_kinematics()
        assert ids == ["av_0", "av_1", "lead"]
        assert w[2, Kin.X] - w[0, Kin.X] - CAR_LEN == pytest.approx(sim._variant.lead.pos - 60.0 - CAR_LEN, abs=0.05)
        lead_v, rng = [], np.random.default_rng(0)
        while sim.alive.any() and sim.t < 60:
            res = sim.step(np.array([rng.choice(np.flatnonzero(m)) for m in obs["action_mask"]]))
            obs = res.obs
            assert np.isfinite(res.reward).all() and np.isfinite(res.safety_reward).all()
            ids, w = sim.world_kinematics()
            if "lead" in ids:
                lead_v.append(w[ids.index("lead"), Kin.SPEED])
        assert min(lead_v) < max(lead_v) - 3.0  # the lead really braked
    finally:
        sim.close()


def test_new_scenario_through_the_torchrl_face(spec):
    from torchrl.envs.utils import check_env_specs

    from drs_torchrl.envs import MASCSEnv, MaskedRandomPolicy

    env = MASCSEnv(NAME, n_av=2, horizon=20, seed=0)
    try:
        check_env_specs(env, seed=0)
        td = env.rollout(10, MaskedRandomPolicy(seed=0))
        assert td["agents", "action"].shape == (10, 2)
    finally:
        env.close()


def test_run_builders_read_the_road_from_the_registry(spec):
    """The recipes' env factory gives the DCZ annotator the scenario's 3.5 m lanes (not the shipped 3.2 m) and its
    road heading (a non-zero one, unlike every shipped scenario's and the annotator's default 0), and the decision
    step comes from the spec's step length, without starting SUMO."""
    from drs_torchrl.training import decision_dt, make_env_factory

    class TiltedLead(BrakingLead):  # the same road, registered with a heading (one class per registered scenario)
        pass

    assert decision_dt({"env": {"scenario": NAME, "decision_interval": 3}}) == pytest.approx(3 * spec.step_length)
    tilted = dataclasses.replace(spec, name=NAME + "_tilted", scenario=TiltedLead, road_heading=0.25,
                                 eval_offset=920_000)
    with registered_scenario(tilted):
        env = make_env_factory({"env": {"scenario": tilted.name, "n_av": 2, "horizon": 10}}, "drs_ppo")()
        try:
            ann = env.transform[0]
            assert type(ann).__name__ == "DCZRiskAnnotator"
            assert ann.lane_width == 3.5 and ann.road_heading == 0.25
            td = env.rollout(5, break_when_any_done=False)
            assert td["next", "agents", "risk"].isfinite().all()
        finally:
            env.close()
    # an explicit cfg.risk value still wins
    env = make_env_factory({"env": {"scenario": NAME, "n_av": 2, "horizon": 10}, "risk": {"lane_width": 3.0}}, "cppo")()
    try:
        assert env.transform[0].lane_width == 3.0
    finally:
        env.close()


def test_registry_guards(spec):
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.horizon = 5
    with pytest.raises(ValueError, match="already registered"):
        register_scenario(dataclasses.replace(spec, horizon=99))
    with pytest.raises(ValueError, match="eval_offset 0 .* taken by 'lveb'"):
        register_scenario(dataclasses.replace(spec, name="other", eval_offset=0))
    with pytest.raises(ValueError, match="BrakingLead is already registered as 'straight2'"):
        register_scenario(dataclasses.replace(spec, name="other", eval_offset=910_000))
    with pytest.raises(ValueError, match="multiple of"):
        dataclasses.replace(spec, eval_offset=123)
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        get_scenario("nope")
    assert "other" not in scenario_names()


@pytest.mark.parametrize("name", ["lveb", "opi", "rpc", "ij"])
def test_shipped_specs_match_their_nets(name):
    s = get_scenario(name)
    road = Road.from_net(s.net_file, s.scenario.av_edges[0])
    assert s.lane_width == road.lane_width
    assert math.isclose(s.road_heading, 0.0) and s.step_length == 0.1
    assert s.eval_offset == 10_000 * SCENARIOS.index(name) and EVAL_SEEDS[name][0] == 1_000_000 + s.eval_offset
    assert s.scenario.horizon == s.horizon and dict(s.scenario.defaults) == dict(s.defaults)


def test_annotator_reads_the_road_of_its_parent_env(spec):
    """``make_env(scen, transforms=[DCZRiskAnnotator()])`` measures lanes in the scenario's 3.5 m, not the 3.2 m
    default: the lead-braking event of a node 1.7 m off the ego lane centre fires (inside 3.5 / 2) only then."""
    import torch
    from tensordict import TensorDict

    from drs_torchrl.contract import KIN_FEATURES, NodeKind
    from drs_torchrl.envs import make_env
    from drs_torchrl.transforms import DCZRiskAnnotator

    kin = torch.zeros(1, 2, KIN_FEATURES)  # a hard-braking car 20 m ahead, 1.7 m off the ego lane centre
    kin[..., Kin.LENGTH], kin[..., Kin.WIDTH], kin[..., Kin.KIND] = 4.5, 1.8, NodeKind.AV
    kin[0, 0, Kin.SPEED], kin[0, 1, Kin.SPEED] = 10.0, 10.0
    kin[0, 1, Kin.X], kin[0, 1, Kin.Y], kin[0, 1, Kin.LAT_OFFSET], kin[0, 1, Kin.ACCEL] = 20.0, 1.7, 1.7, -6.0
    td = TensorDict({"agents": {"observation": {"kinematics": kin, "node_mask": kin[..., Kin.KIND] > 0}}})

    def lead_braking(ann):
        return bool(ann(td.clone())["agents", "events"][0, 0])

    loose = DCZRiskAnnotator()
    assert (loose.lane_width, loose.road_heading) == (3.2, 0.0) and not lead_braking(loose)  # no env: the default
    env = make_env(NAME, n_av=2, horizon=10, transforms=[DCZRiskAnnotator(), DCZRiskAnnotator(lane_width=3.0)])
    try:
        followed, explicit = env.transform[0], env.transform[1]
        assert (followed.lane_width, followed.road_heading) == (spec.lane_width, spec.road_heading)
        assert followed.events[0].bounds["abs_lat"][1] == pytest.approx(0.5 * spec.lane_width)
        assert explicit.lane_width == 3.0  # an explicit value wins, even one the env disagrees with
        assert lead_braking(followed) and not lead_braking(explicit)
        out = env.reset(seed=eval_seeds(NAME, 1)[0])
        assert out["agents", "risk"].shape == (2, 1) and followed.lane_width == spec.lane_width
    finally:
        env.close()
def test_unregister_gives_the_class_its_attributes_back(spec):
    """register_scenario binds spec, name, horizon, road_heading and defaults on the class; unregister undoes it."""

    class Probe(BrakingLead):
        horizon = 77  # the class's own value comes back; the others fall back to BrakingLead's again

    before = registry_state()
    probe = dataclasses.replace(spec, name="probe", scenario=Probe, horizon=33, road_heading=0.5, eval_offset=930_000)
    register_scenario(probe)
    assert (Probe.spec, Probe.name, Probe.horizon, Probe.road_heading) == (probe, "probe", 33, 0.5)
    assert "probe" in SCENARIOS and "probe" in EVAL_SEEDS and "probe" in SCENARIO_CLASSES and "probe" in SCENARIO_NETS
    unregister_scenario("probe")
    assert Probe.horizon == 77 and Probe.spec is spec and Probe.name == NAME and Probe.road_heading == 0.0
    assert not {"spec", "name", "road_heading", "defaults"} & set(Probe.__dict__)
    assert "probe" not in SCENARIOS and "probe" not in EVAL_SEEDS and "probe" not in SCENARIO_CLASSES
    assert "probe" not in SCENARIO_NETS and registry_state() == before
    with pytest.raises(KeyError):
        EVAL_SEEDS["probe"]


def _width_error(name, declared, found, net_name):
    """The start of check_lane_width's message, as a regex: both widths, the net, the fix."""
    return (rf"scenario '{name}' declares lane_width={declared} m, but the driving lanes of its net {net_name} "
            rf"\(AV-route edges \('AB',\), lanes open to passenger cars\) are {found} wide: the DCZ annotator .* "
            rf"Fix: ")


def test_a_lane_width_the_net_does_not_have_is_refused_at_registration(spec):
    """straight2's net has 3.5 m lanes: a spec of that net declaring 3.2 m (what the annotator and the hazard events
    would measure lanes in) is refused, the message naming both widths and the two fixes; nothing is registered."""

    class Narrow(BrakingLead):
        pass

    before = registry_state()
    wrong = dataclasses.replace(spec, name="narrow", scenario=Narrow, lane_width=3.2, eval_offset=940_000)
    found = r"3\.5 m \(AB_0, AB_1\)"
    with pytest.raises(ValueError, match=_width_error("narrow", r"3\.2", found, r"straight2\.net\.xml")
                       + r'declare lane_width=3\.5 in its ScenarioSpec, or give those lanes width="3\.2" in the '
                         r"net's sources and rebuild it \(python -m drs_torchrl\.sumo_nets\.build\)"):
        register_scenario(wrong)
    assert registry_state() == before and "narrow" not in scenario_names() and "spec" not in Narrow.__dict__
    # the net's widths are written to 0.01 m: a declared 3.502 m is the net's 3.50 m
    with registered_scenario(dataclasses.replace(wrong, lane_width=3.502)):
        assert get_scenario("narrow").scenario is Narrow


def test_a_net_built_after_registration_is_checked_when_a_simulation_loads_it(spec, tmp_path):
    """A net that does not exist at registration (built later from its sources) is checked when a simulation loads
    it, before SUMO starts; so is a simulation's own ``net_file=``."""

    class Late(BrakingLead):
        pass

    late = dataclasses.replace(spec, name="late", scenario=Late, lane_width=3.2, eval_offset=950_000,
                               net_file=tmp_path / "late.net.xml")
    with registered_scenario(late):  # no net yet: nothing to check
        shutil.copy(spec.net_file, late.net_file)  # "built": 3.5 m lanes
        with pytest.raises(ValueError, match=_width_error("late", r"3\.2", r"3\.5 m \(AB_0, AB_1\)",
                                                          r"late\.net\.xml")):
            MASCSSimulation("late", n_av=2)
    with pytest.raises(ValueError, match=_width_error("lveb", r"3\.2", r"3\.5 m \(AB_0, AB_1\)",
                                                      r"straight2\.net\.xml")):
        MASCSSimulation("lveb", n_av=2, net_file=spec.net_file)  # lveb's AV edge AB, in straight2's 3.5 m


_NET = """<net>
    <edge id=":A_0" function="internal"><lane id=":A_0_0" index="0" width="9.00"/></edge>
    <edge id="AB" from="A" to="B">
        <lane id="AB_0" index="0" allow="pedestrian" width="2.00"/>
        <lane id="AB_1" index="1" disallow="pedestrian" width="{w1}"/>
        <lane id="AB_2" index="2"/>
        <lane id="AB_3" index="3" disallow="all" width="3.00"/>
    </edge>
    <edge id="S" from="B" to="C"><lane id="S_0" index="0" allow="pedestrian bicycle" width="2.00"/></edge>
</net>
"""


def test_lane_widths_of_a_net_and_the_mixed_width_message(tmp_path):
    """The driving lanes are those sumolib says allow passenger cars (no width: SUMO's 3.2 m); a net with driving
    lanes of two widths gets the one-width fix; a rebuilt net is read again, not served from the cache."""
    net = tmp_path / "mixed.net.xml"
    net.write_text(_NET.format(w1="3.50"))
    assert driving_lane_widths(net, ["AB"]) == {"AB_1": 3.5, "AB_2": 3.2}
    with pytest.raises(ValueError, match=r"edge 'S' of the net .* has no lane that allows 'passenger'"):
        driving_lane_widths(net, ["S"])
    with pytest.raises(ValueError, match=r"edge ':A_0' is not in the net .*; its edges are \['AB', 'S'\]"):
        driving_lane_widths(net, [":A_0"])
    mixed = dataclasses.replace(get_scenario("lveb"), net_file=net)  # LVEB drives on edge AB
    with pytest.raises(ValueError, match=_width_error("lveb", r"3\.2", r"3\.5 m \(AB_1\), 3\.2 m \(AB_2\)",
                                                      r"mixed\.net\.xml")
                       + r"give the AV route's driving lanes one width \(width=\"3\.2\" in the net's sources\)"):
        check_lane_width(mixed)
    st = net.stat()
    net.write_text(_NET.format(w1="3.20"))  # rebuilt, same size: the new modification time reads it again
    os.utime(net, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert driving_lane_widths(net, ["AB"]) == {"AB_1": 3.2, "AB_2": 3.2}
    check_lane_width(mixed)


@pytest.mark.parametrize("name", ["lveb", "opi", "rpc", "ij"])
def test_lane_widths_are_the_lanes_sumolib_reads(name):
    """driving_lane_widths (standard-library XML, no sumolib import at registration) finds, on every plain edge of
    the shipped nets, the lanes and widths sumolib's ``allows('passenger')`` finds (what Road.from_net uses)."""
    import sumolib

    path = get_scenario(name).net_file
    edges = sumolib.net.readNet(str(path)).getEdges()
    assert edges
    for edge in edges:
        want = {ln.getID(): ln.getWidth() for ln in edge.getLanes() if ln.allows("passenger")}
        if want:
            assert driving_lane_widths(path, [edge.getID()]) == want, edge.getID()
        else:
            with pytest.raises(ValueError, match="no lane that allows 'passenger'"):
                driving_lane_widths(path, [edge.getID()])


def test_ttc_mask_reads_the_road_of_its_parent_env(spec):
    """LowTTCActionMask follows the env's scenario as the DCZ annotator does: on a road of heading 0.25 rad both
    judge "ahead" along 0.25 (LowTTCActionMask used to stay at 0 on every env); an explicit value still wins."""
    from drs_torchrl.envs import make_env
    from drs_torchrl.transforms import DCZRiskAnnotator, LowTTCActionMask

    class TiltedRoad(BrakingLead):
        pass

    tilted = dataclasses.replace(spec, name=NAME + "_tilted2", scenario=TiltedRoad, road_heading=0.25,
                                 eval_offset=960_000)
    with registered_scenario(tilted):
        env = make_env(tilted.name, n_av=2, horizon=10, transforms=[
            DCZRiskAnnotator(), LowTTCActionMask(1.2), LowTTCActionMask(1.2, road_heading=0.0)])
        try:
            ann, mask, explicit = env.transform[0], env.transform[1], env.transform[2]
            assert ann.road_heading == mask.road_heading == 0.25 and explicit.road_heading == 0.0
            assert mask._road_dir == pytest.approx((math.cos(0.25), math.sin(0.25)))
            td = env.reset(seed=eval_seeds(tilted.name, 1)[0])
            assert td["agents", "action_mask"].any(-1).all()
        finally:
            env.close()
