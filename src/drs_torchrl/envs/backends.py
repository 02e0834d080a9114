"""SUMO backends: in-process libsumo (default, fast, one live simulation per process) or socket TraCI.

Both expose the same TraCI domain API (``.vehicle``, ``.person``, ``.simulation``, ``.route``, ``simulationStep``,
``load``, ``close``), so the simulation core is written once against :class:`SumoBackend`.

libsumo keeps a single global simulation per process: a second ``libsumo.start`` silently replaces the first. This
module therefore tracks the live libsumo owner and refuses a second one with an error naming the two ways out.

Examples:
    >>> from drs_torchrl.envs.backends import BACKENDS
    >>> BACKENDS
    ('libsumo', 'traci')
"""

from __future__ import annotations

import gc
import itertools
import os
import pathlib
import weakref

__all__ = ["BACKENDS", "SumoBackend", "LibsumoBusyError", "sumo_binary"]

BACKENDS = ("libsumo", "traci")

_libsumo_owner: weakref.ref | None = None
_labels = itertools.count()


class LibsumoBusyError(RuntimeError):
    """Raised when a second live libsumo simulation is requested in one process."""


def sumo_binary(gui: bool = False) -> str:
    """Path of ``sumo`` (or ``sumo-gui``) from the ``eclipse-sumo`` pip package."""
    import sumo

    exe = pathlib.Path(sumo.SUMO_HOME) / "bin" / ("sumo-gui" if gui else "sumo")
    if not exe.exists():
        raise FileNotFoundError(f"{exe.name} not found at {exe}; install the 'eclipse-sumo' pip package")
    return str(exe)


class SumoBackend:
    """One SUMO simulation behind libsumo or a TraCI socket.

    Args:
        kind: ``"libsumo"`` or ``"traci"``.
        gui: open ``sumo-gui`` (TraCI only: libsumo cannot drive the GUI).
        owner: the object that owns the simulation (used in the error message when libsumo is already taken).
    """

    def __init__(self, kind: str = "libsumo", gui: bool = False, owner: object | None = None) -> None:
        if kind not in BACKENDS:
            raise ValueError(f"unknown backend {kind!r}; expected one of {BACKENDS}")
        if gui and kind == "libsumo":
            raise ValueError("gui=True needs backend='traci' (libsumo runs SUMO in-process without a GUI)")
        self.kind, self.gui = kind, gui
        self._owner_desc = str(owner) if owner is not None else "a simulation"
        self._conn = None
        self._label: str | None = None
        if kind == "libsumo":
            import libsumo

            self.error: type[Exception] = libsumo.TraCIException
        else:
            import traci

            self.error = traci.exceptions.TraCIException

    @property
    def live(self) -> bool:
        return self._conn is not None

    @property
    def api(self):
        """The TraCI-like module (libsumo) or connection (traci) of the live simulation."""
        if self._conn is None:
            raise RuntimeError("the SUMO simulation is not running: call reset() first")
        return self._conn

    def start_or_load(self, args: list[str]) -> None:
        """Start SUMO with ``args`` (without the binary) or, when running, reload it with them."""
        global _libsumo_owner
        if self._conn is not None:
            self._conn.load(args)
            return
        if self.kind == "libsumo":
            other = _libsumo_owner() if _libsumo_owner is not None else None
            if other is not None and other is not self and other.live:
                # The owner may be an env nobody references any more that sits in a reference cycle (e.g. a TorchRL
                # TransformedEnv around ours): collect it, which closes its simulation (SumoBackend.__del__), before
                # calling the process busy. Costs one gc.collect() only when libsumo is already taken.
                del other
                gc.collect()
                other = _libsumo_owner() if _libsumo_owner is not None else None
            if other is not None and other is not self and other.live:
                raise LibsumoBusyError(
                    f"a libsumo simulation is already running in this process ({other._owner_desc}); libsumo holds "
                    "one simulation per process. Close it first, run each environment in its own process (e.g. "
                    "torchrl ParallelEnv), or pass backend='traci' to run several simulations in one process."
                )
            import libsumo

            libsumo.start([sumo_binary(False), *args])
            self._conn = libsumo
            _libsumo_owner = weakref.ref(self)
        else:
            import traci

            self._label = f"drs_torchrl_{os.getpid()}_{next(_labels)}"
            traci.start([sumo_binary(self.gui), *args], label=self._label)
            self._conn = traci.getConnection(self._label)

    def close(self) -> None:
        """Close the simulation (idempotent)."""
        global _libsumo_owner
        if self._conn is None:
            return
        try:
            self._conn.close()
        except Exception:  # noqa: BLE001 - closing a dead connection must not raise
            pass
        if self.kind == "libsumo" and _libsumo_owner is not None and _libsumo_owner() is self:
            _libsumo_owner = None
        self._conn = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass
