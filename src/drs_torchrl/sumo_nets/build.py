"""Rebuild every scenario network from its plain-XML sources with SUMO's own netconvert.

Run ``python -m drs_torchrl.sumo_nets.build`` (optionally with scenario names). Each scenario folder holds
``<name>.nod.xml``, ``<name>.edg.xml``, ``<name>.con.xml`` and the built ``<name>.net.xml``; where they are and the
extra netconvert options come from the scenario's :class:`~drs_torchrl.envs.scenarios.ScenarioSpec`
(``net_sources``, ``net_file``, ``netconvert_options``), so any registered scenario can be built; the netconvert binary
is the one shipped with the ``eclipse-sumo`` pip package (``sumo.SUMO_HOME/bin``), so the output does not depend on
a system SUMO. Output is deterministic apart from netconvert's header comment.

Examples:
    >>> from drs_torchrl.sumo_nets.build import NETS_DIR, SCENARIO_NETS, net_path
    >>> sorted(SCENARIO_NETS) == ["ij", "lveb", "opi", "rpc"] and net_path("lveb").name
    'lveb.net.xml'
"""

from __future__ import annotations

import argparse
import pathlib
import subprocess
import sys

from collections.abc import Mapping

from drs_torchrl.envs.scenarios import get_scenario, scenario_names
from drs_torchrl.envs.scenarios.registry import _LiveMapping
from drs_torchrl.sumo_nets import NETS_DIR, net_path

__all__ = ["NETS_DIR", "SCENARIO_NETS", "netconvert_binary", "netconvert_command", "build_net", "net_path", "main"]

# netconvert options common to every net: keep the source coordinates (no shift), no U-turn connections.
_COMMON = ("--offset.disable-normalization", "true", "--no-turnarounds", "true", "--no-internal-links", "false")
#: ``{scenario: its extra netconvert options}`` (walking areas wherever pedestrians use sidewalks and crossings) of
#: every registered scenario, live (a read-only view of the registry)
SCENARIO_NETS: Mapping[str, tuple[str, ...]] = _LiveMapping(lambda s: get_scenario(s).netconvert_options)


def netconvert_binary() -> pathlib.Path:
    """The netconvert executable of the ``eclipse-sumo`` pip package."""
    import sumo

    exe = pathlib.Path(sumo.SUMO_HOME) / "bin" / "netconvert"
    if not exe.exists():
        raise FileNotFoundError(f"netconvert not found at {exe}; install the 'eclipse-sumo' pip package")
    return exe


def netconvert_command(scenario: str, output: pathlib.Path | None = None) -> list[str]:
    """The full netconvert command line that builds ``scenario``'s net (to ``output``, default its net path)."""
    if scenario not in scenario_names():
        raise ValueError(f"unknown scenario {scenario!r}; expected one of {sorted(scenario_names())}")
    spec = get_scenario(scenario)
    if spec.net_sources is None:
        raise ValueError(f"scenario {scenario!r} has no net sources (ScenarioSpec.net_sources)")
    d = spec.net_sources
    con = d / f"{scenario}.con.xml"
    out = output if output is not None else spec.net_file
    return [
        str(netconvert_binary()),
        "--node-files", str(d / f"{scenario}.nod.xml"),
        "--edge-files", str(d / f"{scenario}.edg.xml"),
        *(("--connection-files", str(con)) if con.is_file() else ()),
        *_COMMON,
        *spec.netconvert_options,
        "--output-file", str(out),
    ]


def build_net(scenario: str, output: pathlib.Path | None = None) -> pathlib.Path:
    """Run netconvert for ``scenario``; returns the written net file. Raises ``RuntimeError`` on failure."""
    cmd = netconvert_command(scenario, output)
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"netconvert failed for {scenario!r} (rc={res.returncode}):\n{res.stderr}")
    return pathlib.Path(cmd[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("scenarios", nargs="*", default=sorted(SCENARIO_NETS), help="scenarios to rebuild (default all)")
    args = p.parse_args(argv)
    for s in args.scenarios:
        print(f"built {build_net(s)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
