"""tiled_net: k disjoint copies of a scenario net in one SUMO net (real netconvert, real libsumo, sumolib)."""

import numpy as np
import pytest
import sumolib

from drs_torchrl.envs.driver import sumo_args
from drs_torchrl.sumo_nets import net_path
from drs_torchrl.sumo_nets import tiles
from drs_torchrl.sumo_nets.tiles import tiled_net

K = 3


@pytest.fixture(scope="module")
def ij_tiles(tmp_path_factory):
    return tiled_net("ij", K, cache_dir=tmp_path_factory.mktemp("tiles"))


def _read(path):
    return sumolib.net.readNet(str(path), withInternal=True, withPedestrianConnections=True)


def test_every_edge_has_k_prefixed_copies_shifted_by_the_offset(ij_tiles):
    tn = ij_tiles
    base, tiled = _read(net_path("ij")), _read(tn.net_file)
    base_edges = [e.getID() for e in base.getEdges(withInternal=True)]
    assert any(e.startswith(":") for e in base_edges)  # internal lanes, crossings and walking areas are copied too
    expected = sorted(tn.world_id(w, e) for w in range(K) for e in base_edges)
    assert sorted(e.getID() for e in tiled.getEdges(withInternal=True)) == expected
    assert tn.offsets == tuple((0.0, w * tn.spacing) for w in range(K))
    for eid in base_edges:
        ref = [np.array(la.getShape()) for la in tiled.getEdge(tn.world_id(0, eid)).getLanes()]
        # world 0 is the scenario's own net, unchanged
        assert all(np.array_equal(r, np.array(la.getShape())) for r, la in zip(ref, base.getEdge(eid).getLanes()))
        for w in range(1, K):
            lanes = tiled.getEdge(tn.world_id(w, eid)).getLanes()
            assert len(lanes) == len(ref)
            for r, la in zip(ref, lanes):
                np.testing.assert_allclose(np.array(la.getShape()), r + np.array(tn.offsets[w]), atol=1e-6)
    # worlds are at least 1 km apart and every lane of world w lies in world w's box
    assert tn.world_bounds(1)[1] - tn.world_bounds(0)[3] >= 1000.0
    for e in tiled.getEdges(withInternal=True):
        w = int(e.getID().lstrip(":")[1:].split("_")[0])
        for la in e.getLanes():
            assert {tn.world_of(x, y, margin=1e-6) for x, y in la.getShape()} == {w}


def test_tiled_net_loads_in_libsumo_and_routes_work_per_world(ij_tiles):
    import libsumo

    tn = ij_tiles
    assert [p.name for p in tn.additional_files] == ["vtypes.add.xml", "ij.add.xml"]
    libsumo.start(["sumo", *sumo_args(tn.net_file, tn.additional_files, 0.1, 0, "model", False)])
    try:
        edges = set(libsumo.edge.getIDList())
        assert {tn.world_id(w, "WC") for w in range(K)} <= edges
        for w in range(K):
            p = tn.prefix(w)
            assert libsumo.route.getEdges(p + "r_main") == (p + "WC", p + "CE")
            # the AV type (sigma 0) at a set speed: deterministic, so the worlds' cars must move alike
            libsumo.vehicle.add(p + "bv", p + "r_main", typeID="av", depart="now", departLane="1", departPos="50",
                                departSpeed="10")
            libsumo.vehicle.setSpeed(p + "bv", 10.0)
            libsumo.person.add(p + "ped", p + "SC", 139.0, depart=-3, typeID="ped")
            libsumo.person.appendWalkingStage(p + "ped", [p + "SC", p + "CN"], 20.0)
        for _ in range(20):
            libsumo.simulationStep()
        for w in range(K):
            p, dy = tn.prefix(w), tn.offsets[w][1]
            x, y = libsumo.vehicle.getPosition(p + "bv")
            assert libsumo.vehicle.getRoadID(p + "bv").startswith(p) and tn.world_of(x, y) == w
            # every world's car is where world 0's is, shifted by the offset
            x0, y0 = libsumo.vehicle.getPosition(tn.prefix(0) + "bv")
            assert (x, y) == pytest.approx((x0, y0 + dy), abs=1e-6)
            assert tn.world_of(*libsumo.person.getPosition(p + "ped")) == w
    finally:
        libsumo.close()


def test_the_cache_is_reused(tmp_path):
    first = tiled_net("lveb", 2, cache_dir=tmp_path)
    mtime, runs = first.net_file.stat().st_mtime_ns, tiles.netconvert_runs
    assert not first.cached and runs >= 3  # 2 worlds + the merge
    again = tiled_net("lveb", 2, cache_dir=tmp_path)
    assert again.cached and again.net_file == first.net_file
    assert tiles.netconvert_runs == runs and again.net_file.stat().st_mtime_ns == mtime
    # another k or spacing is another entry
    other = tiled_net("lveb", 2, cache_dir=tmp_path, spacing=2000.0)
    assert not other.cached and other.net_file != first.net_file and other.offsets[1] == (0.0, 2000.0)


@pytest.mark.parametrize("k", [0, -2, 1.5, True, "3"])
def test_bad_k_is_refused_naming_it(k, tmp_path):
    with pytest.raises(ValueError, match=r"k must be an integer >= 1.*got " + repr(k).replace(".", r"\.")):
        tiled_net("lveb", k, cache_dir=tmp_path)
    assert not any(tmp_path.iterdir())  # nothing built


def test_missing_net_unknown_scenario_and_small_spacing_are_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.net.xml does not exist"):
        tiled_net(tmp_path / "nope.net.xml", 2, cache_dir=tmp_path)
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        tiled_net("nope", 2, cache_dir=tmp_path)
    with pytest.raises(ValueError, match="spacing=100.0 m leaves"):
        tiled_net("lveb", 2, spacing=100.0, cache_dir=tmp_path)
