"""Controllers and input signals, all usable as `simulate(..., inputs=...)`.

Every signal and controller here is a function of `(t, q=None, qd=None)`: scalar
signals return a scalar (build them with `sinusoid`, `step`, `multisine`, `chirp`,
combine with `add`), `on_joint` and `stack` turn scalar signals into a `(2N,)`
generalized force, and `ComputedTorque` is a feedback law of the paper's eq. (36).
Times in s; the amplitude's unit is that of the joint it drives (N for lengths,
N m^2 for curvatures).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp


def _time(t):
    return jnp.asarray(t, jnp.result_type(t, float))


def sinusoid(amplitude, period, phase=0.0, offset=0.0):
    """`offset + amplitude sin(2 pi t / period + phase)`; `period` in s, `phase` in rad."""
    if not period > 0:
        raise ValueError(f"sinusoid: period must be positive, got {period}")

    def signal(t, q=None, qd=None):
        return offset + amplitude * jnp.sin(2 * jnp.pi * _time(t) / period + phase)

    return signal


def step(amplitude, t_step=0.0, offset=0.0):
    """`offset` before `t_step` (s), `offset + amplitude` from `t_step` on."""

    def signal(t, q=None, qd=None):
        return offset + jnp.where(_time(t) >= t_step, amplitude, 0.0)

    return signal


def multisine(amplitudes, frequencies, phases=None):
    """`sum_k a_k sin(2 pi f_k t + phi_k)`; frequencies in Hz, phases in rad (default 0)."""
    a = jnp.atleast_1d(jnp.asarray(amplitudes, float))
    f = jnp.atleast_1d(jnp.asarray(frequencies, float))
    phi = jnp.zeros_like(f) if phases is None else jnp.atleast_1d(jnp.asarray(phases, float))
    if not (a.shape == f.shape == phi.shape):
        raise ValueError(
            f"multisine: amplitudes, frequencies and phases need one value each per tone, "
            f"got shapes {a.shape}, {f.shape}, {phi.shape}"
        )

    def signal(t, q=None, qd=None):
        t = _time(t)
        return jnp.sum(a.astype(t.dtype) * jnp.sin(2 * jnp.pi * f.astype(t.dtype) * t + phi.astype(t.dtype)))

    return signal


def chirp(amplitude, f0, f1, duration, t_start=0.0):
    """Linear chirp `amplitude sin(2 pi (f0 u + (f1 - f0) u^2 / (2 duration)))`, `u = t - t_start`,
    sweeping `f0` to `f1` Hz over `duration` s; zero before `t_start` and after the sweep."""
    if not duration > 0:
        raise ValueError(f"chirp: duration must be positive, got {duration}")
    if f0 < 0 or f1 < 0:
        raise ValueError(f"chirp: frequencies must be >= 0 Hz, got f0 = {f0}, f1 = {f1}")

    def signal(t, q=None, qd=None):
        u = _time(t) - t_start
        value = amplitude * jnp.sin(2 * jnp.pi * (f0 * u + 0.5 * (f1 - f0) * u * u / duration))
        return jnp.where((u >= 0) & (u <= duration), value, 0.0)

    return signal


def add(*signals):
    """The sum of signals or inputs of `(t, q, qd)` (same output shape, or broadcastable)."""
    if not signals:
        raise ValueError("add: give at least one signal")

    def total(t, q=None, qd=None):
        out = signals[0](t, q, qd)
        for s in signals[1:]:
            out = out + s(t, q, qd)
        return out

    return total


def on_joint(signal, joint, n_joints):
    """Place a scalar `signal` on joint `joint` (0-based) of a `(n_joints,)` force vector."""
    if not 0 <= int(joint) < int(n_joints):
        raise ValueError(f"on_joint: joint must be in 0..{n_joints - 1}, got {joint}")

    def tau(t, q=None, qd=None):
        value = jnp.asarray(signal(t, q, qd))
        return jnp.zeros(n_joints, value.dtype).at[joint].set(value)

    return tau


def stack(signals):
    """A `(len(signals),)` force vector from one scalar signal per joint (None for zero)."""

    def tau(t, q=None, qd=None):
        zero = jnp.zeros((), _time(t).dtype)
        return jnp.stack([zero if s is None else jnp.asarray(s(t, q, qd), zero.dtype) for s in signals])

    return tau


def reference_derivatives(desired, t):
    """`(q_d, qd_d, qdd_d)` at time `t` from `desired(t)`, which returns either that
    triple or `q_d` alone (then the rates come from forward-mode autodiff in t)."""
    out = desired(t)
    if isinstance(out, (tuple, list)):
        if len(out) != 3:
            raise ValueError(f"desired(t) must return q_d or (q_d, qd_d, qdd_d), got {len(out)} values")
        return tuple(jnp.asarray(x) for x in out)
    t = _time(t)

    def rate(s):
        return jax.jvp(desired, (s,), (jnp.ones_like(s),))

    (q_d, qd_d), (_, qdd_d) = jax.jvp(rate, (t,), (jnp.ones_like(t),))
    return q_d, qd_d, qdd_d


def tracking_error(desired, trajectory):
    """`(e, e_dot) = (q_d - q, qd_d - qd)` at a trajectory's samples, each `(T, 2N)`;
    `desired` as for `ComputedTorque`."""
    q_d, qd_d, _ = jax.vmap(lambda t: reference_derivatives(desired, t))(trajectory.t)
    return q_d - trajectory.q, qd_d - trajectory.qd


def _apply_gain(gain, e):
    return gain @ e if gain.ndim == 2 else gain * e


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)  # hashed by identity, so jax.jit(controller) works
class ComputedTorque:
    """Computed-torque tracking, the paper's eq. (36): `tau = M(q)(qdd_d + Kv e' + Kp e) + N(q, qd)`,
    `e = q_d - q`, with `M`, `N` from `model.dynamics_terms` (N includes damping).

    **Arguments:**
    - `model`, `params`: the controller's model of the arm (equal to the plant's for
      exact linearisation).
    - `desired`: `t -> q_d` `(2N,)`, or `t -> (q_d, qd_d, qdd_d)`.
    - `Kp`, `Kv`: gains in 1/s^2 and 1/s, scalars, `(2N,)` diagonals or `(2N, 2N)` matrices.

    A pytree (the gains and params are leaves), callable as `tau(t, q, qd)`.
    """

    model: object = dataclasses.field(metadata={"static": True})
    params: object
    desired: Callable = dataclasses.field(metadata={"static": True})
    Kp: jax.Array
    Kv: jax.Array

    def __post_init__(self):
        n = 2 * self.model.n_sections
        for name in ("Kp", "Kv"):
            gain = getattr(self, name)
            if isinstance(gain, (int, float, list, tuple)):
                gain = jnp.asarray(gain, float)
                object.__setattr__(self, name, gain)
            # JAX's tree operations rebuild the class with placeholder leaves: check arrays only.
            shape = getattr(gain, "shape", None)
            if shape is not None and shape not in ((), (n,), (n, n)):
                raise ValueError(
                    f"ComputedTorque: {name} must be a scalar, ({n},) or ({n}, {n}), got shape {shape}"
                )

    def __call__(self, t, q, qd):
        q_d, qd_d, qdd_d = reference_derivatives(self.desired, t)
        M, N = self.model.dynamics_terms(self.params, q, qd)
        v = qdd_d + _apply_gain(jnp.asarray(self.Kv), qd_d - qd) + _apply_gain(jnp.asarray(self.Kp), q_d - q)
        return M @ v + N
