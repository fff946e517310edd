"""The data of multiple shooting in observation space: segments of an experiment's
inputs, the frames that fall in each, their start states, and a joint-space log of the
inverted frames for the equation-error start."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.actuation import effective_inputs, generalized_force
from jaxsoft.identify.smoothing import bridged, smoothed_states
from jaxsoft.io import Log


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ObservedSegments:
    """The frames of each segment: `start` `(S,)` its first input sample; `t` `(S, M)` s
    the frames' times from that sample (before the delay); `y`, `weight` `(S, M, K)`
    (padding and unseen samples have weight 0); `length` (static) input samples per segment."""

    start: jax.Array
    t: jax.Array
    y: jax.Array
    weight: jax.Array
    length: int = dataclasses.field(metadata={"static": True})

    @property
    def count(self) -> int:
        return self.t.shape[0]


def cut_segments(run, segment_s, delay=0.0):
    """Segments of `run` (`ObservedRun`) of `segment_s` s of input samples, each sharing
    its last sample with the next one's first; a shorter remainder is covered by one more
    segment ending at the last sample. Each frame (at `t_obs - delay`) belongs to the first
    segment whose span holds it; frames outside the inputs are left out.
    **Returns:** `ObservedSegments`; `ValueError` if no frame falls in a segment."""
    n_u, dt = int(run.u.shape[0]), float(run.dt_u)
    length = int(min(max(2, round(segment_s / dt) + 1), n_u))
    starts = list(range(0, n_u - length + 1, length - 1))
    if starts[-1] + length < n_u:
        starts.append(n_u - length)
    t = np.asarray(run.t_obs) - delay
    taken = np.zeros(t.shape[0], bool)
    frames = []
    for k, start in enumerate(starts):
        t0, t1 = start * dt, (start + length - 1) * dt
        last = k == len(starts) - 1
        inside = ~taken & (t >= t0 - 1e-9 * dt) & ((t <= t1 + 1e-9 * dt) if last else (t < t1))
        taken |= inside
        frames.append(np.flatnonzero(inside))
    width = max(len(f) for f in frames)
    if width == 0:
        raise ValueError("fit_experiment: no observation falls within the inputs' time span")
    S, K = len(starts), run.y.shape[1]
    times, y, weight = np.zeros((S, width)), np.zeros((S, width, K)), np.zeros((S, width, K))
    for s, (start, f) in enumerate(zip(starts, frames)):
        times[s, : len(f)] = np.asarray(run.t_obs)[f] - start * dt
        y[s, : len(f)] = np.asarray(run.y)[f]
        weight[s, : len(f)] = np.asarray(run.weight)[f]
    return ObservedSegments(
        jnp.asarray(starts, jnp.int32), jnp.asarray(times), jnp.asarray(y), jnp.asarray(weight), length
    )


def initial_states(q_frames, t_frames, at_s, window_s=0.05):
    """States `(S, 4N)` at times `at_s` `(S,)` s (each segment's first input sample): the
    per-frame joints `q_frames` `(F, 2N)` at times `t_frames` `(F,)` s (NaN frames bridged),
    Savitzky-Golay smoothed and differentiated at their mean frame step, interpolated."""
    t = np.asarray(t_frames, float)
    q = bridged(q_frames, t)
    q_s, qd_s, _ = smoothed_states(q, float(np.mean(np.diff(t))), window_s)
    columns = np.concatenate([q_s, qd_s], axis=1)
    at = np.asarray(at_s, float)
    return np.stack([np.interp(at, t, columns[:, j]) for j in range(columns.shape[1])], axis=1)


def joint_log(log, inversion, run, channels):
    """The experiment in joint space, for the equation-error start: `(Log, inputs)`, the
    `Log` holding the inverted `q` per frame (NaN where the inversion does not determine
    it: the equation error leaves those frames' windows out) and as `tau` the channels'
    offsets through the actuators, `inputs` `(F, 2N, K)` each channel's generalized force
    at unit gain (its raw input through the lag) at the frame times: `tau + inputs @ gain`
    is the generalized force."""
    n, k = log.n_sections, int(run.u.shape[1])
    t = np.asarray(run.t_obs, float)
    q = inversion.determined_q()
    unit = dataclasses.replace(channels, gain=jnp.ones(k), offset=jnp.zeros(k))
    u = np.asarray(effective_inputs(run.u, run.dt_u, unit))
    t_u = np.arange(u.shape[0]) * float(run.dt_u)
    u_t = np.stack([np.interp(t, t_u, u[:, j]) for j in range(k)], axis=1)
    q = jnp.asarray(q)
    offsets = jnp.broadcast_to(channels.offset, (t.size, k))
    per_channel = jnp.stack(
        [_forces(n, q, jnp.asarray(u_t) * jnp.eye(k)[j][None, :], run.actuators) for j in range(k)], -1
    )
    tau = _forces(n, q, offsets, run.actuators)
    return Log(
        t=t, q=np.asarray(q), tau=np.asarray(tau), qd=None, meta=log.meta, source=log.source
    ), per_channel


@functools.partial(jax.jit, static_argnums=0)
def _forces(n_sections, q, u, actuators):
    return jax.vmap(lambda q_, u_: generalized_force(n_sections, q_, u_, actuators))(q, u)
