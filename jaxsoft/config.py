"""TOML configuration pieces shared by `jaxsoft simulate` and `jaxsoft montecarlo`.

`[model]`: `kind = "pcc" | "paper2007"`, `n_sections = 3`.
`[params]`: `preset = "soft_arm" | "paper2007"` (with `total_mass`, kg), and/or the
`Params` fields (mass, kb, ke, rest_length, damping, gravity; SI units), which override
the preset and any values read from a `params_file`. Errors are `ValueError`s naming the
table and key.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from jaxsoft.models import PCC, Paper2007
from jaxsoft.params import _FIELDS, Params

MODELS = {"pcc": PCC, "paper2007": Paper2007}


def read_toml(path):
    """The parsed TOML file at `path`, as a dict."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{path}: not valid TOML: {error}") from None


def check_keys(table, allowed, where, required=()):
    """Reject a non-table, unknown keys and missing required keys."""
    if not isinstance(table, dict):
        raise ValueError(f"{where}: expected a table, got {table!r}")
    unknown = sorted(set(table) - set(allowed) - set(required))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown} (allowed: {sorted(set(allowed) | set(required))})")
    missing = sorted(set(required) - set(table))
    if missing:
        raise ValueError(f"{where}: missing keys {missing}")


def vector(value, size, where):
    """`value` (a number or a list) as a finite float array of shape `(size,)`."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: expected numbers, got {value!r}") from None
    if array.ndim == 0:
        array = np.full(size, float(array))
    if array.shape != (size,):
        raise ValueError(f"{where}: expected {size} values, got {array.shape[0] if array.ndim else 0}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{where}: values must be finite, got {value!r}")
    return array


def positive(table, key, where, default=None):
    """`table[key]` (or `default`) as a positive float."""
    value = table.get(key, default)
    if value is None:
        raise ValueError(f"{where}: missing {key}")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"{where}: {key} must be a positive number, got {value!r}")
    return float(value)


def model_from_table(table):
    """The model a `[model]` table describes (default: 3-section PCC)."""
    check_keys(table, {"kind", "n_sections"}, "[model]")
    kind = table.get("kind", "pcc")
    if kind not in MODELS:
        raise ValueError(f"[model]: kind must be one of {sorted(MODELS)}, got {kind!r}")
    n_sections = table.get("n_sections", 3)
    if isinstance(n_sections, bool) or not isinstance(n_sections, int) or n_sections < 1:
        raise ValueError(f"[model]: n_sections must be a positive integer, got {n_sections!r}")
    return MODELS[kind](n_sections)


def params_from_table(table, n_sections, file_values=None):
    """The `Params` a `[params]` table describes, over optional `file_values` (a dict)."""
    table = dict(table)
    preset = table.pop("preset", None)
    if "total_mass" in table and preset != "paper2007":
        raise ValueError("[params]: total_mass needs preset = 'paper2007' (otherwise give mass per section)")
    total_mass = positive(table, "total_mass", "[params]", default=1.0)
    table.pop("total_mass", None)
    check_keys(table, _FIELDS, "[params]")
    if preset == "soft_arm":
        base = Params.soft_arm(n_sections)
    elif preset == "paper2007":
        base = Params.paper2007(n_sections, total_mass=total_mass)
    elif preset is None:
        base = None
    else:
        raise ValueError(f"[params]: preset must be 'soft_arm' or 'paper2007', got {preset!r}")
    values = {} if base is None else {name: getattr(base, name) for name in _FIELDS}
    values.update(file_values or {})
    values.update(table)
    missing = sorted({"mass", "kb", "ke", "rest_length"} - set(values))
    if missing:
        raise ValueError(f"[params]: give a preset, a params_file or every field (missing {missing})")
    for name, value in values.items():
        if name != "gravity":
            values[name] = vector(value, 2 * n_sections if name == "damping" else n_sections, f"[params] {name}")
    return Params(**values)
