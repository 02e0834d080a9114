"""Validation of the one TTC and the PET against SUMO's own surrogate-safety device (SSM), on scripted encounters.

Real SUMO through libsumo, nets built from plain XML into ``tmp_path`` with netconvert. Vehicles are driven at
constant speed (speed mode 0) so that the constant-velocity model of ``drs_torchrl.geometry`` is the truth SSM
should also see. SUMO reports the front-bumper centre and angles in degrees clockwise from north; both are
converted to the ``Kin`` convention (box centre, radians counter-clockwise from +x) here, as the env does.
"""

from __future__ import annotations

import math
import os
import subprocess
import xml.etree.ElementTree as ET

import pytest
import torch

sumo = pytest.importorskip("sumo")
libsumo = pytest.importorskip("libsumo")

from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind  # noqa: E402
from drs_torchrl.geometry import swept_box_pet, ttc_from_kinematics  # noqa: E402

BIN = os.path.join(sumo.SUMO_HOME, "bin")
STEP = 0.1
VLEN, VWID = 5.0, 1.8  # SUMO's default passenger car


def _netconvert(tmp_path, nodes: str, edges: str):
    (tmp_path / "n.nod.xml").write_text(f"<nodes>{nodes}</nodes>")
    (tmp_path / "n.edg.xml").write_text(f"<edges>{edges}</edges>")
    net = tmp_path / "n.net.xml"
    res = subprocess.run(
        [os.path.join(BIN, "netconvert"), "-n", str(tmp_path / "n.nod.xml"), "-e", str(tmp_path / "n.edg.xml"),
         "-o", str(net), "--offset.disable-normalization", "true", "--no-turnarounds", "true"],
        capture_output=True, text=True, timeout=60,
    )
    assert res.returncode == 0, res.stderr
    return net


@pytest.fixture
def sumo_sim(tmp_path):
    """Starts one libsumo simulation with the SSM device on every vehicle; always closes it."""
    ssm_file = tmp_path / "ssm.xml"

    def start(net):
        libsumo.start([
            "sumo", "-n", str(net), "--step-length", str(STEP), "--no-step-log", "true", "--no-warnings", "true",
            "--collision.action", "warn", "--insertion-checks", "none",
            "--device.ssm.probability", "1", "--device.ssm.measures", "TTC DRAC PET",
            "--device.ssm.thresholds", "100 100 100", "--device.ssm.trajectories", "true",
            "--device.ssm.range", "100", "--device.ssm.file", str(ssm_file), "--seed", "1",
        ])
        return ssm_file

    try:
        yield start
    finally:
        if libsumo.simulation.isLoaded():
            libsumo.close()


def _kin_row(veh: str) -> list[float]:
    """One vehicle's Kin row from SUMO (front bumper -> centre, compass degrees -> radians CCW from +x)."""
    x, y = libsumo.vehicle.getPosition(veh)
    h = math.radians(90.0 - libsumo.vehicle.getAngle(veh))
    length, width = libsumo.vehicle.getLength(veh), libsumo.vehicle.getWidth(veh)
    row = [0.0] * KIN_FEATURES
    row[Kin.X], row[Kin.Y] = x - 0.5 * length * math.cos(h), y - 0.5 * length * math.sin(h)
    row[Kin.HEADING], row[Kin.SPEED] = h, libsumo.vehicle.getSpeed(veh)
    row[Kin.LENGTH], row[Kin.WIDTH], row[Kin.KIND], row[Kin.ON_ROAD] = length, width, float(NodeKind.BV), 1.0
    return row


def _ssm_conflicts(ssm_file):
    """{(ego, foe): {"time": [...], "TTC": [...], "PET": float|None}} from SSM's trajectory output."""
    out = {}
    for c in ET.parse(ssm_file).getroot().iter("conflict"):
        spans = {ch.tag: ch.attrib.get("values", "").split() for ch in c}
        na = lambda v: math.nan if v == "NA" else float(v)
        pet = c.find("PET")
        out[(c.attrib["ego"], c.attrib["foe"])] = {
            "time": [float(t) for t in spans["timeSpan"]],
            "TTC": [na(v) for v in spans["TTCSpan"]],
            "ego_xy": [tuple(map(float, p.split(","))) for p in spans["egoPosition"]],
            "PET": None if pet is None or pet.attrib["value"] == "NA" else float(pet.attrib["value"]),
        }
    return out


def _add(veh, route, pos, speed):
    libsumo.vehicle.add(veh, route, departPos=str(pos), departSpeed=str(speed), departLane="0",
                        typeID="DEFAULT_VEHTYPE")


def _drive_at(veh, speed):
    libsumo.vehicle.setSpeedMode(veh, 0)
    libsumo.vehicle.setLaneChangeMode(veh, 0)
    libsumo.vehicle.setSpeed(veh, speed)


