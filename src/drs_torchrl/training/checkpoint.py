"""Checkpoints: everything a training run needs to continue exactly where it stopped.

A checkpoint is one ``torch.save`` file holding plain containers and tensors only, so it loads with
``torch.load(weights_only=True)`` (no arbitrary code runs when a file is opened):

* ``algorithm``, ``iteration``, ``frames`` and the run ``config`` (a plain dict, e.g. from Hydra);
* ``state``: the ``state_dict()`` of every named component (models, optimisers, the loss module, the sampler,
  anything with ``state_dict``/``load_state_dict``); numpy arrays inside are stored as tensors and restored;
* ``rng``: the global random states of torch, numpy and Python's ``random``;
* ``extra``: free-form plain data (e.g. the logger's history position).

Saving is atomic (write to a temporary file, then rename), so an interrupted save never leaves a half-written
checkpoint under the final name. Loading refuses, with a :class:`CheckpointError` naming the file and the fix,
a file that is not a readable checkpoint, a checkpoint of another algorithm, and a component whose shapes differ.
"""

from __future__ import annotations

import os
import random
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["CHECKPOINT_FORMAT", "CheckpointError", "save_checkpoint", "load_checkpoint", "rng_state", "set_rng_state"]

CHECKPOINT_FORMAT = "drs_torchrl.checkpoint/1"
_ND = "__ndarray__"
#: Components (besides ``model.*``) checked for NaN/inf before saving.
_WEIGHT_COMPONENTS = ("optim", "loss")


class CheckpointError(RuntimeError):
    """A checkpoint cannot be used: unreadable, of another algorithm, or not matching the models."""


def _to_plain(obj: Any) -> Any:
    """Converts ``obj`` to containers that ``torch.load(weights_only=True)`` accepts."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu().clone()
    if isinstance(obj, np.ndarray):
        return {_ND: torch.from_numpy(np.ascontiguousarray(obj).copy()), "dtype": str(obj.dtype)}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Mapping):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return tuple(_to_plain(v) for v in obj)
    if isinstance(obj, list):
        return [_to_plain(v) for v in obj]
    if obj is None or isinstance(obj, (bool, int, float, str, torch.dtype, torch.Size)):
        return obj
    try:  # OmegaConf containers and other config objects
        from omegaconf import OmegaConf

        if OmegaConf.is_config(obj):
            return OmegaConf.to_container(obj, resolve=True)
    except ImportError:  # pragma: no cover - omegaconf is a dependency
        pass
    raise TypeError(
        f"save_checkpoint: cannot store a {type(obj).__name__} ({obj!r:.80}); store tensors, numbers, strings and "
        "containers of them (pass its state_dict(), or convert it in 'extra')."
    )


def _from_plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        if _ND in obj:
            return obj[_ND].numpy().astype(obj["dtype"], copy=True)
        return {k: _from_plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return tuple(_from_plain(v) for v in obj)
    if isinstance(obj, list):
        return [_from_plain(v) for v in obj]
    return obj


def rng_state() -> dict[str, Any]:
    """The global random states of torch, numpy and Python (plain containers)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached": float(cached)},
        "python": _to_plain(random.getstate()),
    }


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restores the states returned by :func:`rng_state`."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))


