"""Which parameters are fitted, and their log-space vector (positivity by construction).

The layout of the vector is derived from `Params`' fields (`jaxsoft.params.field_size`):
each free field with all its entries, in the order the fit names them.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxsoft.params import _FIELDS, SCALARS, Params, field_shape, field_size

FITTABLE = tuple(name for name in _FIELDS if name != "gravity")


@dataclasses.dataclass(frozen=True)
class FreeSet:
    """The free `Params` fields (static, hashable): `theta = log(values)`, concatenated
    in the order of `names`, each field with all its entries."""

    names: tuple
    n_sections: int

    def __post_init__(self):
        unknown = [name for name in self.names if name not in FITTABLE]
        if unknown:
            raise ValueError(f"cannot fit {unknown}: free parameters are chosen from {FITTABLE}")
        if len(set(self.names)) != len(self.names) or not self.names:
            raise ValueError(f"free parameters must be distinct and not empty, got {self.names}")

    @property
    def size(self) -> int:
        return sum(field_size(name, self.n_sections) for name in self.names)

    def slices(self):
        """`{name: slice}` into theta."""
        out, start = {}, 0
        for name in self.names:
            stop = start + field_size(name, self.n_sections)
            out[name] = slice(start, stop)
            start = stop
        return out

    def labels(self):
        """One label per entry of theta, e.g. `kb[1]`, `damping[4]` (1-based), `rayleigh` (a scalar)."""
        return [
            name if name in SCALARS else f"{name}[{i + 1}]"
            for name in self.names
            for i in range(field_size(name, self.n_sections))
        ]

    def pack(self, params):
        """`log` of the free fields, shape `(size,)` (numpy). Raises if any is <= 0."""
        parts = []
        for name in self.names:
            value = np.asarray(getattr(params, name), dtype=float)
            if np.any(value <= 0) or not np.all(np.isfinite(value)):
                raise ValueError(f"free parameter {name} must start positive and finite, got {value}")
            parts.append(np.log(value).reshape(-1))
        return np.concatenate(parts)

    def unpack(self, theta, base, held=None):
        """`base` with the free fields set to `exp(theta)`: traceable under jit; a numpy
        `theta` is computed on the host (no small program to compile on the fit's path).
        `held` `(size,)` bool: entries that keep `base`'s value whatever `theta` says (a
        program laid out for more fields than one fit frees, `shared_programs`)."""
        xp = np if isinstance(theta, np.ndarray) else jnp
        values = {}
        for name, part in self.slices().items():
            value = xp.exp(theta[part]).reshape(field_shape(name, self.n_sections))
            if held is not None:
                value = xp.where(held[part].reshape(value.shape), getattr(base, name), value)
            values[name] = value
        return base.replace(**values)

    def split(self, values):
        """`{name: values[slice]}` of a per-entry array `(size,)` (e.g. standard errors)."""
        return {name: np.asarray(values)[part] for name, part in self.slices().items()}


def as_params(value, template):
    """A `Params` from a `Params`, a dict of fields (merged into `template`) or None."""
    if value is None:
        return template
    if isinstance(value, Params):
        return value
    if isinstance(value, dict):
        unknown = set(value) - set(_FIELDS)
        if unknown:
            raise ValueError(f"unknown parameter names {sorted(unknown)}; expected fields of Params")
        return template.replace(**value)
    raise ValueError(f"expected Params or a dict of fields, got {type(value).__name__}")
