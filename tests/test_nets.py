"""The committed SUMO nets are exactly what `python -m drs_torchrl.sumo_nets.build` produces from the plain XML."""

import re

import pytest

from drs_torchrl.sumo_nets.build import NETS_DIR, SCENARIO_NETS, build_net, net_path

_HEADER = re.compile(r"<!--.*?-->", re.S)


def _body(text: str) -> str:
    # netconvert writes a header comment (version, date, the options incl. file paths): ignore comments
    return _HEADER.sub("", text).strip()


@pytest.mark.parametrize("scenario", sorted(SCENARIO_NETS))
def test_net_rebuilds_identically(scenario, tmp_path):
    out = build_net(scenario, tmp_path / f"{scenario}.net.xml")
    committed = net_path(scenario).read_text()
    rebuilt = out.read_text()
    assert "<net " in committed and len(_body(committed)) > 500
    assert _body(rebuilt) == _body(committed)


def test_nets_and_additionals_live_in_the_package():
    for s in SCENARIO_NETS:
        for suffix in (".nod.xml", ".edg.xml", ".con.xml", ".add.xml", ".net.xml"):
            assert (NETS_DIR / s / f"{s}{suffix}").is_file()
    assert (NETS_DIR / "vtypes.add.xml").is_file()


def test_unknown_scenario_net():
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        build_net("nope")
