"""Settings dataclasses: declared, validated, composed and flattened one way.

A settings class declares every field with :func:`setting` (its default and its :class:`Rule`)
and calls :func:`validate` from ``__post_init__``. :func:`validate` checks every field against its
rule, stores the normalised value (a Python ``int``/``float``, a tuple, a read-only mapping) and
raises :class:`~aippms_opt.errors.SettingsError` in one style::

    GPPTOSettings.max_iters must be an integer >= 0, got -1 (leave it out for the default, 50).

Rules that tie several settings together (``domain="constraint"`` needs a constrained descent)
are checked after the fields, by the class, with :func:`require`, and say what to change.

Settings compose instead of mirroring: a field declared with :func:`nested` holds a whole
settings object of another class (GP-PTO's settings hold the optimiser's ``PTOSettings``). A
class with nested settings takes their fields by their own names as well (:func:`compose`, the
class's ``__init__``), reads them back by those names (:func:`nested_attribute`, the class's
``__getattr__``), and :func:`flatten` turns it into one flat dict (episode records, ``aippms
methods``). Every name is validated once, by the class that declares it.

Like :mod:`aippms_opt.checks` this module imports only the errors, so every layer may use it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

from aippms_opt.errors import SettingsError

__all__ = [
    "Rule",
    "Integer",
    "Number",
    "Choice",
    "Flag",
    "Text",
    "Optional",
    "Items",
    "Fractions",
    "Options",
    "FrozenOptions",
    "setting",
    "nested",
    "is_nested",
    "validate",
    "require",
    "compose",
    "nested_attribute",
    "flat_names",
    "flatten",
    "rule_of",
]

_RULE = "rule"
_NESTED = "nested"


class _Bad(Exception):
    """A value does not satisfy its rule (turned into a SettingsError by :func:`validate`)."""


@dataclass(frozen=True)
class Rule:
    """What a setting's value must be; ``text`` completes "``name`` must be ...".

    Subclasses implement :meth:`normalise`: the value in its normal form, or raise.
    """

    text: str = "a value"

    def normalise(self, value: Any) -> Any:
        return value


def _bounds(low: float | None, high: float | None, strict_low: bool, strict_high: bool) -> str:
    parts = []
    if low is not None:
        parts.append(f"{'>' if strict_low else '>='} {low:g}")
    if high is not None:
        parts.append(f"{'<' if strict_high else '<='} {high:g}")
    return " and ".join(parts)


@dataclass(frozen=True, init=False)
class Integer(Rule):
    """A whole number (not a bool) in ``[minimum, maximum]``."""

    minimum: int | None = None
    maximum: int | None = None

    def __init__(self, minimum: int | None = None, maximum: int | None = None) -> None:
        bounds = _bounds(minimum, maximum, False, False)
        object.__setattr__(self, "text", "an integer" + (f" {bounds}" if bounds else ""))
        object.__setattr__(self, "minimum", minimum)
        object.__setattr__(self, "maximum", maximum)

    def normalise(self, value: Any) -> int:
        if type(value) is not int:  # fast path for the usual case; numpy integers too
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise _Bad
            value = int(value)
        if (self.minimum is not None and value < self.minimum) or (
            self.maximum is not None and value > self.maximum
        ):
            raise _Bad
        return value


@dataclass(frozen=True, init=False)
class Number(Rule):
    """A finite real number (not a bool) inside the bounds (``strict``: bounds excluded)."""

    minimum: float | None = None
    maximum: float | None = None
    strict_min: bool = False
    strict_max: bool = False

    def __init__(
        self,
        minimum: float | None = None,
        maximum: float | None = None,
        *,
        strict_min: bool = False,
        strict_max: bool = False,
    ) -> None:
        bounds = _bounds(minimum, maximum, strict_min, strict_max)
        object.__setattr__(self, "text", "a finite number" + (f" {bounds}" if bounds else ""))
        object.__setattr__(self, "minimum", minimum)
        object.__setattr__(self, "maximum", maximum)
        object.__setattr__(self, "strict_min", strict_min)
        object.__setattr__(self, "strict_max", strict_max)

    def normalise(self, value: Any) -> float:
        if type(value) is not float:  # fast path for the usual case; ints and numpy reals too
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise _Bad
            value = float(value)
        if not math.isfinite(value):
            raise _Bad
        lo, hi = self.minimum, self.maximum
        if lo is not None and (value <= lo if self.strict_min else value < lo):
            raise _Bad
        if hi is not None and (value >= hi if self.strict_max else value > hi):
            raise _Bad
        return value


@dataclass(frozen=True, init=False)
class Choice(Rule):
    """One of a few words."""

    options: tuple[str, ...] = ()

    def __init__(self, options: Sequence[str]) -> None:
        options = tuple(options)
        object.__setattr__(self, "text", "one of " + ", ".join(repr(o) for o in options))
        object.__setattr__(self, "options", options)

    def normalise(self, value: Any) -> str:
        if not isinstance(value, str) or value not in self.options:
            raise _Bad
        return value


@dataclass(frozen=True)
class Flag(Rule):
    """``True`` or ``False`` (not 0 or 1)."""

    text: str = "True or False"

    def normalise(self, value: Any) -> bool:
        if not isinstance(value, bool):
            raise _Bad
        return value


@dataclass(frozen=True)
class Text(Rule):
    """A non-empty string (``text`` says which, e.g. a backend name)."""

    text: str = "a non-empty string"

    def normalise(self, value: Any) -> str:
        if not isinstance(value, str) or not value:
            raise _Bad
        return value


@dataclass(frozen=True, init=False)
class Optional(Rule):
    """``None`` (meaning ``none``) or a value of ``rule``."""

    rule: Rule = Rule()

    def __init__(self, rule: Rule, none: str) -> None:
        object.__setattr__(self, "text", f"None ({none}) or {rule.text}")
        object.__setattr__(self, "rule", rule)

    def normalise(self, value: Any) -> Any:
        return None if value is None else self.rule.normalise(value)


@dataclass(frozen=True, init=False)
class Items(Rule):
    """A sequence (not a string) whose every item satisfies ``rule``, stored as a tuple;
    ``nonempty`` and ``distinct`` add those requirements."""

    rule: Rule = Rule()
    nonempty: bool = False
    distinct: bool = False

    def __init__(
        self, rule: Rule, *, text: str | None = None, nonempty: bool = False, distinct: bool = False
    ) -> None:
        if text is None:
            kind = "a non-empty sequence" if nonempty else "a sequence"
            text = f"{kind} of {'distinct ' if distinct else ''}items, each {rule.text}"
        object.__setattr__(self, "text", text)
        object.__setattr__(self, "rule", rule)
        object.__setattr__(self, "nonempty", nonempty)
        object.__setattr__(self, "distinct", distinct)

    def normalise(self, value: Any) -> tuple[Any, ...]:
        if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence):
            raise _Bad
        items = tuple(self.rule.normalise(v) for v in value)
        if (self.nonempty and not items) or (self.distinct and len(set(items)) != len(items)):
            raise _Bad
        return items


def Fractions() -> Items:  # noqa: N802 - a rule, named like the others
    """Numbers strictly between 0 and 1 (drill positions as fractions of a horizon)."""
    return Items(
        Number(0.0, 1.0, strict_min=True, strict_max=True),
        text="a sequence of numbers in (0, 1), e.g. (0.25, 0.5, 0.75)",
    )


class FrozenOptions(dict):
    """A read-only dict (what :class:`Options` stores): ``d[k] = v`` raises TypeError; it
    pickles, copies, compares and serialises to JSON as a dict."""

    def _read_only(self, *args: Any, **kwargs: Any) -> None:
        raise TypeError("settings options are read-only; build new settings instead")

    __setitem__ = __delitem__ = __ior__ = _read_only  # type: ignore[assignment]
    update = pop = popitem = clear = setdefault = _read_only  # type: ignore[assignment]

    def __reduce__(self) -> tuple[Any, ...]:
        return (FrozenOptions, (dict(self),))

    def __hash__(self) -> int:  # type: ignore[override]
        return hash(tuple(sorted(self.items(), key=lambda kv: kv[0])))


@dataclass(frozen=True)
class Options(Rule):
    """A mapping from option names (strings) to values, stored read-only
    (:class:`FrozenOptions`)."""

    text: str = "a mapping of option names to values, e.g. {'eps_abs': 1e-6}"

    def normalise(self, value: Any) -> Mapping[str, Any]:
        if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
            raise _Bad
        return FrozenOptions(value)


def setting(default: Any, rule: Rule | None) -> Any:
    """A settings field with its default and the rule its value must satisfy (None: no rule)."""
    if isinstance(default, (dict, list)):
        frozen = dict(default) if isinstance(default, dict) else list(default)
        return dataclasses.field(
            default_factory=lambda: type(frozen)(frozen), metadata={_RULE: rule}
        )
    return dataclasses.field(default=default, metadata={_RULE: rule})


def nested(cls: type) -> Any:
    """A settings field holding a whole settings object of ``cls`` (default ``cls()``)."""
    return dataclasses.field(default_factory=cls, metadata={_NESTED: cls})


def rule_of(cls: type, name: str) -> Rule | None:
    """The rule of setting ``name`` of ``cls`` (None when it has none)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata.get(_RULE)
    return None


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def validate(obj: Any) -> None:
    """Check every field of the settings ``obj`` against its rule and store its normal form.

    Raises
    ------
    SettingsError
        ``"<Class>.<name> must be <rule>, got <value> (leave it out for the default, <d>)."``
    """
    owner = type(obj).__name__
    state = vars(obj)
    for f, rule in _rules(type(obj)):
        value = state[f.name]
        try:
            normal = rule.normalise(value)
        except (_Bad, TypeError, ValueError):
            default = _default(f)
            raise SettingsError(
                f"{owner}.{f.name} must be {rule.text}, got {value!r} (leave it out for the "
                f"default, {_plain(default)!r})."
            ) from None
        if normal is not value:
            object.__setattr__(obj, f.name, normal)


