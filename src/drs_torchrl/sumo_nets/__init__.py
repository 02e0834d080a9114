"""SUMO networks of the four MASCS scenarios: what the simulation loads, shipped as package data.

The package holds what runtime needs: each scenario folder ``<name>/`` has the built ``<name>.net.xml`` and the
routes ``<name>.add.xml``, and ``vtypes.add.xml`` holds the vehicle and pedestrian types shared by all. The
plain-XML sources the nets are built from (``<name>.nod.xml``, ``.edg.xml``, ``.con.xml``) are not package data:
they live in the repository's top-level ``sumo_nets/`` (:data:`SOURCES_DIR`, ``None`` in an install without the
source tree, e.g. from a wheel), next to a README on how they are built.
``python -m drs_torchrl.sumo_nets.build`` regenerates every net from them with the netconvert of the
``eclipse-sumo`` package.

Examples:
    >>> from drs_torchrl.sumo_nets import net_path
    >>> net_path("ij").name, net_path("ij").is_file()
    ('ij.net.xml', True)
"""

import pathlib

__all__ = ["NETS_DIR", "SOURCES_DIR", "net_path", "find_sources_dir"]

#: the folder of the built scenario nets and their additionals (inside the installed package)
NETS_DIR = pathlib.Path(__file__).resolve().parent


def find_sources_dir() -> pathlib.Path | None:
    """The repository's top-level ``sumo_nets/`` (the nets' plain-XML sources), or ``None`` without a source tree.

    The package sits at ``<repo>/src/drs_torchrl/sumo_nets`` in a checkout (and in an editable install); the
    sources are at ``<repo>/sumo_nets``. An install from a wheel or a non-editable ``pip install .`` has no
    source tree: the built nets are all it needs to run.

    Examples:
        >>> d = find_sources_dir()
        >>> d is None or (d / "lveb" / "lveb.nod.xml").is_file()
        True
    """
    root = NETS_DIR.parents[2]
    d = root / "sumo_nets"
    if (root / "pyproject.toml").is_file() and d.is_dir():
        return d
    return None


#: the repository's top-level ``sumo_nets/`` with the plain-XML net sources; ``None`` without a source tree
SOURCES_DIR: pathlib.Path | None = find_sources_dir()


def net_path(scenario: str) -> pathlib.Path:
    """Path of the built ``.net.xml`` of ``scenario``."""
    return NETS_DIR / scenario / f"{scenario}.net.xml"
