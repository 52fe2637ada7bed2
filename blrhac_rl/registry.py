"""Named registries: one place per fact (backbones, heads, losses, update rules, methods).

Every choice a config offers, every list a table or report iterates over, and every error that names the
valid options reads its registry, so adding an entry is the only step needed to make it available everywhere.

**A component and its settings.** An entry may declare its settings as a dataclass named ``Settings`` (one
field per setting, each with a default and one line of doc; ``__post_init__`` checks them, naming the bare
setting). A config names a component in one of three equivalent spellings:

* its name, ``bc_smooth`` (every setting at its default);
* a mapping, what hydra parses ``{name:bc_smooth,epsilon:0.05}`` into;
* its *spec*, the text every output writes, ``bc_smooth@epsilon=0.05`` (``@`` before each setting, a nested
  spec with settings in parentheses; quote it on a hydra command line, whose values cannot hold a bare ``=``).

:meth:`Registry.spec` validates any of them (the name, then every setting, one error naming the field) and
returns the canonical spec: the name, then *every* setting in field order, so one component has one spec. It
is what configs hold, and what model signatures, folder names, run names and CSV columns record; an entry
without settings is its own name, so nothing changes for the components that have none.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from numbers import Real
from typing import Any, Generic, Iterator, Mapping, TypeVar

from .errors import ConfigError

T = TypeVar("T")
#: the separator of a spec's settings (``name@key=value@key=value``)
AT = "@"


def split_spec(text: str, field: str = "spec") -> tuple[str, list[tuple[str, str]]]:
    """(name, [(setting, value text)]) of a spec; parentheses group a nested spec (``update=(rule@x=1)``)."""
    parts, depth, start = [], 0, 0
    for i, char in enumerate(text):
        depth += {"(": 1, ")": -1}.get(char, 0)
        if depth < 0:
            raise ConfigError(f"{field}: unbalanced parentheses in {text!r}")
        if char == AT and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    if depth:
        raise ConfigError(f"{field}: unbalanced parentheses in {text!r}")
    name, *settings = parts + [text[start:]]
    pairs = []
    for item in settings:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"{field}: expected name{AT}setting=value in {text!r}, got {AT}{item}")
        pairs.append((key, value[1:-1] if value.startswith("(") and value.endswith(")") else value))
    return name, pairs


def spec_name(spec: str) -> str:
    """The registry name a spec names (``bc_smooth@epsilon=0.1`` -> ``bc_smooth``)."""
    return spec.split(AT, 1)[0]


def format_value(value: Any) -> str:
    """A setting's value as a spec writes it: true/false, null, numbers as Python prints them, a nested spec with
    settings in parentheses."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    text = str(value)
    return f"({text})" if AT in text else text


def format_spec(name: str, settings: Mapping[str, Any]) -> str:
    return AT.join([name, *(f"{key}={format_value(value)}" for key, value in settings.items())])


def typed_value(value: Any, kind: Any) -> Any:
    """``value`` (a spec's text, or what hydra parsed) as the type ``kind`` of its dataclass field: numbers made
    the field's type (so ``1`` and ``1.0`` are one setting), text converted; anything else left to the field's
    own check."""
    optional = typing.get_origin(kind) in (typing.Union, types.UnionType)
    args = [a for a in typing.get_args(kind) if a is not type(None)] if optional else [kind]
    if isinstance(value, str) and optional and value == "null":
        return None
    if value is None or len(args) != 1:
        return value
    kind = args[0]
    if kind is bool and isinstance(value, str) and value in ("true", "false"):
        return value == "true"
    if kind in (int, float) and isinstance(value, str):
        try:
            return kind(value)
        except ValueError:
            return value  # the field's own check names it
    if kind is float and isinstance(value, Real) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return value


