"""Inputs of a rollout: generalized forces as functions `tau(t, q, qd)`, tables of samples."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class InputTable:
    """Generalized forces sampled at times `t` `(K,)` s, values `tau` `(K, 2N)`.

    `interpolation` is `"linear"` (default) or `"zoh"` (zero-order hold: the last
    sample at or before t). Outside `[t[0], t[-1]]` the end values are held.
    """

    t: jax.Array
    tau: jax.Array
    interpolation: str = dataclasses.field(default="linear", metadata={"static": True})

    def __post_init__(self):
        if self.interpolation not in ("linear", "zoh"):
            raise ValueError(
                f"InputTable.interpolation must be 'linear' or 'zoh', got {self.interpolation!r}"
            )

    def __call__(self, t, q=None, qd=None):
        if self.interpolation == "linear":
            return jax.vmap(lambda column: jnp.interp(t, self.t, column), out_axes=-1)(self.tau.T)
        index = jnp.clip(jnp.searchsorted(self.t, t, side="right") - 1, 0, self.t.shape[0] - 1)
        return self.tau[index]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SampledInputs:
    """Generalized forces `tau` `(K, 2N)` sampled every `dt` s from `t0` s, linear in
    between, end values held outside: `InputTable(t0 + k dt, tau)` evaluated by index
    arithmetic instead of a search (what logs and arrays of samples are)."""

    tau: jax.Array
    dt: jax.Array
    t0: jax.Array = 0.0

    def __call__(self, t, q=None, qd=None):
        position = jnp.clip((t - self.t0) / self.dt, 0, self.tau.shape[0] - 1)
        index = jnp.clip(jnp.floor(position).astype(jnp.int32), 0, max(self.tau.shape[0] - 2, 0))
        after = jnp.minimum(index + 1, self.tau.shape[0] - 1)
        fraction = (position - index).astype(self.tau.dtype)
        return self.tau[index] + fraction * (self.tau[after] - self.tau[index])


def as_input_function(inputs, n_joints, dt, dtype, t0=0.0) -> Callable:
    """Normalise `inputs` to a function `tau(t, q, qd)`.

    Accepts None (no input), a callable `(t, q, qd) -> (2N,)` (a controller or a
    signal), an `InputTable`, or an array `(K, 2N)` of samples at `t = t0 + k dt`
    (linear interpolation, end values held).
    """
    if inputs is None:
        return lambda t, q, qd: jnp.zeros(n_joints, dtype)
    if callable(inputs):
        return inputs
    table = jnp.asarray(inputs, dtype)
    if table.ndim != 2 or table.shape[1] != n_joints:
        raise ValueError(f"inputs: expected an array of shape (K, {n_joints}), got {table.shape}")
    return SampledInputs(table, jnp.asarray(dt, dtype), jnp.asarray(t0, dtype))
