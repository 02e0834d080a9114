"""drs_torchrl: TorchRL components for Dynamic Residual Safe RL in multi-agent safety-critical SUMO traffic.

Rooms (data flows top to bottom; a lower room never imports a higher one):
``geometry`` (oriented boxes, TTC, PET) -> ``envs`` -> ``transforms`` -> ``modules`` -> ``objectives`` / ``data``
-> ``evaluation``.
"""

from drs_torchrl.contract import AGENT_GROUP, Keys, Kin, NodeKind

__version__ = "0.1.0"
__all__ = ["AGENT_GROUP", "Keys", "Kin", "NodeKind", "__version__"]
