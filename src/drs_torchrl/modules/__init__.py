"""Policy and value modules: dense GCN encoder, task/safety actors and critics, hybrid distribution, actor factory."""

from drs_torchrl.modules.gcn import GraphEncoder, normalized_adjacency

__all__ = ["GraphEncoder", "normalized_adjacency"]
