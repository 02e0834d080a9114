"""Small numeric helpers shared by the env rooms (no SUMO, no torch)."""

from __future__ import annotations

import numpy as np

__all__ = ["clip", "wrap"]


def clip(a, lo, hi):
    """``np.clip`` without its Python-level dispatch (a few microseconds per call on small arrays)."""
    return np.minimum(np.maximum(a, lo), hi)


def wrap(a):
    """Angles wrapped to ``[-pi, pi)``."""
    return (a + np.pi) % (2 * np.pi) - np.pi