def settings_fields(cls: type) -> dict[str, Any]:
    """The fields of a settings dataclass and their types."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints.get(f.name, Any) for f in dataclasses.fields(cls)}


def as_pairs(value: Any, field: str, what: str) -> tuple[str, list[tuple[str, Any]]]:
    """(name, [(setting, value)]) of a component given as a name, a spec or a mapping with ``name``."""
    if isinstance(value, str):
        return split_spec(value, field)
    if isinstance(value, Mapping):
        rest = {str(k): v for k, v in value.items() if k != "name"}
        if "name" not in value:
            raise ConfigError(f"{field}: a {what} given as a mapping needs its name, e.g. {{name: ..., setting: value}}; "
                              f"got {dict(value)!r}")
        return value["name"], list(rest.items())
    raise ConfigError(f"{field}: expected a {what} name, name@setting=value or {{name: ..., setting: value}}, got {value!r}")


class Registry(Generic[T]):
    """An ordered name -> entry mapping for one kind of thing (``what`` names it in error messages)."""

    def __init__(self, what: str):
        self.what = what
        self._entries: dict[str, T] = {}

    def register(self, name: str, entry: T | None = None, *, replace: bool = False):
        """Add ``entry`` as ``name``; used bare (``register(name, cls)``) or as a class decorator."""
        if entry is None:
            return lambda obj: self.register(name, obj, replace=replace)
        if not isinstance(name, str) or not name:
            raise ValueError(f"{self.what}: a registry name must be a non-empty string, got {name!r}")
        if name in self._entries and not replace:
            raise ValueError(f"{self.what}: {name!r} is already registered (pass replace=True to override)")
        self._entries[name] = entry
        return entry

    def unregister(self, name: str) -> None:
        self._entries.pop(name, None)

    def __getitem__(self, name: str) -> T:
        """The entry of ``name`` (or of a spec: ``bc_smooth@epsilon=0.1`` gives bc_smooth's)."""
        return self._entries[spec_name(self.check(name))]

    def check(self, name: Any, field: str | None = None) -> str:
        """``name`` if it (or the name of the spec it is) is registered, else a ConfigError naming ``field``
        (default: the registry's noun). Settings are checked by :meth:`spec`."""
        if not isinstance(name, str) or spec_name(name) not in self._entries:
            raise ConfigError(f"{field or self.what}: unknown {self.what} {name!r}; expected one of {self.names()}")
        return name

    def settings_type(self, name: str) -> type | None:
        """The entry's ``Settings`` dataclass, or None when it has no settings."""
        return getattr(self[name], "Settings", None)

    def spec(self, value: Any, field: str | None = None) -> str:
        """The canonical spec of a component given as a name, a spec or a mapping (see the module doc): every
        setting checked by the entry's ``Settings`` (errors name ``<field>.<setting>``), then written out."""
        field = field or self.what
        name, pairs = as_pairs(value, field, self.what)
        self.check(name, field)
        cls = self.settings_type(name)
        if cls is None:
            if pairs:
                raise ConfigError(f"{field}.{pairs[0][0]}: the {self.what} {name!r} has no settings")
            return name
        kinds = settings_fields(cls)
        given = {}
        for key, raw in pairs:
            if key not in kinds:
                raise ConfigError(f"{field}.{key}: the {self.what} {name!r} has no such setting; expected some of {list(kinds)}")
            given[key] = typed_value(raw, kinds[key])
        try:
            settings = cls(**given)
        except (ValueError, TypeError) as err:
            raise ConfigError(f"{field}.{err}") from None
        return format_spec(name, {key: getattr(settings, key) for key in kinds})

    def settings(self, spec: str) -> dict[str, Any]:
        """The typed settings of a canonical spec, as keyword arguments of its entry."""
        cls = self.settings_type(spec)
        if cls is None:
            return {}
        kinds = settings_fields(cls)
        return {key: typed_value(raw, kinds[key]) for key, raw in split_spec(spec)[1]}

    def build(self, spec: str, *args, **kwargs):
        """The entry of ``spec`` called with ``args``, ``kwargs`` and the spec's settings."""
        return self[spec](*args, **kwargs, **self.settings(spec))

    def names(self) -> list[str]:
        return list(self._entries)

    def items(self):
        return self._entries.items()

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.what!r}, {self.names()})"
