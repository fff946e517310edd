"""The data of multiple shooting: logs cut into segments, and their placement on devices."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsoft.identify.smoothing import smoothed_states


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Segments:
    """Stacked segments of one or more logs (all with the same sampling step).

    `tau` `(S, L, 2N)` inputs and `q` `(S, L, 2N)` measured joints at the samples;
    `weight` `(S, 2N)` 1/noise std; `y0` `(S, 4N)` initial states from the smoothed data;
    `dt` sampling step, s; `log_index`, `start` `(S,)` (static): the log and first sample
    of each segment.
    """

    tau: jax.Array
    q: jax.Array
    weight: jax.Array
    y0: jax.Array
    dt: jax.Array
    log_index: tuple = dataclasses.field(metadata={"static": True})
    start: tuple = dataclasses.field(metadata={"static": True})

    @property
    def length(self) -> int:
        return self.q.shape[1]

    @property
    def count(self) -> int:
        return self.q.shape[0]


def make_segments(logs, length, noise_std, window_s=0.05, span=None):
    """Cut `logs` into segments of `length` samples (the remainder at the end of each log
    is dropped). `noise_std`: list of `(2N,)` per log. `span`: optional `(start, stop)`
    sample range used in every log (for a held-out part)."""
    dt = logs[0].dt
    for log in logs:
        if abs(log.dt - dt) > 1e-9 * dt:
            raise ValueError(
                f"logs fitted jointly need one sampling step: {logs[0].source} has {dt} s, {log.source} {log.dt} s"
            )
    taus, qs, weights, y0s, index, starts = [], [], [], [], [], []
    for i, log in enumerate(logs):
        q_s, qd_s, _ = smoothed_states(log.q, dt, window_s)
        lo, hi = (0, log.t.shape[0]) if span is None else span
        for k in range(lo, hi - length + 1, length):
            taus.append(log.tau[k : k + length])
            qs.append(log.q[k : k + length])
            weights.append(1.0 / noise_std[i])
            y0s.append(np.concatenate([q_s[k], qd_s[k]]))
            index.append(i)
            starts.append(k)
    if not qs:
        raise ValueError(f"the logs are shorter than one segment of {length} samples")
    return Segments(
        tau=jnp.asarray(np.stack(taus)),
        q=jnp.asarray(np.stack(qs)),
        weight=jnp.asarray(np.stack(weights)),
        y0=jnp.asarray(np.stack(y0s)),
        dt=jnp.asarray(dt),
        log_index=tuple(index),
        start=tuple(starts),
    )


def spread_over_devices(seg):
    """`(seg, place)`: `seg` padded to a multiple of the local device count with copies of
    its last segment (zero weight: no residual) and sharded along the segment axis, so
    the Gauss-Newton blocks run a share of the rollouts on every device; `place(y0)` does
    the same to initial states `(S, 4N)`. On one device, `seg` itself and `jnp.asarray`."""
    place = segment_placer(seg.count)
    if place is None:
        return seg, jnp.asarray
    pad = -seg.count % len(jax.local_devices())
    padded = dataclasses.replace(
        seg, tau=place(seg.tau), q=place(seg.q), weight=place(seg.weight, 0.0), y0=place(seg.y0),
        log_index=seg.log_index + seg.log_index[-1:] * pad, start=seg.start + seg.start[-1:] * pad,
    )  # fmt: skip
    return padded, place


def segment_placer(count):
    """`place(x, scale=1.0)` for per-segment arrays `x` `(count, ...)`: padded with copies of
    the last entry (times `scale`: 0 gives a padded weight no residual) to a multiple of the
    local device count, and sharded along the first axis. None on one device."""
    devices = jax.local_devices()
    if len(devices) == 1:
        return None
    pad = -count % len(devices)
    sharding = NamedSharding(Mesh(np.array(devices), ("segments",)), PartitionSpec("segments"))

    def place(x, scale=1.0):
        x = jnp.asarray(x)
        last = (scale * x[-1:]).astype(x.dtype)  # integer arrays (segment starts) stay integer
        return jax.device_put(jnp.concatenate([x, jnp.repeat(last, pad, axis=0)]), sharding)

    return place
