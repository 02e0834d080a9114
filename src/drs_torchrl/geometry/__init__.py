"""Geometry shared by the environment and the risk transform: oriented boxes, TTC, PET (torch, vectorised).

This is the lowest room of the package: it imports nothing from drs_torchrl but ``contract``.
"""

from drs_torchrl.geometry.surrogate import swept_box_ttc, ttc_from_kinematics
from drs_torchrl.geometry.surrogate import pet_from_kinematics, strip_occupancy, swept_box_pet
from drs_torchrl.geometry.surrogate import swept_box_ttc_pet, ttc_pet_from_kinematics

__all__ = ["swept_box_ttc", "ttc_from_kinematics"]
__all__ += ["strip_occupancy", "swept_box_pet", "pet_from_kinematics", "swept_box_ttc_pet", "ttc_pet_from_kinematics"]

from drs_torchrl.geometry.boxes import box_corners, boxes_overlap, points_in_boxes, segments_hit_boxes  # noqa: E402

__all__ += ["box_corners", "boxes_overlap", "points_in_boxes", "segments_hit_boxes"]
