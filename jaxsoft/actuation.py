"""Actuation models `tau = A(q, u, actuator parameters)`: raw inputs to generalized forces.

Actuators (one or more input channels each; pytrees: static routing, array values):

- `GeneralizedForces()`: 2N channels, `tau = u` (today's logs);
- `Tendon(offset, last_section)`: 1 channel, the tension T (N) of a tendon at `offset` m
  from the backbone (along the normal `[-sin theta, cos theta]`: > 0 on the side a
  positive curvature bends toward) from the base to the end of `last_section`;
  `tau = -(dl/dq)^T T` with the tendon length `l(q) = sum_{i <= last} d_i (1 - offset kappa_i)`;
- `Chamber(offset, area, first_section, last_section)`: 1 channel, the pressure p (Pa) of
  a chamber of effective area `area` m^2 at `offset` along sections first..last;
  `tau = +(dl_c/dq)^T p area`, `l_c` its length (the same formula over its sections);
- `AxialForce(first_section, last_section)`: 1 channel, a uniform active tension f (N)
  along sections first..last (their total length is what it works on): `tau_d = f` there;
- `Couple(first_section, last_section)`: 1 channel, a couple M (N m) at the end of
  `last_section` and its opposite at the start of `first_section` (the work is M times the
  tangent-angle change over them, `sum d_i kappa_i`): `tau = M [kappa_i, d_i]` there.

Derivation and conventions: `docs/actuation.md`. Per channel (`Channels`): a constant gain
and offset, and a first-order lag `tau_c x' = u - x` (time constant `lag` s, 0: none),
applied exactly to the sampled input sequence (`lagged`). `Actuation` bundles actuators,
channels and sampled raw inputs into the engine's input function `tau(t, q, qd)`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxsoft.inputs import SampledInputs


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GeneralizedForces:
    """`2N` channels that are the generalized forces themselves (N, N m^2)."""

    def channels(self, n_sections):
        return 2 * n_sections

    def force(self, n_sections, q, u):
        return u


def routed_length_gradient(n_sections, q, offset, first_section, last_section):
    """`dl/dq` `(2N,)` of a line at `offset` m from the backbone along sections
    `first_section..last_section` (0-based, inclusive): `l = sum d_i (1 - offset kappa_i)`,
    so `dl/dd_i = 1 - offset kappa_i`, `dl/dkappa_i = -offset d_i` on those sections."""
    d, kappa = q[:n_sections], q[n_sections:]
    on = (jnp.arange(n_sections) >= first_section) & (jnp.arange(n_sections) <= last_section)
    return jnp.concatenate([jnp.where(on, 1.0 - offset * kappa, 0.0), jnp.where(on, -offset * d, 0.0)])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Tendon:
    """A tendon at `offset` m from the backbone, from the base to the end of
    `last_section` (0-based); input: its tension, N (pulling, >= 0 in practice)."""

    offset: jax.Array
    last_section: int = dataclasses.field(metadata={"static": True})

    def channels(self, n_sections):
        return 1

    def force(self, n_sections, q, u):
        return -routed_length_gradient(n_sections, q, self.offset, 0, self.last_section) * u[0]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Chamber:
    """A pressure chamber at `offset` m from the backbone along sections
    `first_section..last_section` (0-based), effective area `area` m^2; input: its gauge
    pressure, Pa. The work `p dV = p area dl_c` gives `tau = p area dl_c/dq`."""

    offset: jax.Array
    area: jax.Array
    first_section: int = dataclasses.field(metadata={"static": True})
    last_section: int = dataclasses.field(metadata={"static": True})

    def channels(self, n_sections):
        return 1

    def force(self, n_sections, q, u):
        grad = routed_length_gradient(n_sections, q, self.offset, self.first_section, self.last_section)
        return grad * self.area * u[0]


@dataclasses.dataclass(frozen=True)
class _Span:
    """One input channel acting on sections `first_section..last_section` (0-based)."""

    first_section: int = dataclasses.field(metadata={"static": True})
    last_section: int = dataclasses.field(metadata={"static": True})

    def channels(self, n_sections):
        return 1

    def on(self, n_sections):
        """`(N,)` bool: the sections it acts on."""
        sections = jnp.arange(n_sections)
        return (sections >= self.first_section) & (sections <= self.last_section)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AxialForce(_Span):
    """A uniform tension along its sections, the divergence of an active axial stress;
    input: the tension f, N (> 0 stretches)."""

    def force(self, n_sections, q, u):
        return jnp.concatenate([jnp.where(self.on(n_sections), u[0], 0.0), jnp.zeros(n_sections, q.dtype)])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Couple(_Span):
    """A couple M at the end of `last_section` and -M at the start of `first_section`;
    input: M, N m (> 0 bends toward positive curvature). Its work is M times the
    tangent-angle change `sum_i d_i kappa_i` over its sections."""

    def force(self, n_sections, q, u):
        on, d, kappa = self.on(n_sections), q[:n_sections], q[n_sections:]
        return jnp.concatenate([jnp.where(on, kappa, 0.0), jnp.where(on, d, 0.0)]) * u[0]


def check_actuators(actuators, n_sections, where=""):
    """Raise `ValueError` for an actuator routed through a section the arm does not have."""
    for k, actuator in enumerate(actuators, start=1):
        sections = [
            getattr(actuator, name) for name in ("first_section", "last_section") if hasattr(actuator, name)
        ]
        for i in sections:
            if not 0 <= i < n_sections:
                raise ValueError(
                    f"{where}actuator {k} ({type(actuator).__name__}) is routed through section {i + 1}, "
                    f"but the arm has {n_sections} sections"
                )
        if hasattr(actuator, "first_section") and actuator.first_section > actuator.last_section:
            raise ValueError(
                f"{where}actuator {k} ({type(actuator).__name__}): first section after its last section"
            )


def input_channels(actuators, n_sections):
    """Total number of input channels the actuators read."""
    return sum(actuator.channels(n_sections) for actuator in actuators)


def generalized_force(n_sections, q, u, actuators):
    """`tau` `(2N,)` from the effective inputs `u` `(K,)` (channels in actuator order)."""
    tau, start = jnp.zeros(2 * n_sections, q.dtype), 0
    for actuator in actuators:
        width = actuator.channels(n_sections)
        tau = tau + actuator.force(n_sections, q, u[start : start + width])
        start += width
    return tau


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Channels:
    """Per input channel `(K,)`: `gain` and `offset` (effective = gain * raw + offset, in
    the actuator's units) and the first-order lag's time constant `lag` s (0: none)."""

    gain: jax.Array
    offset: jax.Array
    lag: jax.Array

    @classmethod
    def identity(cls, k, dtype=float):
        return cls(jnp.ones(k, dtype), jnp.zeros(k, dtype), jnp.zeros(k, dtype))

    def updated(self, values):
        """These channels with the fields a dict `values` gives (`{gain, offset, lag}`, `(K,)`)."""
        return Channels(**{f.name: jnp.asarray(values.get(f.name, getattr(self, f.name)), float)
                           for f in dataclasses.fields(Channels)})  # fmt: skip


def lagged(u, dt, lag):
    """First-order lag `lag x' = u - x` of inputs `u` `(T, K)` sampled every `dt` s and
    linear in between (first-order hold), started at rest (`x_0 = u_0`): exact at the
    samples, `x_{k+1} = a x_k + b0 u_k + b1 u_{k+1}` with `a = exp(-dt/lag)`,
    `b1 = 1 - (lag/dt)(1 - a)`, `b0 = 1 - a - b1`; differentiable in `lag`, the identity at
    `lag = 0`. **Returns:** `(T, K)`."""
    lag = jnp.asarray(lag, u.dtype)
    safe = jnp.where(lag > 0, lag, 1.0)
    a = jnp.where(lag > 0, jnp.exp(-dt / safe), 0.0)
    b1 = jnp.where(lag > 0, 1.0 - (safe / dt) * (1.0 - a), 1.0)
    b0 = 1.0 - a - b1

    def step(x, pair):
        x = a * x + b0 * pair[0] + b1 * pair[1]
        return x, x

    _, rest = jax.lax.scan(step, u[0], (u[:-1], u[1:]))
    return jnp.concatenate([u[:1], rest])


def effective_inputs(u, dt, channels):
    """Raw inputs `(T, K)` through each channel's gain, offset and lag (`lagged`)."""
    return lagged(channels.gain[None, :] * u + channels.offset[None, :], dt, channels.lag)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Actuation:
    """The engine's input function `tau(t, q, qd)` of sampled raw inputs through actuators.

    `u` `(T, K)` effective inputs (see `effective_inputs`) every `dt` s from `t0`, linear
    in between; `actuators` a tuple (static routing). `Actuation.of(...)` builds it from
    raw inputs and `Channels`.
    """

    u: SampledInputs
    actuators: tuple
    n_sections: int = dataclasses.field(metadata={"static": True})

    @classmethod
    def of(cls, n_sections, actuators, u, dt, channels=None, t0=0.0):
        """From raw inputs `u` `(T, K)` sampled every `dt` s from `t0` s; raises
        `ValueError` if the channel count or the routing does not fit."""
        actuators = tuple(actuators)
        check_actuators(actuators, n_sections)
        u = jnp.asarray(u)
        k = input_channels(actuators, n_sections)
        if u.ndim != 2 or u.shape[1] != k:
            raise ValueError(
                f"Actuation: the actuators read {k} input channels, got inputs of shape {u.shape}"
            )
        channels = Channels.identity(k, u.dtype) if channels is None else channels
        effective = effective_inputs(u, jnp.asarray(dt, u.dtype), channels)
        return cls(
            SampledInputs(effective, jnp.asarray(dt, u.dtype), jnp.asarray(t0, u.dtype)),
            actuators,
            n_sections,
        )

    def __call__(self, t, q, qd=None):
        return generalized_force(self.n_sections, q, self.u(t), self.actuators)