def save_checkpoint(
    path: str | os.PathLike,
    *,
    algorithm: str,
    iteration: int,
    frames: int,
    components: Mapping[str, Any],
    config: Any = None,
    extra: Mapping[str, Any] | None = None,
    allow_nonfinite: bool = False,
) -> Path:
    """Writes a checkpoint atomically and returns its path.

    A state holding NaN/inf in a floating tensor of the weights (``model.*``, ``loss``) or the optimiser (``optim``)
    is refused with a
    :class:`CheckpointError` naming the tensors, so every checkpoint of a run is a usable restart point; a failed
    write (e.g. a full disk) raises a :class:`CheckpointError` saying so and leaves no partial file.

    Args:
        path: the file to write (parent folders are created).
        algorithm: the recipe's algorithm name (``"drs_ppo"``, ``"cppo"``, ...); checked on load.
        iteration: the number of completed training iterations.
        frames: the number of environment frames collected so far.
        components: ``{name: obj}`` with ``obj.state_dict()`` (modules, optimisers, loss, sampler, ...) or an
            already plain state.
        config: the run configuration (dict or OmegaConf).
        extra: other plain data to keep.
        allow_nonfinite: store non-finite tensors anyway (for post-mortems).

    Raises:
        CheckpointError: non-finite tensors in the state, or the file could not be written.

    Examples:
        >>> import tempfile, os, torch
        >>> from drs_torchrl.training import save_checkpoint, load_checkpoint
        >>> net = torch.nn.Linear(2, 2)
        >>> p = save_checkpoint(os.path.join(tempfile.mkdtemp(), "c.pt"), algorithm="cppo", iteration=3, frames=300,
        ...                     components={"net": net})
        >>> twin = torch.nn.Linear(2, 2)
        >>> ckpt = load_checkpoint(p, algorithm="cppo", components={"net": twin})
        >>> ckpt["iteration"], bool(torch.equal(twin.weight, net.weight))
        (3, True)
    """
    state = {}
    for name, obj in components.items():
        state[name] = _to_plain(obj.state_dict() if hasattr(obj, "state_dict") else obj)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "algorithm": str(algorithm),
        "iteration": int(iteration),
        "frames": int(frames),
        "config": _to_plain(config) if config is not None else None,
        "state": state,
        "rng": rng_state(),
        "extra": _to_plain(dict(extra or {})),
    }
    path = Path(path)
    if not allow_nonfinite:
        from drs_torchrl.training.guard import nonfinite_tensors

        # weights and optimiser moments only: data (replay contents) legitimately holds inf (TTC/PET of no conflict)
        bad = nonfinite_tensors({k: v for k, v in state.items() if k.startswith("model.") or k in _WEIGHT_COMPONENTS})
        if bad:
            raise CheckpointError(
                f"Refusing to write checkpoint {str(path)!r}: {len(bad)} tensor(s) hold NaN/inf ({', '.join(bad[:5])}"
                f"{', ...' if len(bad) > 5 else ''}). Training diverged; resume from an earlier checkpoint with a lower "
                "optim.lr (or pass allow_nonfinite=True to save_checkpoint for a post-mortem)."
            )
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        try:
            torch.save(payload, tmp)
            os.replace(tmp, path)
        except (OSError, RuntimeError) as exc:
            raise _write_error(path, exc) from exc
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _write_error(path: Path, exc: BaseException) -> CheckpointError:
    """A :class:`CheckpointError` for a failed write, saying when the disk is (nearly) full."""
    import errno
    import shutil

    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        free = -1
    text = str(exc)
    full = (getattr(exc, "errno", None) == errno.ENOSPC or "No space left" in text or "unexpected pos" in text
            or 0 <= free < 64 * 2**20)
    where = f"{free / 2**20:.1f} MiB free on {str(path.parent)!r}" if free >= 0 else f"folder {str(path.parent)!r}"
    cause = "the disk is full" if full else "the file could not be written"
    return CheckpointError(
        f"Could not write checkpoint {str(path)!r}: {cause} ({where}; {type(exc).__name__}: {text[:200]}). No partial "
        "file was left; free disk space (or move the run folder with hydra.run.dir=...) and resume from the previous "
        "checkpoint of the run."
    )


