"""The kit's wording of bad-input errors: a missing key, a wrong shape, a wrong dtype (private).

Every component that reads a TensorDict entry names, in its error, the owner (the class or the method), what the
entry is, the key it read (from its ``in_keys`` / ``tensor_keys``, never a hard-coded one), what it got and what it
expects, and the fix (the transform to put before it, the ``set_keys(...)`` to call, the shape to write). These
helpers build those errors, so all components word them the same way; they only format, the checks themselves stay
with the callers (on ``.shape`` and ``.dtype``: no tensor pass, no host sync).

Examples:
    >>> from drs_torchrl._checks import missing_key, wrong_shape
    >>> print(missing_key("AlphaScheduler", "risk", ("agents", "risk"), "Put DCZRiskAnnotator before it.").args[0])
    AlphaScheduler needs the risk ('agents', 'risk') in the tensordict, which has none. Put DCZRiskAnnotator before it.
    >>> print(wrong_shape("AlphaScheduler", "risk", "risk", (4, 2, 3), "[..., 1]", "Write one risk per agent."))
    AlphaScheduler: the risk 'risk' has shape (4, 2, 3), expected [..., 1]. Write one risk per agent.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

__all__ = ["missing_key", "wrong_shape", "wrong_dtype"]


def missing_key(owner: str, what: str, key: Any, fix: str, *, where: str = "the tensordict",
                keys: Iterable | None = None) -> KeyError:
    """``KeyError: <owner> needs the <what> <key> in <where>, which has none[ (keys: ...)]. <fix>``.

    ``keys`` (optional): the keys the input has, of which the first 8 are listed.
    """
    have = ""
    if keys is not None:
        names = sorted(map(str, keys))
        have = f" (keys: {names[:8]}{'...' if len(names) > 8 else ''})"
    return KeyError(f"{owner} needs the {what} {key!r} in {where}, which has none{have}. {fix}")


def wrong_shape(owner: str, what: str, key: Any, got: Iterable[int], expected: str, fix: str) -> ValueError:
    """``ValueError: <owner>: the <what> <key> has shape <got>, expected <expected>. <fix>``."""
    return ValueError(f"{owner}: the {what} {key!r} has shape {tuple(got)}, expected {expected}. {fix}")


def wrong_dtype(owner: str, what: str, key: Any, got: Any, expected: str, fix: str) -> TypeError:
    """``TypeError: <owner>: the <what> <key> has dtype <got>, expected <expected>. <fix>``."""
    return TypeError(f"{owner}: the {what} {key!r} has dtype {got}, expected {expected}. {fix}")
