"""`montecarlo`: many rollouts under sampled parameters, states and inputs, streamed in
chunks, sharded over the local devices and split over JAX processes.

A run is a short composition of named steps, each handing a typed value to the next:
`_sampler` (`Sampler`: what sample i is drawn from) -> `_plan` (`RunPlan`: batch, units,
chunks, devices) -> `_compile` (the sharded call: first unit -> `Rollouts`) ->
`_open_folder` (`RunFolder` and a saved state to resume) -> `_pilot` (histogram edges) ->
`_run_chunks` (the chunk loop, checkpoints, progress) -> `_result` (`MonteCarloResult`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsoft.integrate import OK, STATUS_MESSAGES, _step_count, simulate
from jaxsoft.mc import storage
from jaxsoft.mc.progress import Meter, Progress
from jaxsoft.mc.result import CAUSES, Failure, MonteCarloResult
from jaxsoft.mc.sampling import draw_sample, normalize_inputs, normalize_param_dists
from jaxsoft.mc.stats import Accumulator, histogram_edges, quantiles_from_histogram
from jaxsoft.params import _FIELDS, Params

__all__ = ["Failure", "MonteCarloResult", "Progress", "channel_names", "load_trajectories", "montecarlo"]

# Host memory per unit of `batch_size` samples that the automatic batch size aims for.
_UNIT_BYTES = 256 * 2**20
# On CPU the batched rollout vectorises across the batch: throughput grows up to ~1-4k.
_MAX_BATCH = {"cpu": 2048}
_MAX_BATCH_ACCELERATOR = 8192
_MAX_FAILED_LISTED = 20
# Samples whose range sets the histogram edges.
_PILOT_SAMPLES = 256


def channel_names(n_sections):
    n = range(1, n_sections + 1)
    return tuple([f"d{i}" for i in n] + [f"kappa{i}" for i in n] + ["tip_x", "tip_z"])


@dataclasses.dataclass(frozen=True)
class Sampler:
    """What sample i is drawn from (`draw_sample` with `fold_in(key, i)`): the nominal
    `base_params`, `q0`, `qd0` `(2N,)`, their distributions, the inputs and the dtype."""

    key: jax.Array
    base_params: Params
    dists: list
    q0: jax.Array
    qd0: jax.Array
    q0_dist: object
    qd0_dist: object
    input_fn: Callable
    dtype: np.dtype

    def draw(self, index):
        """`(params, q0, qd0, inputs)` of sample `index`."""
        return draw_sample(
            self.key, index, self.base_params, self.dists, self.q0, self.qd0, self.q0_dist, self.qd0_dist,
            self.input_fn, self.dtype,
        )  # fmt: skip


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Rollouts:
    """A batch of B rollouts: `q` `(B, T, 2N)`, `tip` `(B, T, 2)` (x, z, m), status `code`,
    first failed `step` and its `time` (s) `(B,)`, the sampled `params` (`Params` of `(B, ...)`
    arrays) and, when trajectories are stored, `qd`, `tau` `(B, T, 2N)` (else None)."""

    q: jax.Array
    tip: jax.Array
    code: jax.Array
    step: jax.Array
    time: jax.Array
    params: Params
    qd: jax.Array | None = None
    tau: jax.Array | None = None

    def rows(self, rows):
        return jax.tree_util.tree_map(lambda a: a[rows], self)

    def channels(self):
        """`(B, T, C)`: the joints, then the tip (the channels of `channel_names`)."""
        return np.concatenate([self.q, self.tip], axis=-1)

    def file_arrays(self):
        """The arrays of a trajectory file (`jaxsoft.mc.storage`): `q`, `tip`, `code`, `step`,
        `time`, `param_<field>`, and `qd`, `tau` if stored."""
        arrays = {"q": self.q, "tip": self.tip, "code": self.code, "step": self.step, "time": self.time}
        arrays |= {f"param_{name}": getattr(self.params, name) for name in _FIELDS}
        return arrays | ({"qd": self.qd, "tau": self.tau} if self.qd is not None else {})


@dataclasses.dataclass(frozen=True)
class RunPlan:
    """How the samples are cut: unit u is samples `[u B, (u + 1) B)` (`B = batch_size`, the
    compiled batch per device); a call runs `n_devices` consecutive units, one per device; a
    chunk (`chunk_size` samples, a multiple of B) is the unit of checkpointing; this process
    runs chunks `my_chunks` of `n_chunks`."""

    n_samples: int
    batch_size: int
    chunk_size: int
    devices: tuple
    process: int
    n_processes: int

    @property
    def n_devices(self):
        return len(self.devices)

    @property
    def platform(self):
        return self.devices[0].platform

    @property
    def units_per_chunk(self):
        return self.chunk_size // self.batch_size

    @property
    def n_units(self):
        return math.ceil(self.n_samples / self.batch_size)

    @property
    def n_chunks(self):
        return math.ceil(self.n_units / self.units_per_chunk)

    @property
    def my_chunks(self):
        share = lambda p: p * self.n_chunks // self.n_processes
        return range(share(self.process), share(self.process + 1))

    def samples_in(self, chunks):
        """How many samples chunks `chunks` (a range) hold."""
        return max(0, min(self.n_samples, chunks.stop * self.chunk_size) - chunks.start * self.chunk_size)

    def calls(self, chunk):
        """The first unit of each call that chunk `chunk` needs."""
        first = chunk * self.units_per_chunk
        return range(first, min(first + self.units_per_chunk, self.n_units), self.n_devices)

    def units(self, call_first, stop=None):
        """`(unit, rows)` for the units of the call at `call_first` before unit `stop`
        (default: all that exist): its rows of the call's outputs."""
        stop = self.n_units if stop is None else min(stop, self.n_units)
        b = self.batch_size
        return [
            (u, slice((u - call_first) * b, (u - call_first) * b + min(b, self.n_samples - u * b)))
            for u in range(call_first, min(call_first + self.n_devices, stop))
        ]