_RULES: dict[type, tuple[tuple[dataclasses.Field, Rule], ...]] = {}


def _rules(cls: type) -> tuple[tuple[dataclasses.Field, Rule], ...]:
    """The fields of ``cls`` that declare a rule, with it (looked up once per class)."""
    rules = _RULES.get(cls)
    if rules is None:
        fields = dataclasses.fields(cls)
        rules = _RULES[cls] = tuple((f, f.metadata[_RULE]) for f in fields if _RULE in f.metadata)
    return rules


def require(ok: bool, message: str) -> None:
    """A rule tying several settings together: ``message`` (what is wrong, what to change)
    as a :class:`~aippms_opt.errors.SettingsError` unless ``ok``."""
    if not ok:
        raise SettingsError(message)


def is_nested(f: dataclasses.Field) -> bool:
    """Whether the field ``f`` holds nested settings (declared with :func:`nested`)."""
    return _NESTED in f.metadata


def _nested_fields(cls: type) -> list[tuple[str, type]]:
    return [(f.name, f.metadata[_NESTED]) for f in dataclasses.fields(cls) if _NESTED in f.metadata]


def flat_names(cls: type) -> tuple[str, ...]:
    """Every name a settings class takes: its own fields, then its nested settings' fields
    (the nested field's own name, which takes a whole object or a mapping, included)."""
    names = [f.name for f in dataclasses.fields(cls)]
    for _, sub in _nested_fields(cls):
        names += [n for n in flat_names(sub) if n not in names]
    return tuple(names)


