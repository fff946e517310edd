"""The parameter pytree: masses, stiffnesses, rest lengths, damping, gravity.

Units (SI):
- `mass`: kg per section, shape `(N,)`. `Paper2007` uses only their sum (its m).
- `kb`: bending stiffness per section, shape `(N,)`: N m^2 (= E I) for `PCC`;
  N (J/m) for `Paper2007`, whose bending energy integrates a dimensionless angle.
- `ke`: extension stiffness per section, shape `(N,)`, N/m.
- `rest_length`: relaxed section lengths d*, shape `(N,)`, m.
- `damping`: viscous coefficient per joint, shape `(2N,)`: N s/m for lengths,
  N m^2 s for curvatures.
- `gravity`: m/s^2, scalar, acting along -z.
- `rayleigh`: mass-proportional (Rayleigh) damping `alpha`, 1/s, scalar: a force `alpha M(q) qd`.
- `loss_time`: Kelvin-Voigt (material) loss time constants, s, shape `(2N,)`: extension then
  bending of each section, the stress `E (eps + loss_time deps/dt)` (docs/dissipation.md).

The three dissipation fields add up; `rayleigh` and `loss_time` default to 0.
"""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np

_FIELDS = ("mass", "kb", "ke", "rest_length", "damping", "gravity", "rayleigh", "loss_time")
# Entries of each field per section (`gravity` and `rayleigh` are scalars): the one place that says so.
_PER_SECTION = {"mass": 1, "kb": 1, "ke": 1, "rest_length": 1, "damping": 2, "loss_time": 2}
SCALARS = ("gravity", "rayleigh")
DISSIPATION = ("damping", "rayleigh", "loss_time")  # the dissipation fields, in this order

PAPER_REST_LENGTH = (0.35, 0.35, 0.40)


def _is_concrete(x):
    return not isinstance(x, jax.core.Tracer)


@dataclasses.dataclass(frozen=True, init=False)
class Params:
    """Physical parameters of an N-section arm (a pytree of arrays).

    `Params(mass, kb, ke, rest_length, damping=0.0, gravity=9.81, rayleigh=0.0, loss_time=0.0)`:
    scalars are broadcast to every section (or joint, for `damping` and `loss_time`). Construction checks shapes
    and, for concrete values, that masses, stiffnesses and lengths are positive and
    damping non-negative, raising `ValueError` otherwise. JAX's own tree operations
    bypass these checks, so the class works under `jit`, `vmap` and `grad`.
    """

    mass: jax.Array
    kb: jax.Array
    ke: jax.Array
    rest_length: jax.Array
    damping: jax.Array
    gravity: jax.Array
    rayleigh: jax.Array
    loss_time: jax.Array

    def __init__(self, mass, kb, ke, rest_length, damping=0.0, gravity=9.81, rayleigh=0.0, loss_time=0.0):
        n = _infer_sections(mass=mass, kb=kb, ke=ke, rest_length=rest_length)
        given = {
            "mass": mass, "kb": kb, "ke": ke, "rest_length": rest_length, "damping": damping,
            "gravity": gravity, "rayleigh": rayleigh, "loss_time": loss_time,
        }  # fmt: skip
        values = {name: _per(value, field_shape(name, n), name) for name, value in given.items()}
        _check_values(values)
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def n_sections(self) -> int:
        return self.mass.shape[-1]

    @classmethod
    def paper2007(cls, n_sections=3, total_mass=1.0, gravity=9.81, damping=0.0):
        """The seed paper's section V values: kb = 0.001, ke = 10, d* = [0.35, 0.35, 0.40].

        The paper gives no mass: `total_mass` (kg) is split over the sections in
        proportion to their rest lengths. For other N the rest lengths are 1.1 m / N.
        """
        rest = _paper_rest_length(n_sections)
        mass = total_mass * rest / rest.sum()
        return cls(mass=mass, kb=1e-3, ke=10.0, rest_length=rest, damping=damping, gravity=gravity)

    @classmethod
    def soft_arm(cls, n_sections=3, gravity=9.81):
        """A silicone-like arm, 2 cm radius, 1.1 m long (the bundled Cosserat example's scale,
        softened): kb = E I with E = 1 MPa, ke = E A / d*, damping 0.05 of critical-ish."""
        rest = _paper_rest_length(n_sections)
        radius, density, youngs = 0.02, 1000.0, 1.0e6
        area = np.pi * radius**2
        inertia = np.pi * radius**4 / 4
        mass = density * area * rest
        ke = youngs * area / rest
        damping = np.concatenate([np.full(n_sections, 2.0), np.full(n_sections, 0.01)])
        return cls(mass=mass, kb=youngs * inertia, ke=ke, rest_length=rest, damping=damping, gravity=gravity)

    def replace(self, **changes) -> Params:
        """A copy with some fields changed (validated like the constructor)."""
        values = {name: getattr(self, name) for name in _FIELDS}
        values.update(changes)
        return Params(**values)

    def astype(self, dtype) -> Params:
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), self)