def _positive_int(value, name):
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _auto_batch(n_samples, n_saves, n_channels, n_joints, itemsize, platform, n_devices=1):
    # Device: q, qd, tau and the state per saved sample; host: the outputs and their channels
    # (float64 temporaries come in blocks of a fixed size, `stats.BLOCK`). A run smaller than
    # one call over every device gets a batch that just covers it (no idle rollouts).
    per_sample = n_saves * (4 * n_joints * itemsize + 2 * n_channels * itemsize)
    cap = _MAX_BATCH.get(platform, _MAX_BATCH_ACCELERATOR)
    return int(max(1, min(cap, _UNIT_BYTES // per_sample, math.ceil(n_samples / n_devices))))


def _sampler(model, base_params, seed, param_dists, q0, qd0, q0_dist, qd0_dist, inputs, dtype):
    """Step 1: the checked, dtype-converted sampling arguments."""
    model.check_params(base_params)
    n, n_joints = model.n_sections, 2 * model.n_sections
    if dtype is None:
        dtype = jnp.asarray(q0).dtype if q0 is not None else jnp.asarray(base_params.kb).dtype
    dtype = jnp.dtype(dtype)
    base_params = base_params.astype(dtype)
    q0 = (
        jnp.concatenate([base_params.rest_length, jnp.zeros(n, dtype)])
        if q0 is None
        else jnp.asarray(q0, dtype)
    )
    qd0 = jnp.zeros(n_joints, dtype) if qd0 is None else jnp.asarray(qd0, dtype)
    if q0.shape != (n_joints,) or qd0.shape != (n_joints,):
        raise ValueError(f"q0 and qd0 must have shape ({n_joints},), got {q0.shape} and {qd0.shape}")
    dists, input_fn = normalize_param_dists(param_dists), normalize_inputs(inputs)
    key = jax.random.key(int(seed))
    return Sampler(key, base_params, dists, q0, qd0, q0_dist, qd0_dist, input_fn, dtype)


def _plan(model, n_samples, n_times, dtype, batch_size, chunk_size):
    """Step 2: batch size (default: from memory), chunks, devices and this process's share."""
    devices = tuple(jax.local_devices())
    n_joints = 2 * model.n_sections
    if batch_size is None:
        batch_size = _auto_batch(
            n_samples, n_times, n_joints + 2, n_joints, dtype.itemsize, devices[0].platform, len(devices)
        )
    batch_size = _positive_int(batch_size, "batch_size")
    chunk_size = len(devices) * batch_size if chunk_size is None else _positive_int(chunk_size, "chunk_size")
    if chunk_size % batch_size:
        raise ValueError(f"chunk_size ({chunk_size}) must be a multiple of batch_size ({batch_size})")
    return RunPlan(n_samples, batch_size, chunk_size, devices, jax.process_index(), jax.process_count())


# A call's horizon is cut into windows (compiled once, each continuing the last bitwise, see
# `simulate(step0=)`) so that a long call reports progress: about this many, when the
# number of saved intervals has a divisor near it.
_WINDOWS = (8, 64)


def window_count(n_saves):
    """Windows per horizon: the smallest divisor of `n_saves` in `_WINDOWS`' range, else 1."""
    return next((w for w in range(_WINDOWS[0], _WINDOWS[1] + 1) if n_saves % w == 0), 1)


def _compile(model, sampler, plan, *, dt, t1, save_every, store_trajectories):
    """Step 3: `start(first_unit, advance)`: runs the rollouts of units `[first_unit,
    first_unit + n_devices)`, one unit per device, window by window of the horizon
    (`advance(fraction)` after each), and returns their `Rollouts` (host arrays)."""
    n_saves = _step_count(dt, t1, save_every)[1]
    n_windows = window_count(n_saves)
    window_steps = n_saves // n_windows * save_every
    n = 2 * model.n_sections

    def window(index, first, y, code, step, time, step0):
        params, q_init, qd_init, inputs = sampler.draw(index)
        q0, qd0 = jnp.where(first, q_init, y[:n]), jnp.where(first, qd_init, y[n:])
        traj = simulate(
            model, params, q0, qd0, inputs, dt=dt, t1=window_steps * dt, save_every=save_every,
            step0=step0, batched=True,
        )  # fmt: skip
        tip = jax.vmap(lambda q: model.backbone(q, 1.0))(traj.q)
        stored = {"qd": traj.qd, "tau": traj.tau} if store_trajectories else {}
        status, earlier = traj.status, code != OK  # a failure in an earlier window stays the first
        code, step, time = (jnp.where(earlier, a, b) for a, b in zip((code, step, time), status))
        rollouts = Rollouts(traj.q, tip, code, step, time, params, **stored)
        return rollouts, jnp.concatenate([traj.q[-1], traj.qd[-1]])

    sharding = NamedSharding(Mesh(np.array(plan.devices), ("batch",)), PartitionSpec("batch"))
    call = jax.jit(jax.vmap(window, (0, None, 0, 0, 0, 0, None)), in_shardings=(sharding, None, sharding,
                   sharding, sharding, sharding, None), out_shardings=sharding)  # fmt: skip
    per_call = plan.n_devices * plan.batch_size

    def start(first_unit, advance=lambda fraction: None):
        indices = jax.device_put(first_unit * plan.batch_size + np.arange(per_call, dtype=np.int32), sharding)
        dtype = sampler.dtype
        y = jax.device_put(np.zeros((per_call, 2 * n), dtype), sharding)
        code, step = (jax.device_put(np.full(per_call, v, np.int32), sharding) for v in (OK, -1))
        time = jax.device_put(np.full(per_call, np.nan, dtype), sharding)
        pieces = []
        for w in range(n_windows):
            rollouts, y = call(indices, w == 0, y, code, step, time, np.int32(w * window_steps))
            code, step, time = rollouts.code, rollouts.step, rollouts.time
            host = jax.tree_util.tree_map(np.asarray, rollouts)
            pieces.append(host if w == 0 else _later_window(host))
            advance((w + 1) / n_windows)
        return _joined(pieces)

    return start


def _later_window(rollouts):
    """A later window's `Rollouts` without its first sample (the last of the window before)."""
    cut = {
        name: getattr(rollouts, name)[:, 1:]
        for name in ("q", "tip", "qd", "tau")
        if getattr(rollouts, name) is not None
    }
    return dataclasses.replace(rollouts, **cut)


def _joined(pieces):
    """The `Rollouts` of consecutive windows as one: samples joined in time, the status and
    params of the last window (which carries the first failure)."""
    joined = {
        name: np.concatenate([getattr(p, name) for p in pieces], axis=1)
        for name in ("q", "tip", "qd", "tau")
        if getattr(pieces[0], name) is not None
    }
    return dataclasses.replace(pieces[-1], **joined)


def _fetch(start, first_unit, meter, n_rollouts=0):
    """The `Rollouts` of the call at `first_unit` (reporting progress meanwhile, its
    `n_rollouts` of this process's chunks counted by window)."""
    return meter.run(lambda: start(first_unit, meter.advance), n_rollouts)


def _describe(value):
    if value is None or isinstance(value, (int, float, str, bool)):
        return value
    if isinstance(value, (np.ndarray, jax.Array)):
        return np.asarray(value, float).tolist()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {"type": type(value).__name__} | {
            f.name: _describe(getattr(value, f.name)) for f in dataclasses.fields(value)
        }
    if isinstance(value, dict):
        return {str(k): _describe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_describe(v) for v in value]
    return getattr(value, "__qualname__", type(value).__name__)


@dataclasses.dataclass(frozen=True)
class RunFolder:
    """The run folder of a run (see `jaxsoft.mc.storage`): this process's `state_file`, the
    run's `fingerprint` (what a resume must match) and whether trajectories are stored."""

    out: Path
    state_file: Path
    fingerprint: dict
    store_trajectories: bool

    def save_chunk(self, chunk, parts, t):
        """Chunk `chunk`'s trajectories from `parts`: `(indices, Rollouts)` on the host."""
        arrays = [{"index": index} | rollouts.file_arrays() for index, rollouts in parts]
        merged = {name: np.concatenate([a[name] for a in arrays]) for name in arrays[0]}
        storage.save_npz(storage.trajectory_path(self.out, chunk), merged | {"t": t})

    def save_state(self, acc, done):
        storage.save_state(self.state_file, self.fingerprint, acc.state() | {"done": done})


def _open_folder(out, plan, fingerprint, *, resume, overwrite, store_trajectories):
    """Step 4: the `RunFolder` (None without `out`) and the saved state to resume from (None
    for a fresh run, whose stale files are removed)."""
    if out is None:
        return None, None
    folder = RunFolder(Path(out), storage.state_path(out, plan.process, plan.n_processes), fingerprint,
                       bool(store_trajectories))  # fmt: skip
    previous = sorted(folder.out.glob("state_p*of*.npz"))
    if previous and not (resume or overwrite):
        raise FileExistsError(
            f"{out} holds a Monte-Carlo run: resume it, or choose another folder, or overwrite"
        )
    saved = None
    if resume and previous:
        if not any(p.name.endswith(f"of{plan.n_processes}.npz") for p in previous):
            raise ValueError(
                f"{out}: cannot resume, the run used another number of processes ({previous[0].name})"
            )
        if folder.state_file.exists():
            saved = storage.load_state(folder.state_file, fingerprint)
    if saved is None and plan.process == 0:
        storage.remove_stale(out, plan.n_chunks, plan.n_processes, keep_trajectories=store_trajectories)
    return folder, saved


def _pilot(start, plan, n_bins, meter):
    """Step 5: histogram edges from the first samples (the same on every process and device
    count), and the calls this process would make anyway, kept for its chunks."""
    # The first unit of each call of this process's chunks -> the end of that call's chunk.
    planned = {c: plan.calls(k).stop for k in plan.my_chunks for c in plan.calls(k)}
    n_pilot = min(plan.n_samples, max(plan.batch_size, _PILOT_SAMPLES))
    pilot, cached = [], {}
    for call_first in range(0, math.ceil(n_pilot / plan.batch_size), plan.n_devices):
        mine = (
            sum(r.stop - r.start for _, r in plan.units(call_first, planned[call_first]))
            if call_first in planned
            else 0
        )
        rollouts = _fetch(start, call_first, meter, mine)
        rows = slice(0, min(plan.n_devices * plan.batch_size, n_pilot - call_first * plan.batch_size))
        ok = rollouts.code[rows] == OK
        pilot.append(rollouts.rows(rows).channels()[ok].astype(np.float64))
        if call_first in planned:
            cached[call_first] = rollouts
            units = plan.units(call_first, planned[call_first])
            meter.call_done(sum(r.stop - r.start for _, r in units), report=False)
    lo, hi = histogram_edges(np.concatenate(pilot), n_bins)
    return Accumulator(lo, hi, n_bins, len(STATUS_MESSAGES), _MAX_FAILED_LISTED), cached


def _run_chunks(start, plan, acc, done, cached, folder, meter, t):
    """Step 6: this process's chunks from the `done`-th on, each call's units added to `acc`
    in unit order, the chunk's trajectories and then the state saved after each chunk."""
    for chunk in plan.my_chunks[done:]:
        calls, parts = plan.calls(chunk), []
        for call_first in calls:
            fresh = call_first not in cached
            units = plan.units(call_first, calls.stop)
            n_rollouts = sum(r.stop - r.start for _, r in units)
            rollouts = cached.pop(call_first) if not fresh else _fetch(start, call_first, meter, n_rollouts)
            for unit, rows in units:
                part = rollouts.rows(rows)
                index = unit * plan.batch_size + np.arange(rows.stop - rows.start)
                acc.add(unit, index, part.channels(), part.code, OK, part.step, part.time)
                if folder is not None and folder.store_trajectories:
                    parts.append((index, part))
            if fresh:
                meter.call_done(n_rollouts, report=call_first != calls[-1])
            del rollouts, part  # free this call's host copies before the next call returns
        if parts:
            folder.save_chunk(chunk, parts, t)
        if folder is not None:
            folder.save_state(acc, chunk - plan.my_chunks.start + 1)
        meter.chunk_done()
    return acc


def _result(acc, plan, t, channels, quantiles, settings):
    """Step 7: every process's accumulator combined, and the statistics it holds."""
    acc = acc.combined(lambda array: _gather(array, plan.n_processes), plan.n_processes)
    total = acc.tree.total(acc.lo.shape)
    lo, hi, counts, vmin, vmax, n_bins = acc.lo, acc.hi, acc.counts, acc.vmin, acc.vmax, acc.n_bins
    std = np.sqrt(total.m2 / (total.n - 1)) if total.n > 1 else np.full_like(total.m2, np.nan)
    mean = total.mean if total.n > 0 else np.full_like(total.mean, np.nan)
    frac = np.arange(n_bins + 1) / n_bins
    final_edges = np.concatenate(
        [np.minimum(vmin[-1], lo[-1])[:, None], lo[-1][:, None] + (hi[-1] - lo[-1])[:, None] * frac,
         np.maximum(vmax[-1], hi[-1])[:, None]], axis=1,
    )  # fmt: skip
    first_failures = tuple(
        Failure(int(i), CAUSES[int(code)], int(step), float(time))
        for i, code, step, time in zip(acc.failed, acc.failed_code, acc.failed_step, acc.failed_time)
    )
    return MonteCarloResult(
        t=t,
        channels=channels,
        n_samples=plan.n_samples,
        n_ok=int(total.n),
        failures={name: int(acc.codes[code]) for code, name in CAUSES.items()},
        failed_samples=tuple(int(i) for i in acc.failed),
        mean=mean,
        std=std,
        min=np.where(np.isfinite(vmin), vmin, np.nan),
        max=np.where(np.isfinite(vmax), vmax, np.nan),
        quantiles=quantiles,
        quantile_values=quantiles_from_histogram(counts, lo, hi, vmin, vmax, quantiles),
        bin_width=(hi - lo) / n_bins,
        hist_lo=lo,
        hist_hi=hi,
        final_counts=counts[-1],
        final_edges=final_edges,
        settings=settings,
        first_failures=first_failures,
    )


def _gather(array, n_processes):
    """`(P, ...)` stack of each process's `array` (bit-exact for float64 and int64)."""
    from jax.experimental import multihost_utils

    array = np.ascontiguousarray(array)
    # process_allgather would cast 64-bit types to 32 bits without jax_enable_x64.
    gathered = np.asarray(multihost_utils.process_allgather(array.view(np.uint32)))
    return gathered.view(array.dtype).reshape((n_processes,) + array.shape)


def montecarlo(
    model,
    base_params,
    *,
    n_samples,
    dt,
    t1,
    seed=0,
    param_dists=None,
    q0=None,
    qd0=None,
    q0_dist=None,
    qd0_dist=None,
    inputs=None,
    save_every=1,
    batch_size=None,
    chunk_size=None,
    quantiles=(0.05, 0.25, 0.5, 0.75, 0.95),
    n_bins=512,
    out=None,
    store_trajectories=False,
    resume=False,
    overwrite=False,
    progress=None,
    dtype=None,
    describe=None,
) -> MonteCarloResult:
    """Roll out `n_samples` sampled arms with `simulate` and return streamed statistics.

    **Arguments:**
    - `model`, `base_params`: the arm and its nominal `Params`.
    - `param_dists`: `{field: distribution}` (`Normal`, `LogNormal`, `Uniform`, `Fixed`,
      or a TOML-style dict), a `Posterior` (fitted covariance), or a list of these.
    - `q0`, `qd0`: nominal initial state `(2N,)` (default: rest lengths, zero curvature,
      at rest); `q0_dist`, `qd0_dist`: distributions around them (None: fixed).
    - `inputs`: anything `simulate` accepts (shared by all samples), `tau(t, q, qd, params)`
      using the sample's params, or `PerSample(fn)` with `fn(key, params) -> inputs`
      (e.g. a `ComputedTorque` built from the sample's params).
    - `dt`, `t1`, `save_every`: as for `simulate`; statistics are per saved time.
    - `seed`: sample i is drawn from `fold_in(key(seed), i)`.
    - `batch_size`: rollouts per device per call, the compiled shape (default: from
      memory, at most 2048 on CPU); `chunk_size`: samples per checkpoint, a multiple of
      `batch_size` (default: one call over every local device). Statistics are bitwise
      the same for any chunk size, device count and process count at a given batch size.
    - `quantiles`, `n_bins`: levels to estimate and histogram bins per time and channel.
    - `out`: run folder (checkpoints, and trajectories if `store_trajectories`); with
      `resume` an interrupted run continues; an existing run is kept unless `overwrite`.
    - `progress`: called with a `Progress` after each compiled call and each chunk, and at
      least every 2 s while a call runs (raising stops the run; a run folder keeps the
      finished chunks).
    - `dtype`: float dtype of the rollouts (default: that of `q0`, else of the params).
    - `describe`: JSON-ready description of what the arguments cannot show (e.g. the
      run file behind a signal), stored with the checkpoints: a resume must match it.

    Under `jax.distributed`, each process takes a contiguous share of the chunks on its
    own devices and every process returns the combined result.
    """
    n_samples = _positive_int(n_samples, "n_samples")
    sampler = _sampler(model, base_params, seed, param_dists, q0, qd0, q0_dist, qd0_dist, inputs, dtype)
    dtype = sampler.dtype
    quantiles = tuple(float(q) for q in quantiles)
    if not all(0.0 <= q <= 1.0 for q in quantiles):
        raise ValueError(f"quantiles must lie in [0, 1], got {quantiles}")
    n_bins = _positive_int(n_bins, "n_bins")
    if (store_trajectories or resume) and out is None:
        raise ValueError("store_trajectories and resume need a run folder: give out=DIR")
    n_times = _step_count(dt, t1, save_every)[1] + 1  # validates dt, t1 and save_every
    t = np.asarray(jnp.arange(n_times, dtype=dtype) * jnp.asarray(dt * save_every, dtype), float)
    plan = _plan(model, n_samples, n_times, dtype, batch_size, chunk_size)
    start = _compile(
        model, sampler, plan, dt=dt, t1=t1, save_every=save_every, store_trajectories=store_trajectories
    )

    fingerprint = {
        "n_samples": n_samples, "seed": int(seed), "dt": float(dt), "t1": float(t1), "save_every": int(save_every),
        "batch_size": plan.batch_size, "chunk_size": plan.chunk_size, "n_bins": n_bins, "dtype": dtype.name,
        "model": repr(model), "base_params": _describe({f: getattr(sampler.base_params, f) for f in _FIELDS}),
        "param_dists": _describe(param_dists), "q0": _describe(sampler.q0), "qd0": _describe(sampler.qd0),
        "q0_dist": _describe(q0_dist), "qd0_dist": _describe(qd0_dist), "inputs": _describe(inputs),
        "store_trajectories": bool(store_trajectories), "n_processes": plan.n_processes, "describe": _describe(describe),
    }  # fmt: skip
    folder, saved = _open_folder(
        out, plan, fingerprint, resume=resume, overwrite=overwrite, store_trajectories=store_trajectories
    )
    done = 0 if saved is None else int(saved["done"])
    mine = plan.my_chunks
    meter = Meter(progress, len(mine), plan.samples_in(mine), done, plan.samples_in(mine[:done]))
    if saved is None:
        acc, cached = _pilot(start, plan, n_bins, meter)
    else:
        acc, cached = Accumulator.from_state(saved, _MAX_FAILED_LISTED), {}
    acc = _run_chunks(start, plan, acc, done, cached, folder, meter, t)
    settings = {
        "seed": int(seed), "dt": float(dt), "t1": float(t1), "save_every": int(save_every), "dtype": dtype.name,
        "batch_size": plan.batch_size, "chunk_size": plan.chunk_size, "n_chunks": plan.n_chunks, "n_bins": n_bins,
        "n_devices": plan.n_devices, "n_processes": plan.n_processes, "platform": plan.platform,
        "model": repr(model),
    }  # fmt: skip
    return _result(acc, plan, t, channel_names(model.n_sections), quantiles, settings)


def load_trajectories(out):
    """Stored rollouts of a run folder (see `jaxsoft.mc.storage`)."""
    return storage.load_trajectories(Path(out))