def compose(obj: Any, values: Mapping[str, Any]) -> None:
    """``__init__`` of a settings class with nested settings: every field from ``values`` (or
    its default), each nested object from its own field (an object of its class, a mapping of
    its settings, or nothing) updated by the nested class's names found in ``values``; then
    ``obj.__post_init__()``.

    Raises
    ------
    SettingsError
        For a name the class does not take (the message lists those it does) and for a nested
        field given as something other than its class or a mapping.
    """
    cls = type(obj)
    values = dict(values)
    unknown = sorted(set(values) - set(flat_names(cls)))
    if unknown:
        raise SettingsError(
            f"unknown {cls.__name__} setting(s) {unknown}; valid settings are "
            f"{list(flat_names(cls))}."
        )
    nested_names = dict(_nested_fields(cls))
    declared = {f.name for f in dataclasses.fields(cls)}
    for f in dataclasses.fields(cls):
        if f.name not in nested_names:
            object.__setattr__(obj, f.name, values.get(f.name, _default(f)))
    for name, sub in nested_names.items():
        base = values.get(name)
        own = {n: values[n] for n in flat_names(sub) if n in values and n not in declared}
        if isinstance(base, Mapping):
            bad = sorted(set(base) - set(flat_names(sub)))
            if bad:
                raise SettingsError(
                    f"unknown {sub.__name__} setting(s) {bad} in {cls.__name__}.{name}; valid "
                    f"settings are {list(flat_names(sub))}."
                )
            own = {**base, **own}
            base = None
        elif base is not None and not isinstance(base, sub):
            raise SettingsError(
                f"{cls.__name__}.{name} must be a {sub.__name__} or a mapping of its settings, "
                f"got {type(base).__name__}."
            )
        if base is None:
            base = sub(**own)
        elif own:
            base = dataclasses.replace(cast(Any, base), **own)
        object.__setattr__(obj, name, base)
    post = getattr(obj, "__post_init__", None)
    if post is not None:
        post()


def nested_attribute(obj: Any, name: str) -> Any:
    """``__getattr__`` of a settings class with nested settings: a nested setting by its name."""
    if not name.startswith("__"):
        state = vars(obj)
        for field_name, _ in _nested_fields(type(obj)):
            sub = state.get(field_name)
            if sub is not None and name in flat_names(type(sub)):
                return getattr(sub, name)
    raise AttributeError(f"{type(obj).__name__!r} object has no attribute {name!r}")


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


def flatten(settings: Any) -> dict[str, Any]:
    """The settings ``settings`` as one flat dict in declaration order: nested settings by
    their own names in the place of their field, mappings as dicts."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if _NESTED in f.metadata:
            for k, v in flatten(value).items():
                out.setdefault(k, v)
        else:
            out[f.name] = _plain(value)
    return out