def load_checkpoint(
    path: str | os.PathLike,
    *,
    algorithm: str | None = None,
    components: Mapping[str, Any] | None = None,
    restore_rng: bool = False,
) -> dict[str, Any]:
    """Reads a checkpoint (``weights_only=True``), checks it and loads it into ``components``.

    Args:
        path: the checkpoint file.
        algorithm: the expected algorithm; a checkpoint of another algorithm is refused.
        components: ``{name: obj}`` to restore with ``obj.load_state_dict(state[name])``; each name must be in
            the checkpoint.
        restore_rng: also restore the global torch/numpy/Python random states (for an exact resume).

    Returns:
        The checkpoint as a dict (``algorithm``, ``iteration``, ``frames``, ``config``, ``state``, ``rng``,
        ``extra``), numpy arrays restored.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: a folder, an unreadable or damaged file, another format version, another algorithm, a
            missing component, mismatched shapes, or NaN/inf in the weights to load.
    """
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"Checkpoint {str(path)!r} is a folder; pass the path of a ckpt_*.pt file in it "
                              f"(e.g. {str(path / 'checkpoints' / 'last.pt')!r}).")
    if not path.is_file():
        raise FileNotFoundError(f"Checkpoint {str(path)!r} does not exist; pass the path of a ckpt_*.pt file written by a recipe.")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
        raise CheckpointError(
            f"Checkpoint {str(path)!r} is not a readable drs_torchrl checkpoint ({type(exc).__name__}: {exc}). "
            "It is truncated, corrupt or not a checkpoint; resume from another ckpt_*.pt of the run (or start "
            "without resume=)."
        ) from exc
    fmt = raw.get("format") if isinstance(raw, dict) else None
    if isinstance(fmt, str) and fmt.startswith("drs_torchrl.checkpoint/") and fmt != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"Checkpoint {str(path)!r} has format {fmt!r}, written by another version of drs_torchrl; this version "
            f"reads {CHECKPOINT_FORMAT!r}. Resume it with the version that wrote it, or start a new run without resume=."
        )
    if fmt != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"Checkpoint {str(path)!r} is not a drs_torchrl checkpoint (no format tag {CHECKPOINT_FORMAT!r}); "
            "pass a file written by a drs_torchrl recipe."
        )
    missing = [k for k in ("algorithm", "iteration", "frames", "state", "rng") if k not in raw]
    if missing or not isinstance(raw.get("state"), Mapping):
        raise CheckpointError(
            f"Checkpoint {str(path)!r} has the format tag but lacks {missing or ['a state mapping']}: it is damaged "
            "or was not written by save_checkpoint; resume from another ckpt_*.pt of the run."
        )
    if algorithm is not None and raw["algorithm"] != algorithm:
        raise CheckpointError(
            f"Checkpoint {str(path)!r} was written by algorithm {raw['algorithm']!r}, not {algorithm!r}: resume it with "
            f"the {raw['algorithm']} recipe, or pass a {algorithm} checkpoint."
        )
    ckpt = dict(raw)
    ckpt["state"] = {k: _from_plain(v) for k, v in raw["state"].items()}
    ckpt["extra"] = _from_plain(raw.get("extra", {}))
    if components:
        from drs_torchrl.training.guard import nonfinite_tensors

        # the weights about to be loaded (a post-mortem save with allow_nonfinite=True may hold NaN/inf)
        bad = nonfinite_tensors({k: v for k, v in ckpt["state"].items() if k in components
                                 and (k.startswith("model.") or k in _WEIGHT_COMPONENTS)})
        if bad:
            raise CheckpointError(
                f"Checkpoint {str(path)!r} holds NaN/inf in {len(bad)} tensor(s) ({', '.join(bad[:5])}"
                f"{', ...' if len(bad) > 5 else ''}): resuming it would train from diverged weights. Resume from an "
                "earlier checkpoint of the run (every regular one is finite), with a lower optim.lr."
            )
    for name, obj in (components or {}).items():
        if name not in ckpt["state"]:
            raise CheckpointError(
                f"Checkpoint {str(path)!r} has no component {name!r} (it holds {sorted(ckpt['state'])}); it was written by "
                "another version of the recipe: start a new run without resume=."
            )
        try:
            obj.load_state_dict(ckpt["state"][name])
        except (RuntimeError, ValueError, KeyError) as exc:
            raise CheckpointError(
                f"Checkpoint {str(path)!r}: component {name!r} does not match this run ({exc}). The model sizes of the "
                "run's config must equal those the checkpoint was trained with (its config is stored in the file: "
                "load_checkpoint(path)['config']); use the same config, or start without resume=."
            ) from exc
    if restore_rng:
        set_rng_state(ckpt["rng"])
    return ckpt
