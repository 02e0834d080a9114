"""SUMO networks of the four MASCS scenarios, shipped as package data.

Each scenario folder ``<name>/`` holds the plain-XML sources (``.nod.xml``, ``.edg.xml``, ``.con.xml``), the routes
(``.add.xml``) and the built ``.net.xml``; ``vtypes.add.xml`` holds the vehicle and pedestrian types shared by all.
``python -m drs_torchrl.sumo_nets.build`` regenerates every net with the netconvert of the ``eclipse-sumo`` package.

Examples:
    >>> from drs_torchrl.sumo_nets import net_path
    >>> net_path("ij").name, net_path("ij").is_file()
    ('ij.net.xml', True)
"""

import pathlib

__all__ = ["NETS_DIR", "net_path"]

#: the folder of the scenario nets (inside the installed package)
NETS_DIR = pathlib.Path(__file__).resolve().parent


def net_path(scenario: str) -> pathlib.Path:
    """Path of the built ``.net.xml`` of ``scenario``."""
    return NETS_DIR / scenario / f"{scenario}.net.xml"
