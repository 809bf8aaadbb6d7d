"""A planner's settings with their defaults and one line of documentation each.

:func:`planner_settings` reads them from the planner itself: the defaults from the ``settings``
dataclass of a planner built with no arguments, the documentation from the ``Attributes`` section
(numpy style) of that dataclass's docstring (of the nested settings' own class for nested
settings). ``aippms methods NAME`` prints them.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from aippms_opt.planners import make_planner
from aippms_opt.settings import is_nested

__all__ = ["SettingInfo", "planner_settings", "attribute_docs"]


@dataclass(frozen=True)
class SettingInfo:
    """One setting of a planner: its name, its default, one line about it."""

    name: str
    default: Any
    doc: str


_ABBREVIATIONS = ("e.g.", "i.e.", "cf.", "vs.", "etc.")


def _first_sentence(text: str) -> str:
    text = " ".join(text.split())
    for match in re.finditer(r"(?<=[a-z0-9)\]'\"`])\.\s", text):
        head = text[: match.start() + 1]
        if not head.endswith(_ABBREVIATIONS):
            return head
    return text


def attribute_docs(cls: type) -> dict[str, str]:
    """``{name: first sentence}`` of the ``Attributes`` section of ``cls.__doc__``.

    Entries are ``name : type`` (or ``name``, or ``a, b, c : types`` for several settings that share
    one description) at the section's indentation, followed by more indented description lines.
    """
    doc = inspect.cleandoc(cls.__doc__ or "")
    lines = doc.splitlines()
    out: dict[str, str] = {}
    try:
        start = next(
            i
            for i, line in enumerate(lines[:-1])
            if line.strip() == "Attributes" and set(lines[i + 1].strip()) == {"-"}
        )
    except StopIteration:
        return out
    names: list[str] = []
    desc: list[str] = []

    def flush() -> None:
        for n in names:
            out[n] = _first_sentence(" ".join(desc))

    for i in range(start + 2, len(lines)):
        line = lines[i]
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        if line and not line[0].isspace() and nxt.strip() and set(nxt.strip()) == {"-"}:
            break  # the next section
        if line and not line[0].isspace():
            flush()
            head = line.split(" : ")[0]
            names = [n.strip() for n in head.split(",") if n.strip()]
            desc = []
        elif line.strip():
            desc.append(line.strip())
    flush()
    module = inspect.getmodule(cls)
    for name, text in out.items():  # "As in :class:`Other`" borrows Other's line for the name
        match = re.match(r"As in :class:`~?(?:[\w.]*\.)?(\w+)`", text)
        other = getattr(module, match[1], None) if match else None
        if isinstance(other, type) and other is not cls:
            borrowed = attribute_docs(other).get(name)
            if borrowed:  # without the other class's default values, which may differ here
                out[name] = re.sub(r"\s*\([^()]*\d[^()]*\)", "", borrowed)
    return {k: v.replace("``", "") for k, v in out.items()}


def planner_settings(name: str) -> list[SettingInfo]:
    """The settings of the planner registered as ``name``, in declaration order.

    Nested settings (GP-PTO's optimiser settings) are listed by their own names, in the place of
    the field that holds them, with their own class's documentation. Empty when the planner keeps
    no ``settings`` dataclass (a user planner may not).
    """
    settings = getattr(make_planner(name), "settings", None)
    if settings is None or not dataclasses.is_dataclass(settings):
        return []
    return list(_rows(settings))


def _rows(settings: Any) -> Iterator[SettingInfo]:
    docs = attribute_docs(type(settings))
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if is_nested(f):
            yield from _rows(value)
        else:
            yield SettingInfo(f.name, value, docs.get(f.name, ""))
