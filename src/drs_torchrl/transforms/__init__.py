"""TensorDict-native TorchRL transforms of DRS-RL: the dynamic conflict zone risk and the alpha schedule.

Examples:
    >>> from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator
    >>> transforms = (DCZRiskAnnotator(), AlphaScheduler(alpha0=0.8, tau_risk=0.5))
"""

from drs_torchrl.transforms._dcz_terms import TERM_ARGUMENTS, PETTerm, TTCTerm
from drs_torchrl.transforms.alpha import AlphaScheduler
from drs_torchrl.transforms.dcz import (
    EVENT_FEATURES,
    DCZRiskAnnotator,
    HazardEvent,
    LowTTCActionMask,
    default_hazard_events,
    forbidden_under_low_ttc,
    mask_low_ttc,
)

__all__ = ["AlphaScheduler", "DCZRiskAnnotator", "EVENT_FEATURES", "HazardEvent", "LowTTCActionMask", "PETTerm",
           "TERM_ARGUMENTS", "TTCTerm", "default_hazard_events", "forbidden_under_low_ttc", "mask_low_ttc"]
