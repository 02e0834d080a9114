"""Geometry shared by the environment and the risk transform: oriented boxes, TTC, PET (torch, vectorised).

This is the lowest room of the package: it imports nothing from drs_torchrl but ``contract``.
"""

from drs_torchrl.geometry.surrogate import swept_box_ttc, ttc_from_kinematics

__all__ = ["swept_box_ttc", "ttc_from_kinematics"]