FOLLOWING = [(15.0, 10.0, 20.0), (20.0, 5.0, 30.0), (12.0, 11.0, 6.0), (25.0, 15.0, 40.0), (10.0, 0.0, 25.0)]


def test_following_ttc_matches_ssm_per_step(tmp_path, sumo_sim):
    net = _netconvert(tmp_path, '<node id="a" x="0" y="0"/><node id="b" x="3000" y="0"/>',
                      '<edge id="ab" from="a" to="b" numLanes="1" speed="40"/>')
    ssm_file = sumo_sim(net)
    libsumo.route.add("r", ["ab"])
    ours: dict[str, dict[float, float]] = {}
    for i, (v_f, v_l, gap) in enumerate(FOLLOWING):
        f, lead = f"f{i}", f"l{i}"
        _add(f, "r", 10.0, v_f)
        _add(lead, "r", 10.0 + gap + VLEN, v_l)
        libsumo.simulationStep()
        assert {f, lead} <= set(libsumo.vehicle.getIDList()), "insertion failed"
        _drive_at(f, v_f), _drive_at(lead, v_l)
        ours[f] = {}
        for _ in range(400):
            libsumo.simulationStep()
            kin = torch.tensor([_kin_row(f), _kin_row(lead)], dtype=torch.float64)
            ours[f][round(libsumo.simulation.getTime(), 2)] = (ttc_from_kinematics(kin)[1].item(),
                                                               libsumo.vehicle.getPosition(f))
            bumper_gap = (libsumo.vehicle.getLanePosition(lead) - VLEN) - libsumo.vehicle.getLanePosition(f)
            if bumper_gap < 2.0:
                break
        libsumo.vehicle.remove(f), libsumo.vehicle.remove(lead)
        for _ in range(20):  # let the encounter end before the next pair
            libsumo.simulationStep()
    libsumo.close()

    conflicts = _ssm_conflicts(ssm_file)
    for i, (v_f, v_l, gap) in enumerate(FOLLOWING):
        ssm = conflicts[(f"f{i}", f"l{i}")]
        pairs = []
        for t, s, xy in zip(ssm["time"], ssm["TTC"], ssm["ego_xy"]):
            # SSM labels a sample with the time at the start of the step that produced it; libsumo's getTime()
            # after simulationStep() is the time at its end: the same state is ours at t + STEP (positions agree)
            mine = ours[f"f{i}"].get(round(t + STEP, 2))
            if mine is None or math.isnan(s) or not math.isfinite(mine[0]):
                continue
            assert mine[1] == pytest.approx(xy, abs=0.01), "SSM and libsumo samples are not aligned"
            pairs.append((mine[0], s))
        assert len(pairs) >= 10, f"too few common TTC samples for case {i}: {len(pairs)}"
        worst = max(abs(a - b) for a, b in pairs)
        assert worst <= 0.1, f"case {i} (v_f={v_f}, v_l={v_l}, gap={gap}): max |TTC - SSM| = {worst:.3f} s"
        # the encounter starts at the scripted closed form gap / closing speed
        assert pairs[0][0] == pytest.approx((gap - (v_f - v_l) * STEP) / (v_f - v_l), abs=0.15)


def _margin_series(track, other):
    """Signed distance (m) of a recorded box beyond the other's path strip; <= 0 while it occupies the strip."""
    (x0, y0), (x1, y1) = other["xy"][0], other["xy"][-1]
    hs = math.atan2(y1 - y0, x1 - x0)
    nx, ny = -math.sin(hs), math.cos(hs)
    out = []
    for (x, y), h, length, width in zip(track["xy"], track["h"], track["l"], track["w"]):
        dist = (x - x0) * nx + (y - y0) * ny
        half = 0.5 * length * abs(math.cos(h) * nx + math.sin(h) * ny) + 0.5 * width * abs(
            -math.sin(h) * nx + math.cos(h) * ny) + 0.5 * other["w"][0]
        out.append(abs(dist) - half)
    return out


def _crossing_times(ts, margin):
    """Interpolated entry and exit times of a margin series (linear in t at constant velocity)."""
    inside = [m <= 0 for m in margin]
    k_in = inside.index(True)
    k_out = len(inside) - 1 - inside[::-1].index(True)
    t_in = ts[k_in - 1] + (ts[k_in] - ts[k_in - 1]) * margin[k_in - 1] / (margin[k_in - 1] - margin[k_in])
    t_out = ts[k_out] + (ts[k_out + 1] - ts[k_out]) * margin[k_out] / (margin[k_out] - margin[k_out + 1])
    return t_in, t_out


# (speed of the west-east car, speed of the south-north car, intended PET offset of the second car; < 0: B first)
CROSSING = [(10.0, 10.0, 0.5), (10.0, 8.0, 1.0), (12.0, 10.0, 2.0), (8.0, 12.0, -1.5), (10.0, 10.0, 3.0)]


