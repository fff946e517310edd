"""`montecarlo`: many rollouts under sampled parameters, states and inputs, streamed in
chunks, sharded over the local devices and split over JAX processes."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsoft.integrate import NONFINITE, NONPOSITIVE_LENGTH, OK, STATUS_MESSAGES, _step_count, simulate
from jaxsoft.mc import storage
from jaxsoft.mc.sampling import draw_sample, normalize_inputs, normalize_param_dists
from jaxsoft.mc.stats import Accumulator, histogram_edges, quantiles_from_histogram
from jaxsoft.params import _FIELDS

# Host memory per unit of `batch_size` samples that the automatic batch size aims for.
_UNIT_BYTES = 256 * 2**20
# On CPU the batched rollout vectorises across the batch: throughput grows up to ~1-4k.
_MAX_BATCH = {"cpu": 2048}
_MAX_BATCH_ACCELERATOR = 8192
_MAX_FAILED_LISTED = 20
# Samples whose range sets the histogram edges.
_PILOT_SAMPLES = 256


@dataclasses.dataclass(frozen=True)
class Progress:
    """Passed to the `progress` callback after each chunk (counts are this process's)."""

    chunks_done: int
    n_chunks: int
    samples_done: int
    n_samples: int
    elapsed_s: float
    rollouts_per_s: float
    eta_s: float


@dataclasses.dataclass(frozen=True)
class MonteCarloResult:
    """Statistics of a Monte-Carlo run over the successful rollouts.

    - `t` `(T,)` s; `channels`: names of the C channels (`d1..dN, kappa1..kappaN,
      tip_x, tip_z`); `mean`, `std` (sample std, ddof 1), `min`, `max` `(T, C)`;
    - `quantiles`: levels `(Q,)`, `quantile_values` `(Q, T, C)` (histogram estimates,
      error at most `bin_width` `(T, C)` inside the histogram range `[hist_lo, hist_hi]`
      `(T, C)`, see `jaxsoft.mc.stats`);
    - `final_counts` `(C, n_bins + 2)` and `final_edges` `(C, n_bins + 3)`: the histogram at
      the last time (under/overflow bins bounded by the exact min and max);
    - `n_samples`, `n_ok`, `failures` (`{status name: count}`), `failed_samples` (the
      first failed sample indices), and the run settings.
    """

    t: np.ndarray
    channels: tuple
    n_samples: int
    n_ok: int
    failures: dict
    failed_samples: tuple
    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray
    max: np.ndarray
    quantiles: tuple
    quantile_values: np.ndarray
    bin_width: np.ndarray
    hist_lo: np.ndarray
    hist_hi: np.ndarray
    final_counts: np.ndarray
    final_edges: np.ndarray
    settings: dict

    def quantile(self, level):
        """The estimate `(T, C)` of one of the computed quantile levels."""
        matches = [k for k, q in enumerate(self.quantiles) if abs(q - level) < 1e-12]
        if not matches:
            raise ValueError(f"quantile {level} was not computed (levels: {self.quantiles})")
        return self.quantile_values[matches[0]]

    def summary(self):
        """A JSON-ready dict: counts, settings and the end-of-run statistics per channel."""
        final = {
            name: {
                "mean": float(self.mean[-1, c]),
                "std": float(self.std[-1, c]),
                "min": float(self.min[-1, c]),
                "max": float(self.max[-1, c]),
                "quantiles": {
                    f"{q:g}": float(self.quantile_values[k, -1, c]) for k, q in enumerate(self.quantiles)
                },
                "quantile_error_bound": float(self.bin_width[-1, c]),
            }
            for c, name in enumerate(self.channels)
        }
        return {
            "n_samples": self.n_samples,
            "n_ok": self.n_ok,
            "failures": self.failures,
            "failed_samples": list(self.failed_samples),
            "t1": float(self.t[-1]),
            "final": final,
            "settings": self.settings,
        }

    def arrays(self):
        """The statistics as a dict of arrays (for `np.savez`)."""
        return {
            "t": self.t,
            "channels": np.array(self.channels),
            "mean": self.mean,
            "std": self.std,
            "min": self.min,
            "max": self.max,
            "quantiles": np.array(self.quantiles),
            "quantile_values": self.quantile_values,
            "bin_width": self.bin_width,
            "hist_lo": self.hist_lo,
            "hist_hi": self.hist_hi,
            "final_counts": self.final_counts,
            "final_edges": self.final_edges,
        }


def channel_names(n_sections):
    n = range(1, n_sections + 1)
    return tuple([f"d{i}" for i in n] + [f"kappa{i}" for i in n] + ["tip_x", "tip_z"])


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


def _auto_batch(n_samples, n_saves, n_channels, n_joints, itemsize, platform):
    # Device: q, qd, tau and the state per saved sample; host: the outputs and their channels
    # (float64 temporaries come in blocks of a fixed size, `stats.BLOCK`).
    per_sample = n_saves * (4 * n_joints * itemsize + 2 * n_channels * itemsize)
    cap = _MAX_BATCH.get(platform, _MAX_BATCH_ACCELERATOR)
    return int(max(1, min(cap, _UNIT_BYTES // per_sample, n_samples)))


def _positive_int(value, name):
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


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
    - `progress`: called with a `Progress` after each chunk (raising stops the run; a
      run folder keeps the finished chunks).
    - `dtype`: float dtype of the rollouts (default: that of `q0`, else of the params).
    - `describe`: JSON-ready description of what the arguments cannot show (e.g. the
      run file behind a signal), stored with the checkpoints: a resume must match it.

    Under `jax.distributed`, each process takes a contiguous share of the chunks on its
    own devices and every process returns the combined result.
    """
    n_samples = _positive_int(n_samples, "n_samples")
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
    quantiles = tuple(float(q) for q in quantiles)
    if not all(0.0 <= q <= 1.0 for q in quantiles):
        raise ValueError(f"quantiles must lie in [0, 1], got {quantiles}")
    n_bins = _positive_int(n_bins, "n_bins")
    if (store_trajectories or resume) and out is None:
        raise ValueError("store_trajectories and resume need a run folder: give out=DIR")
    dists = normalize_param_dists(param_dists)
    input_fn = normalize_inputs(inputs)
    key = jax.random.key(int(seed))

    def rollout(index):
        params, q_init, qd_init, sample_inputs = draw_sample(
            key, index, base_params, dists, q0, qd0, q0_dist, qd0_dist, input_fn, dtype
        )
        traj = simulate(model, params, q_init, qd_init, sample_inputs, dt=dt, t1=t1, save_every=save_every, batched=True)
        tip = jax.vmap(lambda q: model.backbone(q, 1.0))(traj.q)
        result = {
            "q": traj.q,
            "tip": tip,
            "code": traj.status.code,
            "step": traj.status.step,
            "time": traj.status.time,
        }
        result |= {f"param_{name}": getattr(params, name) for name in _FIELDS}
        if store_trajectories:
            result |= {"qd": traj.qd, "tau": traj.tau}
        return result

    n_times = _step_count(dt, t1, save_every)[1] + 1  # validates dt, t1 and save_every
    t = np.asarray(jnp.arange(n_times, dtype=dtype) * jnp.asarray(dt * save_every, dtype), float)
    channels = channel_names(n)
    n_channels = len(channels)

    devices = jax.local_devices()
    n_devices = len(devices)
    if batch_size is None:
        batch_size = _auto_batch(
            n_samples, n_times, n_channels, n_joints, dtype.itemsize, devices[0].platform
        )
    batch_size = _positive_int(batch_size, "batch_size")
    chunk_size = n_devices * batch_size if chunk_size is None else _positive_int(chunk_size, "chunk_size")
    if chunk_size % batch_size:
        raise ValueError(f"chunk_size ({chunk_size}) must be a multiple of batch_size ({batch_size})")
    units_per_chunk = chunk_size // batch_size
    n_units = math.ceil(n_samples / batch_size)
    n_chunks = math.ceil(n_units / units_per_chunk)
    process, n_processes = jax.process_index(), jax.process_count()
    my_chunks = range(process * n_chunks // n_processes, (process + 1) * n_chunks // n_processes)

    mesh = Mesh(np.array(devices), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    call = jax.jit(jax.vmap(rollout), in_shardings=sharding, out_shardings=sharding)
    per_call = n_devices * batch_size

    def run_units(first_unit):
        """Host copies of the rollouts of units `[first_unit, first_unit + n_devices)`."""
        indices = jax.device_put(first_unit * batch_size + np.arange(per_call, dtype=np.int32), sharding)
        return jax.tree_util.tree_map(np.asarray, call(indices))

    def channels_of(outputs, rows):
        return np.concatenate([outputs["q"][rows], outputs["tip"][rows]], axis=-1)

    fingerprint = {
        "n_samples": n_samples, "seed": int(seed), "dt": float(dt), "t1": float(t1), "save_every": int(save_every),
        "batch_size": batch_size, "chunk_size": chunk_size, "n_bins": n_bins, "dtype": dtype.name,
        "model": repr(model), "base_params": _describe({f: getattr(base_params, f) for f in _FIELDS}),
        "param_dists": _describe(param_dists), "q0": _describe(q0), "qd0": _describe(qd0),
        "q0_dist": _describe(q0_dist), "qd0_dist": _describe(qd0_dist), "inputs": _describe(inputs),
        "store_trajectories": bool(store_trajectories), "n_processes": n_processes, "describe": _describe(describe),
    }  # fmt: skip
    state_file = storage.state_path(out, process, n_processes) if out is not None else None
    saved = None
    previous = sorted(Path(out).glob("state_p*of*.npz")) if out is not None else []
    if previous and not (resume or overwrite):
        raise FileExistsError(
            f"{out} holds a Monte-Carlo run: resume it, or choose another folder, or overwrite"
        )
    if resume and previous:
        if not any(p.name.endswith(f"of{n_processes}.npz") for p in previous):
            raise ValueError(
                f"{out}: cannot resume, the run used another number of processes ({previous[0].name})"
            )
        if state_file.exists():
            saved = storage.load_state(state_file, fingerprint)

    if out is not None and saved is None and process == 0:
        storage.remove_stale(out, n_chunks, n_processes, keep_trajectories=store_trajectories)
    start = time.perf_counter()  # the pilot's calls are part of the chunks' work
    cached = {}
    if saved is None:
        # Histogram edges from the first samples (the same on every process and device count);
        # the calls this process would make anyway are kept for its chunks.
        planned = {
            c
            for k in my_chunks
            for c in range(k * units_per_chunk, min((k + 1) * units_per_chunk, n_units), n_devices)
        }
        n_pilot = min(n_samples, max(batch_size, _PILOT_SAMPLES))
        pilot = []
        for call_first in range(0, math.ceil(n_pilot / batch_size), n_devices):
            outputs = run_units(call_first)
            rows = slice(0, min(per_call, n_pilot - call_first * batch_size))
            pilot.append(channels_of(outputs, rows)[outputs["code"][rows] == OK].astype(np.float64))
            if call_first in planned:
                cached[call_first] = outputs
        lo, hi = histogram_edges(np.concatenate(pilot), n_bins)
        acc, done = Accumulator(lo, hi, n_bins, len(STATUS_MESSAGES), _MAX_FAILED_LISTED), 0
    else:
        acc, done = Accumulator.from_state(saved, _MAX_FAILED_LISTED), int(saved["done"])

    fresh_samples = 0
    for position, chunk in enumerate(my_chunks):
        if position < done:
            continue
        first = chunk * units_per_chunk
        last = min(first + units_per_chunk, n_units)
        stored = []
        for call_first in range(first, last, n_devices):
            outputs = cached.pop(call_first, None) or run_units(call_first)
            for k in range(min(n_devices, last - call_first)):
                unit = call_first + k
                rows = slice(k * batch_size, min(batch_size, n_samples - unit * batch_size) + k * batch_size)
                x, code = channels_of(outputs, rows), outputs["code"][rows]
                index = unit * batch_size + np.arange(x.shape[0])
                acc.add(unit, index, x, code, OK)
                fresh_samples += x.shape[0]
                if store_trajectories:
                    stored.append({"index": index} | {k_: v[rows] for k_, v in outputs.items()})
            del outputs, x  # free this call's host copies before the next call returns
        if store_trajectories:
            arrays = {k_: np.concatenate([s[k_] for s in stored]) for k_ in stored[0]}
            storage.save_npz(storage.trajectory_path(out, chunk), arrays | {"t": t})
        done = position + 1
        if state_file is not None:
            storage.save_state(state_file, fingerprint, acc.state() | {"done": done})
        if progress is not None:
            elapsed = time.perf_counter() - start
            rate = fresh_samples / elapsed if elapsed > 0 else float("nan")
            samples_done = min(n_samples, (chunk + 1) * chunk_size) - my_chunks.start * chunk_size
            my_total = min(n_samples, my_chunks.stop * chunk_size) - my_chunks.start * chunk_size
            eta = (my_total - samples_done) / rate if rate > 0 else float("nan")
            progress(Progress(done, len(my_chunks), samples_done, my_total, elapsed, rate, eta))

    acc = acc.combined(lambda array: _gather(array, n_processes), n_processes)
    total = acc.tree.total((n_times, n_channels))
    lo, hi, counts, vmin, vmax = acc.lo, acc.hi, acc.counts, acc.vmin, acc.vmax
    std = np.sqrt(total.m2 / (total.n - 1)) if total.n > 1 else np.full_like(total.m2, np.nan)
    mean = total.mean if total.n > 0 else np.full_like(total.mean, np.nan)
    values = quantiles_from_histogram(counts, lo, hi, vmin, vmax, quantiles)
    frac = np.arange(n_bins + 1) / n_bins
    final_edges = np.concatenate(
        [np.minimum(vmin[-1], lo[-1])[:, None], lo[-1][:, None] + (hi[-1] - lo[-1])[:, None] * frac,
         np.maximum(vmax[-1], hi[-1])[:, None]], axis=1,
    )  # fmt: skip
    settings = {
        "seed": int(seed), "dt": float(dt), "t1": float(t1), "save_every": int(save_every), "dtype": dtype.name,
        "batch_size": batch_size, "chunk_size": chunk_size, "n_chunks": n_chunks, "n_bins": n_bins,
        "n_devices": n_devices, "n_processes": n_processes, "platform": devices[0].platform,
        "model": repr(model),
    }  # fmt: skip
    names = {NONFINITE: "nonfinite", NONPOSITIVE_LENGTH: "nonpositive_length"}
    return MonteCarloResult(
        t=t,
        channels=channels,
        n_samples=n_samples,
        n_ok=int(total.n),
        failures={name: int(acc.codes[code]) for code, name in names.items()},
        failed_samples=tuple(int(i) for i in acc.failed),
        mean=mean,
        std=std,
        min=np.where(np.isfinite(vmin), vmin, np.nan),
        max=np.where(np.isfinite(vmax), vmax, np.nan),
        quantiles=quantiles,
        quantile_values=values,
        bin_width=(hi - lo) / n_bins,
        hist_lo=lo,
        hist_hi=hi,
        final_counts=counts[-1],
        final_edges=final_edges,
        settings=settings,
    )


def load_trajectories(out):
    """Stored rollouts of a run folder (see `jaxsoft.mc.storage`)."""
    return storage.load_trajectories(Path(out))
