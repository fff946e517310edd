"""Declarative schemas for the TOML configs: one reader, one validator, one documentation.

A schema is a tree of specs (`Table`, `Number`, `Vector`, `Choice`, ...). `Table.check`
validates a parsed config before any work: every key's type, shape, range, unknown keys,
missing keys and relations between keys (`Table(checks=...)`). Problems raise
`ConfigError` naming the table and key, what was expected and what was given (`load`
adds the file). `Table.describe()` prints the same tree as the `--help-config` text.

Shapes may depend on the arm: a `Vector(size="2N")` takes the `N` of the context passed
to `check` (`{"N": n_sections}`); with `N` unknown (None) only the types and ranges of
such vectors are checked.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np


class ConfigError(ValueError):
    """A config value cannot be used; the message names the file, table and key."""


@dataclasses.dataclass(frozen=True)
class Spec:
    """Common fields: `doc` (one line), `unit`, `default` (None: none), `required`."""

    doc: str = ""
    unit: str = ""
    default: object = None
    required: bool = False

    def check(self, value, where, ctx):
        raise NotImplementedError

    def kind(self):
        raise NotImplementedError

    def line(self):
        """One line of documentation: type, range, unit, default or required, doc."""
        parts = [self.kind()] + ([self.unit] if self.unit else [])
        if self.required:
            parts.append("required")
        elif self.default is not None:
            parts.append(f"default {_toml(self.default)}")
        return f"{'; '.join(parts)}. {self.doc}".rstrip(". ") + ("." if self.doc else "")


def _toml(value):
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return f'"{value}"'
    return str(value)


def _got(value):
    kind = {bool: "a boolean", str: "a string", list: "a list", dict: "a table"}.get(type(value))
    return f"{kind} {value!r}" if kind else repr(value)


def _is_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclasses.dataclass(frozen=True)
class Number(Spec):
    """A finite number (or an integer with `integer=True`) in `[low, high]`; `open_low`,
    `open_high` exclude the ends."""

    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    integer: bool = False

    def kind(self):
        name = "integer" if self.integer else "number"
        if self.low == 0 and self.open_low and self.high is None:
            return f"positive {name}"
        if self.low == 0 and self.high is None:
            return f"non-negative {name}"
        if self.integer and self.low == 1 and self.high is None:
            return f"positive {name}"
        low = "" if self.low is None else f"{self.low} {'<' if self.open_low else '<='} "
        high = "" if self.high is None else f" {'<' if self.open_high else '<='} {self.high}"
        return f"{name} {low}x{high}" if (low or high) else name

    def check(self, value, where, ctx):
        ok = isinstance(value, int) if self.integer else True
        ok = ok and _is_number(value) and math.isfinite(value) and self._in_range(value)
        if not ok:
            raise ConfigError(f"{where} must be a {self.kind()}{_unit(self.unit)}, got {_got(value)}")
        return int(value) if self.integer else float(value)

    def _in_range(self, x):
        low_ok = self.low is None or (x > self.low if self.open_low else x >= self.low)
        return low_ok and (self.high is None or (x < self.high if self.open_high else x <= self.high))


def _unit(unit):
    return f" ({unit})" if unit else ""


@dataclasses.dataclass(frozen=True)
class Vector(Spec):
    """A number (broadcast, unless `scalar=False`) or a list of `size` finite numbers; `size`
    is an int, `"N"`, `"2N"` (from the context) or None (any non-empty length); entries in
    `range` (a `Number` without doc)."""

    size: int | str | None = None
    scalar: bool = True
    range: Number = Number()

    def kind(self):
        shape = {None: "list of numbers", "N": "(N,) numbers", "2N": "(2N,) numbers"}.get(self.size)
        shape = shape or f"({self.size},) numbers"
        entries = self.range.kind().replace("number", "").strip()
        return f"{shape}{' or one number' if self.scalar else ''}{', each ' + entries if entries else ''}"

    def check(self, value, where, ctx):
        value = value.tolist() if isinstance(value, np.ndarray) else value  # already checked
        size = _size(self.size, ctx)
        items = value if isinstance(value, list) else None
        if items is None and not (self.scalar and _is_number(value)):
            raise ConfigError(f"{where}: expected {self.kind()}{_unit(self.unit)}, got {_got(value)}")
        if items is not None and not items:
            raise ConfigError(f"{where}: expected {self.kind()}, got an empty list")
        for i, item in enumerate(items or [value]):
            entry = f"{where}[{i + 1}]" if items is not None else where
            if not _is_number(item):
                raise ConfigError(f"{entry}: expected a number{_unit(self.unit)}, got {_got(item)}")
            self.range.check(item, entry, ctx)
        array = np.asarray(value, float)
        if size is not None and items is not None and len(items) != size:
            raise ConfigError(
                f"{where}: expected {size} values ({self.size} with N = {ctx['N']}), got {len(items)}"
            )
        if size is not None and array.ndim == 0:
            array = np.full(size, float(array))
        return array


def _size(size, ctx):
    if isinstance(size, str):
        n = (ctx or {}).get("N")
        return None if n is None else n * (2 if size == "2N" else 1)
    return size


@dataclasses.dataclass(frozen=True)
class Choice(Spec):
    """One of `choices` (strings)."""

    choices: tuple = ()

    def kind(self):
        return "one of " + ", ".join(f'"{c}"' for c in self.choices)

    def check(self, value, where, ctx):
        if not isinstance(value, str) or value not in self.choices:
            raise ConfigError(f"{where} must be one of {sorted(self.choices)}, got {_got(value)}")
        return value


@dataclasses.dataclass(frozen=True)
class Flag(Spec):
    """`true` or `false`."""

    def kind(self):
        return "true or false"

    def check(self, value, where, ctx):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {_got(value)}")
        return value


@dataclasses.dataclass(frozen=True)
class Text(Spec):
    """A non-empty string (a description or a file path)."""

    def kind(self):
        return "string"

    def check(self, value, where, ctx):
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{where} must be a non-empty string, got {_got(value)}")
        return value


@dataclasses.dataclass(frozen=True)
class Names(Spec):
    """A list of distinct strings, from `choices` (a tuple, or a function of the context
    returning one; None: any), named `what` in messages; `allow_empty`. `normalize`
    (optional): each string's canonical spelling, taken before the checks and returned
    (e.g. a sum written in any order)."""

    choices: tuple | Callable | None = None
    what: str = "names"
    allow_empty: bool = False
    normalize: Callable | None = None

    def kind(self):
        options = self.choices if isinstance(self.choices, tuple) else None
        return "list of strings" + (f" from {', '.join(options)}" if options else "")

    def check(self, value, where, ctx):
        options = self._options(ctx)
        example = value if isinstance(value, str) else (options[0] if options else "name")
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f'{where} must be a list of {self.what}, e.g. ["{example}"], got {_got(value)}')
        if not value and not self.allow_empty:
            raise ConfigError(f"{where} must list at least one of the {self.what}, got []")
        if any(not v.strip() for v in value):
            raise ConfigError(f"{where}: an empty name among the {self.what}, got {value}")
        value = [self.normalize(v) for v in value] if self.normalize else value
        if len(set(value)) != len(value):
            raise ConfigError(f"{where}: {self.what} must be distinct, got {value}")
        unknown = [v for v in value if options is not None and v not in options]
        if unknown:
            raise ConfigError(f"{where}: unknown {self.what} {unknown} (choose from {list(options)})")
        return list(value)

    def _options(self, ctx):
        return self.choices(ctx) if callable(self.choices) else self.choices


@dataclasses.dataclass(frozen=True)
class Table(Spec):
    """A table of `keys` (`{name: spec}`); unknown keys are errors, missing keys take their
    defaults. `checks`: functions `(values, where, ctx)` of the checked table that raise
    `ConfigError` for values that do not fit together."""

    keys: dict = dataclasses.field(default_factory=dict)
    checks: tuple = ()

    def kind(self):
        return "table"

    def check(self, value, where, ctx):
        if not isinstance(value, dict):
            raise ConfigError(f"{where or 'the file'}: expected a table, got {_got(value)}")
        unknown = sorted(set(value) - set(self.keys))
        if unknown:
            raise ConfigError(f"{where or 'the file'}: unknown keys {unknown} (allowed: {sorted(self.keys)})")
        out = {}
        for name, spec in self.keys.items():
            key_where = _child(where, name, spec)
            if name in value:
                out[name] = spec.check(value[name], key_where, ctx)
            elif spec.required:
                raise ConfigError(f"{where or 'the file'}: missing {name} ({spec.line()})")
            elif _fills_in(spec):
                out[name] = spec.check({}, key_where, ctx)
            elif spec.default is not None:
                out[name] = spec.check(spec.default, key_where, ctx)
        for check in self.checks:
            check(out, where, ctx)
        return out

    def describe(self, path="", indent="", header=None):
        """The documentation of this table (at TOML `path`) and its sub-tables, one key per line."""
        header = (f"[{path}]" if path else "") if header is None else header
        lines = [f"{indent}{header}  {self.doc}".rstrip()] if header else []
        inner = indent + ("  " if header else "")
        width = max((len(n) for n, s in self.keys.items() if not isinstance(s, _NESTED)), default=0)
        for name, spec in self.keys.items():
            if not isinstance(spec, _NESTED):
                lines.append(f"{inner}{name.ljust(width)}  {spec.line()}")
        for name, spec in self.keys.items():
            if isinstance(spec, _NESTED):
                lines.append(spec.describe(f"{path}.{name}" if path else name, inner))
        return "\n".join(lines)


def _fills_in(spec):
    """Whether an absent table takes its defaults (a table without required keys, or a
    tagged table with a default tag); other absent tables stay absent."""
    if isinstance(spec, Table):
        return not any(s.required for s in spec.keys.values())
    return isinstance(spec, Tagged) and spec.default is not None


def _child(where, name, spec):
    if not where:
        return f"[{name}]" if isinstance(spec, _NESTED) else name
    return f"{where} {name}" if where.endswith("]") or re.search(r"#\d+$", where) else f"{where}.{name}"


@dataclasses.dataclass(frozen=True)
class Tagged(Spec):
    """A table whose `tag` key picks its layout from `variants` (`{tag value: Table}`, the
    Table's keys without the tag); `default`: the tag when absent."""

    tag: str = "kind"
    variants: dict = dataclasses.field(default_factory=dict)

    def kind(self):
        return "table"

    def check(self, value, where, ctx):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table such as {{ {self.tag} = ... }}, got {_got(value)}")
        name = value.get(self.tag, self.default)
        if not isinstance(name, str) or name not in self.variants:
            choices = sorted(self.variants)
            raise ConfigError(f"{_child(where, self.tag, self)} must be one of {choices}, got {_got(name)}")
        rest = {k: v for k, v in value.items() if k != self.tag}
        return {self.tag: name} | self.variants[name].check(rest, where, ctx)

    def line(self):
        return f"table {{ {self.tag} = {' | '.join(self.variants)} }}. {self.doc}".rstrip(". ")

    def describe(self, path, indent="", header=None):
        lines = [f"{indent}{header or f'[{path}]'}  {self.doc}".rstrip()]
        default = f" (default {self.default!r})" if self.default else ""
        lines.append(f"{indent}  {self.tag} = {' | '.join(f'{v!r}' for v in self.variants)}{default}")
        for name, table in self.variants.items():
            lines.append(f"{indent}  {self.tag} = {name!r}:" + ("" if table.keys else " no other keys"))
            if table.keys:
                lines.append(table.describe(path, indent + "    ", header=""))
        return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class Each(Spec):
    """A non-empty list of `item`s (e.g. `[[inputs.signals]]` tables)."""

    item: Spec = None

    def kind(self):
        return "list of tables"

    def check(self, value, where, ctx):
        if not isinstance(value, list) or not value:
            raise ConfigError(f"{where}: expected at least one entry ([[...]] tables), got {_got(value)}")
        return [self.item.check(entry, f"{where} #{i + 1}", ctx) for i, entry in enumerate(value)]

    def describe(self, path, indent=""):
        return self.item.describe(path, indent, header=f"[[{path}]] (repeated)")


@dataclasses.dataclass(frozen=True)
class Pair(Spec):
    """A list of two values `[a, b]`, checked by `first` and `second` and named `names` in messages."""

    first: Spec = None
    second: Spec = None
    names: tuple = ("low", "high")

    def kind(self):
        return f"[{self.names[0]}, {self.names[1]}]: {self.first.kind()}; {self.second.kind()}"

    def check(self, value, where, ctx):
        if not isinstance(value, list) or len(value) != 2:
            raise ConfigError(f"{where}: expected [{self.names[0]}, {self.names[1]}], got {_got(value)}")
        specs = (self.first, self.second)
        return tuple(spec.check(v, f"{where} {n}", ctx) for spec, v, n in zip(specs, value, self.names))


_NESTED = (Table, Tagged, Each)


def read_toml(path):
    """The parsed TOML file at `path`, as a dict; a clear error if missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text (UTF-8) file") from None


def check(config, schema, path, ctx=None):
    """`schema.check(config)` with `path` (the file) named in any error."""
    try:
        return schema.check(config, "", ctx or {})
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None


def load(path, schema, ctx=None):
    """Read and validate the TOML file at `path`: the checked values, defaults filled in."""
    return check(read_toml(path), schema, path, ctx)