def test_crossing_pet_matches_ssm_at_several_offsets(tmp_path, sumo_sim):
    net = _netconvert(
        tmp_path,
        '<node id="W" x="-300" y="0"/><node id="C" x="0" y="0" type="priority"/><node id="E" x="300" y="0"/>'
        '<node id="S" x="0" y="-300"/><node id="N" x="0" y="300"/>',
        '<edge id="WC" from="W" to="C" numLanes="1" speed="30" priority="2"/>'
        '<edge id="CE" from="C" to="E" numLanes="1" speed="30" priority="2"/>'
        '<edge id="SC" from="S" to="C" numLanes="1" speed="30" priority="1"/>'
        '<edge id="CN" from="C" to="N" numLanes="1" speed="30" priority="1"/>',
    )
    ssm_file = sumo_sim(net)
    libsumo.route.add("we", ["WC", "CE"])
    libsumo.route.add("sn", ["SC", "CN"])
    # lane centres: WC runs along y = -1.6 to x = -4.0 (junction edge), SC along x = 1.6 to y = -7.2
    _, ay = libsumo.lane.getShape("WC_0")[-1]  # the west-east lane centre line y
    bx, _ = libsumo.lane.getShape("SC_0")[-1]  # the south-north lane centre line x
    start_a = 100.0  # lane position of car A's front at insertion
    results = []
    for i, (va, vb, offset) in enumerate(CROSSING):
        a, b = f"a{i}", f"b{i}"
        # A's front at insertion: x = -300 + start_a; it clears B's strip when its front is at bx + w/2 + L
        t_a_out = (bx + VWID / 2 + VLEN - (-300.0 + start_a)) / va
        # B enters A's strip when its front reaches ay - w/2: choose B's start so that this is t_a_out + offset
        # (for offset < 0 B goes first: B clears A's strip at t_b_out, A enters at t_b_out - offset)
        if offset >= 0:
            y_b0 = (ay - VWID / 2) - vb * (t_a_out + offset)
        else:
            t_a_in = (bx - VWID / 2 - (-300.0 + start_a)) / va
            y_b0 = (ay + VWID / 2 + VLEN) - vb * (t_a_in + offset)
        _add(a, "we", start_a, va)
        _add(b, "sn", y_b0 + 300.0, vb)
        libsumo.simulationStep()
        assert {a, b} <= set(libsumo.vehicle.getIDList()), "insertion failed"
        _drive_at(a, va), _drive_at(b, vb)
        track = {v: {"t": [], "xy": [], "h": [], "l": [], "w": []} for v in (a, b)}
        predicted = None
        for _ in range(600):
            libsumo.simulationStep()
            rows = [_kin_row(a), _kin_row(b)]
            for v, row in zip((a, b), rows):
                track[v]["t"].append(libsumo.simulation.getTime())
                track[v]["xy"].append((row[Kin.X], row[Kin.Y]))
                for key, col in (("h", Kin.HEADING), ("l", Kin.LENGTH), ("w", Kin.WIDTH)):
                    track[v][key].append(row[col])
            if predicted is None:  # predicted once, from the first state, seconds before either car arrives
                r1, r2 = (torch.tensor(r, dtype=torch.float64) for r in rows)
                cols = (Kin.X, Kin.Y, Kin.HEADING, Kin.SPEED, Kin.LENGTH, Kin.WIDTH)
                predicted = swept_box_pet(*(r1[c] for c in cols), *(r2[c] for c in cols), crossing_only=True).item()
            if libsumo.vehicle.getPosition(a)[0] > 40 and libsumo.vehicle.getPosition(b)[1] > 40:
                break
        libsumo.vehicle.remove(a), libsumo.vehicle.remove(b)
        for _ in range(30):
            libsumo.simulationStep()
        ts = track[a]["t"]
        a_in, a_out = _crossing_times(ts, _margin_series(track[a], track[b]))
        b_in, b_out = _crossing_times(ts, _margin_series(track[b], track[a]))
        observed = b_in - a_out if a_out <= b_in else a_in - b_out
        results.append((i, observed, predicted))
    libsumo.close()

    conflicts = _ssm_conflicts(ssm_file)
    ssm_pets = []
    for i, observed, predicted in results:
        ssm = conflicts.get((f"a{i}", f"b{i}")) or conflicts[(f"b{i}", f"a{i}")]
        assert ssm["PET"] is not None, f"SSM reported no PET for crossing case {i}"
        ssm_pets.append(ssm["PET"])
        assert observed == pytest.approx(ssm["PET"], abs=0.15), f"case {i}: observed PET {observed:.3f} vs SSM"
        assert predicted == pytest.approx(ssm["PET"], abs=0.15), f"case {i}: predicted PET {predicted:.3f} vs SSM"
    # the scripted offsets really span several PET values
    assert max(ssm_pets) - min(ssm_pets) > 2.0
