"""Rebuild every scenario network from its plain-XML sources with SUMO's own netconvert.

Run ``python -m drs_torchrl.sumo_nets.build`` (optionally with scenario names, and ``--sources DIR``) from a
checkout of the repository. The sources of a scenario are ``<name>.nod.xml``, ``<name>.edg.xml`` (and optionally
``<name>.con.xml``) in its ``net_sources`` folder; for the four shipped scenarios that is ``<name>/`` in the
repository's top-level ``sumo_nets/`` (:data:`~drs_torchrl.sumo_nets.SOURCES_DIR`), and the output is the built
``<name>.net.xml`` inside the package (:data:`~drs_torchrl.sumo_nets.NETS_DIR`), which is what the simulation
loads. Where the sources are, where the net goes and the extra netconvert options come from the scenario's
:class:`~drs_torchrl.envs.scenarios.ScenarioSpec` (``net_sources``, ``net_file``, ``netconvert_options``), so any
registered scenario can be built; ``sources=`` / ``--sources DIR`` reads ``DIR/<name>/`` instead (a folder laid
out like the top-level ``sumo_nets/``). The netconvert binary is the one shipped with the ``eclipse-sumo`` pip
package (``sumo.SUMO_HOME/bin``), so the output does not depend on a system SUMO. Output is deterministic apart
from netconvert's header comment.

An install without the source tree (a wheel, a non-editable ``pip install .``) runs every scenario from the
shipped nets but cannot rebuild them: :func:`netconvert_command` then raises ``FileNotFoundError`` naming the fix.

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
from drs_torchrl.sumo_nets import NETS_DIR, SOURCES_DIR, net_path

__all__ = ["NETS_DIR", "SOURCES_DIR", "SCENARIO_NETS", "sources_of", "netconvert_binary", "netconvert_command", "build_net", "net_path", "main"]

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


def sources_of(scenario: str, sources: str | pathlib.Path | None = None) -> pathlib.Path:
    """The folder with ``scenario``'s plain-XML net sources: ``sources/<scenario>`` if ``sources`` is given, else
    the spec's ``net_sources``.

    Raises:
        ValueError: ``scenario`` is not registered.
        FileNotFoundError: there are no sources (a shipped scenario in an install without the repository's
            top-level ``sumo_nets/``, or a spec without ``net_sources``), or the folder has no ``<scenario>.nod.xml``.
    """
    if scenario not in scenario_names():
        raise ValueError(f"unknown scenario {scenario!r}; expected one of {sorted(scenario_names())}")
    d = pathlib.Path(sources) / scenario if sources is not None else get_scenario(scenario).net_sources
    if d is None:
        if get_scenario(scenario).net_file.parent.parent == NETS_DIR:  # a net the package ships
            raise FileNotFoundError(
                f"the plain-XML sources of {scenario!r} are not part of the installed package (it ships only the "
                "built nets, which is all it needs to run): they live in the repository's top-level sumo_nets/. "
                "Rebuild from a checkout (git clone the repository, pip install -e . and run "
                "`python -m drs_torchrl.sumo_nets.build`), or pass `--sources <checkout>/sumo_nets` "
                "(sources=... in Python)")
        raise FileNotFoundError(f"scenario {scenario!r} has no net sources (ScenarioSpec.net_sources); "
                                "pass sources=... / --sources DIR")
    if not (d / f"{scenario}.nod.xml").is_file():
        raise FileNotFoundError(f"no {scenario}.nod.xml in {d} (the net sources of {scenario!r})")
    return d


def netconvert_command(scenario: str, output: pathlib.Path | None = None,
                       sources: str | pathlib.Path | None = None) -> list[str]:
    """The full netconvert command line that builds ``scenario``'s net (to ``output``, default its net path) from
    its sources (:func:`sources_of`).

    Examples:
        >>> from drs_torchrl.sumo_nets import SOURCES_DIR
        >>> cmd = netconvert_command("lveb") if SOURCES_DIR is not None else None
        >>> cmd is None or (cmd[cmd.index("--node-files") + 1].endswith("lveb.nod.xml") and cmd[-1] == str(net_path("lveb")))
        True
    """
    d = sources_of(scenario, sources)
    spec = get_scenario(scenario)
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


def build_net(scenario: str, output: pathlib.Path | None = None,
              sources: str | pathlib.Path | None = None) -> pathlib.Path:
    """Run netconvert for ``scenario``; returns the written net file.

    Raises:
        RuntimeError: netconvert failed.
        FileNotFoundError: no sources (see :func:`sources_of`).
    """
    cmd = netconvert_command(scenario, output, sources)
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"netconvert failed for {scenario!r} (rc={res.returncode}):\n{res.stderr}")
    return pathlib.Path(cmd[-1])


def main(argv: list[str] | None = None) -> int:
    """The command line: ``python -m drs_torchrl.sumo_nets.build [SCENARIO ...] [--sources DIR]``."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("scenarios", nargs="*", default=sorted(SCENARIO_NETS), help="scenarios to rebuild (default all)")
    p.add_argument("--sources", type=pathlib.Path, default=None,
                   help="folder laid out like the repository's top-level sumo_nets/ (DIR/<name>/<name>.nod.xml ...); "
                        "default: each scenario's net_sources")
    args = p.parse_args(argv)
    for s in args.scenarios:
        try:
            print(f"built {build_net(s, sources=args.sources)}")
        except FileNotFoundError as e:
            p.exit(2, f"error: {e}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