def field_size(name, n_sections):
    """Entries of the `Params` field `name` for `n_sections` sections (2N for `damping` and
    `loss_time`, 1 for the scalars)."""
    if name in SCALARS:
        return 1
    return _PER_SECTION[name] * n_sections


# One fitted entry as a fit's `free` list names it: `kb[2]` (1-based), `rayleigh` (a scalar).
ENTRY_LABEL = re.compile(r"^([a-z_]+)(?:\[(\d+)\])?$")


def field_shape(name, n_sections):
    """Array shape of the field: `()` for the scalars, else `(field_size,)`."""
    return () if name in SCALARS else (field_size(name, n_sections),)


def _paper_rest_length(n_sections):
    if n_sections == 3:
        return np.asarray(PAPER_REST_LENGTH)
    return np.full(n_sections, 1.1 / n_sections)


def _infer_sections(**per_section):
    sizes = {name: np.shape(v)[-1] for name, v in per_section.items() if np.ndim(v) >= 1}
    if not sizes:
        raise ValueError(
            "Params: give at least one per-section array (e.g. rest_length of shape (N,)) "
            "so that the number of sections is known"
        )
    if len(set(sizes.values())) > 1:
        raise ValueError(f"Params: per-section fields disagree on the number of sections: {sizes}")
    return next(iter(sizes.values()))


def _per(value, shape, name):
    if isinstance(value, jax.core.Tracer):
        array = value
    else:
        array = jnp.asarray(value, dtype=jnp.result_type(float))
    if array.shape == shape:
        return array
    if array.ndim == 0:
        return jnp.broadcast_to(array, shape)
    raise ValueError(f"Params.{name}: expected shape {shape} (or a scalar), got {array.shape}")


def _check_values(values):
    rules = {
        "mass": "positive",
        "kb": "positive",
        "ke": "positive",
        "rest_length": "positive",
        "damping": "non-negative",
        "gravity": "finite",
        "rayleigh": "non-negative",
        "loss_time": "non-negative",
    }
    for name, rule in rules.items():
        value = values[name]
        if not _is_concrete(value):
            continue
        array = np.asarray(value)
        if not np.all(np.isfinite(array)):
            raise ValueError(f"Params.{name} must be finite, got {array}")
        if rule == "positive" and np.any(array <= 0):
            raise ValueError(f"Params.{name} must be positive, got {array}")
        if rule == "non-negative" and np.any(array < 0):
            raise ValueError(f"Params.{name} must be non-negative, got {array}")


def _flatten(p):
    return [getattr(p, name) for name in _FIELDS], None


def _flatten_with_keys(p):
    return [(jax.tree_util.GetAttrKey(name), getattr(p, name)) for name in _FIELDS], None


def _unflatten(_, leaves):
    # JAX rebuilds trees with tracers, None or axis specs as leaves: skip validation.
    p = object.__new__(Params)
    for name, leaf in zip(_FIELDS, leaves):
        object.__setattr__(p, name, leaf)
    return p


jax.tree_util.register_pytree_with_keys(Params, _flatten_with_keys, _unflatten, _flatten)
