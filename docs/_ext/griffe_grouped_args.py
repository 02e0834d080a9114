"""A griffe extension for the docs site: the kit's docstrings document several parameters in one ``Args`` item.

``kinematics_key, node_mask_key: TensorDict keys.`` (and patterns such as ``*_key: ...``) is how the package groups
parameters that share one description; Google style has one name per item. Before griffe parses a docstring, this
rewrites every grouped item of an ``Args`` / ``Keyword Args`` / ``Parameters`` section into one item per name with
the shared description, and a pattern with ``*`` into the signature's matching parameters. Each name is then checked
against the signature as usual, so a renamed argument still fails ``mkdocs build --strict``.

It also shows the Sphinx roles some docstrings use (``:class:`~drs_torchrl.contract.Keys```) as code spans
(``Keys``) instead of literal role markup.
"""

from __future__ import annotations

import fnmatch
import re

import griffe

_SECTIONS = re.compile(r"^(Args|Arguments|Parameters|Params|Keyword Args|Keyword Arguments|Other Parameters):\s*$")
_NAME = re.compile(r"^\*{0,2}[A-Za-z_*][\w*]*$")
_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|mod|data|obj|exc|const):`(~?)([^`]+)`")


def roles_to_code(text: str) -> str:
    """Sphinx cross-reference roles as Markdown code spans (``~`` keeps the last name only).

    Examples:
        >>> roles_to_code("a :class:`~drs_torchrl.contract.Keys` and :func:`make_env`")
        'a `Keys` and `make_env`'
    """
    return _ROLE.sub(lambda m: f"`{m.group(2).rsplit('.', 1)[-1] if m.group(1) else m.group(2).lstrip('.')}`", text)


def _names(head: str) -> list[str] | None:
    """The names of an item's head ``a, b, c`` if it is a group (or a pattern), else ``None``."""
    parts = [p.strip() for p in head.split(",")]
    if not all(_NAME.match(p) for p in parts):
        return None
    if len(parts) > 1 or "*" in parts[0]:
        return parts
    return None


def _expand(name: str, params: list[str]) -> list[str]:
    if "*" in name and name not in params and name.lstrip("*") not in params:
        hits = [p for p in params if fnmatch.fnmatchcase(p, name)]
        return hits or [name]
    return [name]


def rewrite(text: str, params: list[str]) -> str:
    """``text`` with every grouped parameter item split into one item per name.

    Examples:
        >>> print(rewrite("Args:\\n    a, b: shared.\\n        more.\\n    c_key: one.", ["a", "b", "c_key"]))
        Args:
            a: shared.
                more.
            b: shared.
                more.
            c_key: one.
    """
    lines = text.split("\n")
    out: list[str] = []
    i, in_section, indent = 0, False, None
    while i < len(lines):
        line = lines[i]
        if line and not line[0].isspace():
            in_section, indent = bool(_SECTIONS.match(line)), None
            out.append(line)
            i += 1
            continue
        if not in_section or not line.strip():
            out.append(line)
            i += 1
            continue
        ind = len(line) - len(line.lstrip())
        if indent is None:
            indent = ind
        if ind != indent:  # a continuation line of an item already written
            out.append(line)
            i += 1
            continue
        head_line, j = line.strip(), i + 1
        while ":" not in head_line and head_line.endswith(",") and j < len(lines):  # names over several lines
            head_line += " " + lines[j].strip()
            j += 1
        head, sep, desc = head_line.partition(":")
        names = _names(head) if sep else None
        if names is None:
            out.append(line)
            i += 1
            continue
        k = j
        while k < len(lines) and (not lines[k].strip() or len(lines[k]) - len(lines[k].lstrip()) > indent):
            k += 1
        cont = lines[j:k]
        while cont and not cont[-1].strip():
            cont.pop()
        for raw in names:
            for name in _expand(raw, params):
                out.append(f"{' ' * indent}{name}:{desc}")
                out.extend(cont)
        out.extend(lines[j + len(cont):k])
        i = k
    return "\n".join(out)


def _params(obj: griffe.Object) -> list[str]:
    try:
        return [p.name for p in obj.parameters]  # functions; classes: their __init__
    except Exception:  # noqa: BLE001 - objects without a signature
        return []


class GroupedArgs(griffe.Extension):
    """Split grouped ``Args`` items before the docstrings are parsed (see the module docstring)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        seen: set[int] = set()
        stack: list[griffe.Object] = [pkg]
        while stack:
            obj = stack.pop()
            if id(obj) in seen:
                continue
            seen.add(id(obj))
            if obj.docstring is not None and ":" in obj.docstring.value:
                new = roles_to_code(rewrite(obj.docstring.value, _params(obj)))
                if new != obj.docstring.value:
                    obj.docstring.value = new
                    obj.docstring.__dict__.pop("parsed", None)
            stack.extend(m for m in obj.members.values() if not m.is_alias)
