"""What every ``aippms`` subcommand parses the same way: planner options, ``--register``,
``--format``, output folders.

Both :mod:`aippms_opt.cli` (``run``, ``methods``, ``animate``) and
:mod:`aippms_opt.experiments.cli` (``bench``, ``plot``, ``report``) import from here, so that the
command line's modules depend on each other one way only (``cli`` -> ``experiments.cli`` -> this
module).
"""

from __future__ import annotations

import ast
import importlib
import tempfile
from collections.abc import Sequence
from pathlib import Path

from aippms_opt.errors import PlannerError, UsageError

__all__ = [
    "FIGURE_FORMATS",
    "parse_options",
    "parse_formats",
    "register_planners",
    "writable_folder",
]

_WORDS = {"true": True, "false": False, "none": None, "null": None}

FIGURE_FORMATS = ("png", "svg", "pdf")


def parse_options(items: Sequence[str] | None) -> dict[str, object]:
    """Parse ``KEY=VALUE`` planner options.

    Values are Python literals when they parse as one (``20``, ``0.5``, ``(0.3, 0.6)``), the words
    true/false/none in any case, and plain strings otherwise (``solver=osqp``).
    """
    out: dict[str, object] = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise UsageError(f"planner options are KEY=VALUE, got {item!r}.")
        lowered = raw.strip().lower()
        if lowered in _WORDS:
            value: object = _WORDS[lowered]
        else:
            try:
                value = ast.literal_eval(raw)
            except (ValueError, SyntaxError):
                value = raw
        out[key.strip().replace("-", "_")] = value
    return out


def parse_formats(text: str | None) -> tuple[str, ...]:
    """``"png,svg"`` -> ``("png", "svg")``: figure file formats, each one of :data:`FIGURE_FORMATS`
    (default ``("png",)``)."""
    if text is None:
        return ("png",)
    items = [t.strip().lower().lstrip(".") for t in text.split(",") if t.strip()]
    bad = [t for t in items if t not in FIGURE_FORMATS]
    if not items or bad:
        raise UsageError(
            f"--format takes a comma-separated list of {', '.join(FIGURE_FORMATS)}, got {text!r}."
        )
    return tuple(dict.fromkeys(items))


def _looks_like_a_file(module: str) -> bool:
    return module.endswith(".py") or "/" in module or "\\" in module


def _as_module(path: str) -> str:
    stem = path[:-3] if path.endswith(".py") else path
    return ".".join(p for p in stem.replace("\\", "/").split("/") if p not in ("", "."))


def register_planners(items: Sequence[str] | None) -> list[str]:
    """Register ``NAME=MODULE:CLASS`` planners (``--register``), importing each one now.

    A module that does not import, a missing class, a class that is not a
    :class:`~aippms_opt.planners.Planner`, or a file path given in place of a module raises a
    :class:`PlannerError` whose one-line message says what to pass instead. Returns the names.
    """
    from aippms_opt.planners import Planner, register_planner

    names = []
    for item in items or ():
        name, sep, target = (s.strip() for s in item.partition("="))
        module_name, colon, cls_name = (s.strip() for s in target.partition(":"))
        if sep and _looks_like_a_file(module_name):
            raise PlannerError(
                f"--register {item!r}: {module_name!r} is a file path, but --register takes a "
                f"module: pass {name or 'NAME'}={_as_module(module_name)}:{cls_name or 'CLASS'} "
                "(run with PYTHONPATH=. when the file is in the current folder)."
            )
        if not sep or not name or not colon or not module_name or not cls_name:
            raise PlannerError(
                f"--register takes NAME=MODULE:CLASS (e.g. mine=my_planners:MyPlanner), "
                f"got {item!r}."
            )
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise PlannerError(
                f"--register {item!r}: cannot import module {module_name!r} ({exc}); check the "
                "name, and run with PYTHONPATH=. when the module is a file in the current folder."
            ) from None
        except Exception as exc:  # the module itself is broken: say so in one line
            raise PlannerError(
                f"--register {item!r}: importing module {module_name!r} failed with "
                f"{type(exc).__name__}: {exc}."
            ) from None
        cls = getattr(module, cls_name, None)
        if cls is None:
            found = sorted(
                k
                for k, v in vars(module).items()
                if isinstance(v, type) and issubclass(v, Planner) and v is not Planner
            )
            raise PlannerError(
                f"--register {item!r}: module {module_name!r} has no {cls_name!r}"
                + (f"; its planner classes: {', '.join(found)}." if found else ".")
            )
        if not (isinstance(cls, type) and issubclass(cls, Planner)):
            raise PlannerError(
                f"--register {item!r}: {module_name}:{cls_name} is not a subclass of "
                "aippms_opt.planners.Planner."
            )
        register_planner(name, f"{module_name}:{cls_name}")
        names.append(name)
    return names


def writable_folder(out: Path) -> None:
    """Create ``out`` and check that files can be written there (before any work is done)."""
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryFile(dir=out):
        pass
