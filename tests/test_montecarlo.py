"""Monte-Carlo rollouts: statistics against NumPy, determinism across chunk sizes, device
counts and processes, resume after an interruption, first failures, strict JSON summaries,
progress, sampling and input validation."""

import json
import os
import socket
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft as js
from jaxsoft import mc
from jaxsoft.control import ComputedTorque
from jaxsoft.mc import storage
from jaxsoft.mc.sampling import draw_sample, normalize_inputs, normalize_param_dists
from jaxsoft.mc.stats import (
    BLOCK,
    Accumulator,
    Moments,
    Tree,
    bin_counts,
    histogram_edges,
    quantiles_from_histogram,
)


def _random_pull(key, params):
    """A constant axial force drawn per sample, N: the strongest pulls collapse the section."""
    force = jax.random.uniform(key, (), minval=-250.0, maxval=50.0)
    return lambda t, q, qd: jnp.stack([force, jnp.zeros_like(force)])


# A small, cheap arm: one section, short rollouts; the strongest pulls make the rollout diverge (status 1).
MODEL = js.PCC(1, n_nodes=2)
PARAMS = js.Params(mass=0.1, kb=0.05, ke=50.0, rest_length=[0.3], damping=0.1)
RUN = {
    "n_samples": 40,
    "seed": 3,
    "param_dists": {
        "kb": {"dist": "lognormal", "sigma": 0.2},
        "ke": {"dist": "uniform", "low": 30.0, "high": 60.0},
    },
    "q0": [0.3, 0.5],
    "q0_dist": mc.Normal(std=[0.01, 0.2]),
    "dt": 1e-3,
    "t1": 0.02,
    "save_every": 2,
    "batch_size": 8,
    "inputs": mc.PerSample(_random_pull),
}

# The same run in a fresh interpreter: one of several processes, or with forced devices.
WORKER = """
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
args = json.loads(sys.argv[1])
if args["n_processes"] > 1:
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(args["coordinator"], num_processes=args["n_processes"], process_id=args["process_id"])
import numpy as np
import jaxsoft as js
from jaxsoft import mc
sys.path.insert(0, args["tests"])
from test_montecarlo import MODEL, PARAMS, RUN, result_arrays
result = js.montecarlo(MODEL, PARAMS, chunk_size=8, **RUN)
assert result.settings["n_devices"] == args["n_devices"] and result.settings["n_processes"] == args["n_processes"]
np.savez(args["path"] + f".{jax.process_index()}.npz", **result_arrays(result))
"""


def result_arrays(result):
    """The statistics and the first failures `(K, 4)` [sample, code, step, time] as arrays."""
    codes = {name: code for code, name in mc.result.CAUSES.items()}
    failures = [(f.sample, codes[f.cause], f.step, f.time_s) for f in result.first_failures]
    return result.arrays() | {"first_failures": np.array(failures, np.float64).reshape(-1, 4)}


def assert_same_statistics(a, b):
    for name, value in result_arrays(a).items():
        np.testing.assert_array_equal(value, b[name], err_msg=name)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    return out, js.montecarlo(MODEL, PARAMS, chunk_size=8, out=out, store_trajectories=True, **RUN)


def test_statistics_match_numpy_over_stored_trajectories(reference):
    out, result = reference
    stored = mc.load_trajectories(out)
    np.testing.assert_array_equal(stored["index"], np.arange(40))
    ok = stored["code"] == 0
    assert 0 < ok.sum() < 40, "the run should mix successes and collapses"
    assert result.n_ok == ok.sum() and result.failures["nonpositive_length"] == (stored["code"] == 2).sum()
    assert result.failures["nonfinite"] == (stored["code"] == 1).sum() > 0
    assert result.failed_samples == tuple(np.flatnonzero(~ok)[:20])
    x = np.concatenate([stored["q"], stored["tip"]], axis=-1)[ok]
    np.testing.assert_allclose(result.mean, x.mean(axis=0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(result.std, x.std(axis=0, ddof=1), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(result.min, x.min(axis=0))
    np.testing.assert_array_equal(result.max, x.max(axis=0))
    for level in result.quantiles:
        exact = np.quantile(x, level, axis=0, method="inverted_cdf")
        inside = (exact >= result.hist_lo) & (exact < result.hist_hi)
        assert inside.mean() > 0.8, level
        error = np.abs(result.quantile(level) - exact)
        assert np.all(error[inside] <= result.bin_width[inside] * (1 + 1e-9)), level
    np.testing.assert_array_equal(result.final_counts.sum(axis=-1), ok.sum())
    # Sampled parameters: kb log-normal around the base, ke inside its bounds, others fixed.
    assert np.all((stored["param_ke"] >= 30.0) & (stored["param_ke"] < 60.0))
    np.testing.assert_array_equal(stored["param_mass"], 0.1)
    assert 0.1 < np.log(stored["param_kb"] / 0.05).std() < 0.3


def test_final_histogram_edges_are_the_last_times_bins_with_open_ends(reference):
    """At t1: the outer edges reach the extremes (an open bin each side), the inner ones are
    the last time's `n_bins` equal bins over `[hist_lo, hist_hi]`, and the counts are the
    stored successful rollouts' at the last time."""
    out, result = reference
    edges, n_bins = result.final_edges, result.final_counts.shape[1] - 2
    lo, hi = result.hist_lo[-1], result.hist_hi[-1]
    inner = lo[:, None] + (hi - lo)[:, None] * np.arange(n_bins + 1) / n_bins
    np.testing.assert_array_equal(edges[:, 1:-1], inner)
    np.testing.assert_array_equal(edges[:, 0], np.fmin(result.min[-1], lo))
    np.testing.assert_array_equal(edges[:, -1], np.fmax(result.max[-1], hi))
    assert np.all(np.diff(edges, axis=1) >= 0)
    stored = mc.load_trajectories(out)
    x = np.concatenate([stored["q"], stored["tip"]], axis=-1)[stored["code"] == 0][:, -1:]
    np.testing.assert_array_equal(result.final_counts, bin_counts(x, lo[None], hi[None], n_bins)[0])


def test_histogram_edges_come_from_the_first_samples_rollouts(reference):
    """The pilot of the histogram edges is the first samples (here all 40: fewer than
    `_PILOT_SAMPLES`), their successful rollouts only: the edges are those of the stored
    trajectories, not of other draws."""
    out, result = reference
    stored = mc.load_trajectories(out)
    x = np.concatenate([stored["q"], stored["tip"]], axis=-1)[stored["code"] == 0]
    lo, hi = histogram_edges(x.astype(np.float64), result.final_counts.shape[1] - 2)
    np.testing.assert_array_equal(result.hist_lo, lo)
    np.testing.assert_array_equal(result.hist_hi, hi)


def test_first_failures_name_sample_cause_step_and_time(reference):
    out, result = reference
    stored = mc.load_trajectories(out)
    failed = np.flatnonzero(stored["code"] != 0)[:20]
    assert [f.sample for f in result.first_failures] == list(failed) == list(result.failed_samples)
    assert [f.cause for f in result.first_failures] == [mc.result.CAUSES[c] for c in stored["code"][failed]]
    np.testing.assert_array_equal([f.step for f in result.first_failures], stored["step"][failed])
    np.testing.assert_array_equal([f.time_s for f in result.first_failures], stored["time"][failed])
    assert all(0 < f.time_s <= RUN["t1"] for f in result.first_failures)
    first = result.first_failures[0]
    assert first.message().startswith(f"sample {first.sample} failed at t = {first.time_s:.6g} s")
    assert "diverged" in first.message()  # these rollouts end non-finite (status 1)
    assert result.summary()["first_failures"][0] == {
        "sample": first.sample, "cause": "nonfinite", "step": first.step, "time_s": first.time_s
    }  # fmt: skip


def _strict_json(text):
    def refuse(constant):
        raise ValueError(f"not strict JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def test_every_rollout_failing_gives_a_strict_json_summary():
    crush = mc.PerSample(lambda key, p: lambda t, q, qd: jnp.stack([-1e4 + 0 * t, 0 * t]))
    result = js.montecarlo(MODEL, PARAMS, **(RUN | {"inputs": crush, "n_samples": 24}))
    assert result.n_ok == 0 and result.n_failed == 24 == sum(result.failures.values())
    assert len(result.first_failures) == 20 and np.all(np.isnan(result.mean))
    summary = _strict_json(json.dumps(result.summary()))
    assert summary["final"]["d1"]["mean"] is None and summary["final"]["tip_z"]["quantiles"]["0.5"] is None
    assert len(summary["first_failures"]) == 20


def test_one_successful_rollout_gives_null_std_in_the_summary():
    result = js.montecarlo(MODEL, PARAMS, **(RUN | {"inputs": None, "n_samples": 1}))
    assert result.n_ok == 1
    final = _strict_json(json.dumps(result.summary()))["final"]["d1"]
    assert final["std"] is None and final["mean"] == final["min"] == final["max"]


def test_old_format_checkpoint_is_refused_with_a_clear_error(tmp_path):
    path = tmp_path / "state_p0of1.npz"
    fingerprint = {"seed": 3}
    storage.save_npz(path, {"done": np.array(1), "fingerprint": np.array(json.dumps(fingerprint))})
    with pytest.raises(ValueError, match=r"checkpoint has format 1 .*--force"):
        storage.load_state(path, fingerprint)
    with pytest.raises(ValueError, match="lacks .*failed_step"):
        Accumulator.from_state({"lo": np.zeros((2, 1)), "hi": np.ones((2, 1))})


def test_progress_comes_after_each_call_and_while_a_call_runs(monkeypatch):
    """Heartbeats during the first call (which compiles), one report per call inside a chunk
    of several calls, counts that only grow and end at the totals."""
    monkeypatch.setattr(mc.progress, "HEARTBEAT_S", 0.0)
    seen = []
    # Batch 50 (compiled anew), 4 calls per chunk; the pilot's 6 calls cover units 0-5.
    result = js.montecarlo(
        MODEL, PARAMS, **(RUN | {"n_samples": 400, "batch_size": 50, "chunk_size": 200}), progress=seen.append
    )
    assert result.n_samples == 400
    running = [p for p in seen if p.call_s > 0]
    assert running and all(p.samples_done == 0 and p.chunks_done == 0 for p in running[:1])
    reports = [(p.chunks_done, p.samples_done) for p in seen if p.call_s == 0]
    assert reports == [(1, 300), (1, 350), (2, 400)]  # the pilot finished units 4-5 of chunk 1
    assert [p.samples_done for p in seen] == sorted(p.samples_done for p in seen)
    done = [p for p in seen if p.samples_done > 0]
    assert all(p.rollouts_per_s > 0 and p.eta_s >= 0 for p in done) and seen[-1].eta_s == 0


def test_meter_reports_at_least_every_heartbeat_while_a_call_runs(monkeypatch):
    monkeypatch.setattr(mc.progress, "HEARTBEAT_S", 0.1)
    seen = []
    meter = mc.progress.Meter(seen.append, n_chunks=1, n_samples=10)
    assert meter.run(lambda: time.sleep(0.45) or "value") == "value"
    assert len(seen) >= 3 and all(p.call_s > 0 and p.samples_done == 0 for p in seen)
    assert np.all(np.diff([p.elapsed_s for p in seen]) < 0.2)
    with pytest.raises(KeyError, match="from the call"):
        meter.run(lambda: {}["from the call"])


def test_chunk_size_does_not_change_statistics(reference):
    _, result = reference
    assert_same_statistics(js.montecarlo(MODEL, PARAMS, chunk_size=24, **RUN), result_arrays(result))


def test_resume_after_interruption_gives_the_uninterrupted_result(reference, tmp_path):
    _, result = reference
    seen = []

    def stop_after_two(info):
        if info.chunks_done == 2:  # raised from the chunk's report, or from a later heartbeat
            raise KeyboardInterrupt

    def run_in_folder(**changes):
        return js.montecarlo(
            MODEL, PARAMS, chunk_size=8, out=tmp_path, store_trajectories=True, **(RUN | changes)
        )

    with pytest.raises(KeyboardInterrupt):
        run_in_folder(progress=stop_after_two)
    written = sorted(p.name for p in (tmp_path / "trajectories").iterdir())
    assert written == ["chunk_000000.npz", "chunk_000001.npz"]
    with pytest.raises(FileExistsError):
        run_in_folder()
    with pytest.raises(ValueError, match="seed"):
        run_in_folder(resume=True, seed=4)
    resumed = run_in_folder(resume=True, progress=seen.append)
    assert [p.chunks_done for p in seen if p.call_s == 0] == [3, 4, 5]  # not heartbeats
    assert [p.samples_done for p in seen if p.call_s == 0] == [24, 32, 40]  # the resumed 16 counted
    assert_same_statistics(resumed, result_arrays(result))
    assert len(list((tmp_path / "trajectories").iterdir())) == 5


def test_fresh_run_removes_only_stale_files_of_a_previous_run(tmp_path):
    (tmp_path / "trajectories").mkdir()
    for name in ("state_p0of1.npz", "state_p0of2.npz", "state_p1of2.npz", "notes.txt"):
        (tmp_path / name).write_text("x")
    for chunk in range(4):
        (tmp_path / "trajectories" / f"chunk_{chunk:06d}.npz").write_text("x")
    storage.remove_stale(tmp_path, n_chunks=2, n_processes=1, keep_trajectories=True)
    assert sorted(p.name for p in tmp_path.glob("*.*")) == ["notes.txt", "state_p0of1.npz"]
    assert sorted(p.name for p in (tmp_path / "trajectories").iterdir()) == [
        "chunk_000000.npz",
        "chunk_000001.npz",
    ]
    storage.remove_stale(tmp_path, n_chunks=2, n_processes=1, keep_trajectories=False)
    assert not list((tmp_path / "trajectories").iterdir())


def test_state_round_trip_refuses_another_run_naming_what_differs(tmp_path):
    """A saved state loads back as its arrays (fingerprint and format dropped), whatever the
    fingerprint's key order; one of another run names the differing keys, sorted."""
    path = storage.state_path(tmp_path, 1, 3)
    assert path == tmp_path / "state_p1of3.npz"
    fingerprint = {"seed": 3, "n_samples": 40, "dt": 1e-3}
    storage.save_state(path, fingerprint, {"done": np.array(2), "lo": np.arange(3.0)})
    with np.load(path) as data:
        assert int(data["format"]) == storage.FORMAT == 2
    loaded = storage.load_state(path, {"dt": 1e-3, "n_samples": 40, "seed": 3})
    assert sorted(loaded) == ["done", "lo"] and int(loaded["done"]) == 2
    np.testing.assert_array_equal(loaded["lo"], [0.0, 1.0, 2.0])
    with pytest.raises(
        ValueError, match=r"state_p1of3.npz: cannot resume, the saved run differs in n_samples, seed$"
    ):
        storage.load_state(path, {"seed": 4, "n_samples": 41, "dt": 1e-3})
    with pytest.raises(ValueError, match=r"differs in t1$"):
        storage.load_state(path, fingerprint | {"t1": 1.0})


def test_stored_trajectories_come_back_in_sample_order(tmp_path):
    """Chunks hold their samples' indices; the loader concatenates them by index (the time
    grid once) and says when there are none."""
    with pytest.raises(FileNotFoundError, match="store_trajectories=True"):
        storage.load_trajectories(tmp_path)
    t = np.array([0.0, 0.5])
    for chunk, index in ((0, [2, 0]), (1, [3, 1])):
        path = storage.trajectory_path(tmp_path, chunk)
        assert path.name == f"chunk_00000{chunk}.npz" and path.parent.name == "trajectories"
        storage.save_npz(
            path, {"t": t, "index": np.array(index), "q": np.array(index)[:, None] * [1.0, 10.0]}
        )
    out = storage.load_trajectories(tmp_path)
    np.testing.assert_array_equal(out["index"], [0, 1, 2, 3])
    np.testing.assert_array_equal(out["q"], np.arange(4)[:, None] * [1.0, 10.0])
    np.testing.assert_array_equal(out["t"], t)


def test_run_plan_cuts_samples_into_units_calls_and_chunks():
    """50 samples, batches of 8 on 2 devices, chunks of 16: 7 units (the last of 2 samples),
    4 chunks of 2 units, one call of both devices per chunk; 3 processes share the chunks
    as 0-0, 1-1, 2-3 (p * n_chunks // P)."""
    plan = mc.run.RunPlan(50, 8, 16, ("cpu0", "cpu1"), 0, 1)
    assert (plan.n_devices, plan.units_per_chunk, plan.n_units, plan.n_chunks) == (2, 2, 7, 4)
    assert [list(plan.calls(c)) for c in range(4)] == [[0], [2], [4], [6]]
    assert plan.units(4) == [(4, slice(0, 8)), (5, slice(8, 16))]
    assert plan.units(6) == [(6, slice(0, 2))] and plan.units(4, stop=5) == [(4, slice(0, 8))]
    assert plan.samples_in(range(4)) == 50 and plan.samples_in(range(1, 3)) == 32
    assert plan.samples_in(range(3, 4)) == 2 and plan.samples_in(range(2, 2)) == 0
    shares = [mc.run.RunPlan(50, 8, 16, ("cpu0",), p, 3).my_chunks for p in range(3)]
    assert shares == [range(1), range(1, 2), range(2, 4)]
    one = mc.run.RunPlan(50, 8, 32, ("cpu0",), 0, 1)
    assert one.n_chunks == 2 and list(one.calls(1)) == [4, 5, 6]


def test_pilot_fetches_the_calls_of_the_first_256_samples_and_keeps_them_for_the_chunks():
    """300 samples, batches of 8 on 2 devices: the pilot runs the calls at units 0, 2, ..., 30
    (samples 0-255, `_PILOT_SAMPLES`) and no other, takes the edges from their successful
    rollouts only, and keeps each call for its chunk, counted as done. A stand-in `start`
    gives sample i the value i + t in every channel, and fails every fifth sample with 1e6."""
    plan = mc.run.RunPlan(300, 8, 16, ("cpu0", "cpu1"), 0, 1)
    fetched = []

    def start(first_unit, advance):
        fetched.append(first_unit)
        index = first_unit * 8 + np.arange(16)
        code = np.where(index % 5 == 0, 1, 0).astype(np.int32)
        value = np.where(code[:, None] == 0, index[:, None] + np.arange(3.0), 1e6)  # (16, T = 3)
        channels = np.repeat(value[:, :, None], 4, axis=2)
        return mc.run.Rollouts(channels[..., :2], channels[..., 2:], code, code, 0.0 * index, None)

    meter = mc.progress.Meter(None, plan.n_chunks, 300)
    acc, cached = mc.run._pilot(start, plan, 10, meter)
    assert fetched == sorted(cached) == list(range(0, 32, 2)) and meter.samples_done == 256
    ok = np.array([i for i in range(256) if i % 5])
    lo, hi = histogram_edges(np.repeat((ok[:, None] + np.arange(3.0))[:, :, None], 4, axis=2), 10)
    np.testing.assert_array_equal(acc.lo, lo)
    np.testing.assert_array_equal(acc.hi, hi)
    assert acc.lo[0, 0] == 1 - 0.25 * 253


def test_automatic_batch_fits_the_memory_cap_and_the_run():
    """The batch is capped by the host memory per unit, by 2048 on CPU (8192 on an
    accelerator) and by the samples per device, and is at least 1."""
    auto = mc.run._auto_batch
    assert auto(10**6, 1, 6, 4, 8, "cpu") == 2048 and auto(10**6, 1, 6, 4, 8, "gpu") == 8192
    per_sample = 1000 * (4 * 4 * 8 + 2 * 6 * 8)
    assert auto(10**6, 1000, 6, 4, 8, "gpu") == 256 * 2**20 // per_sample
    assert auto(100, 1, 6, 4, 8, "cpu", n_devices=3) == 34 and auto(1, 10**9, 6, 4, 8, "cpu") == 1
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match=f"batch_size must be a positive integer, got {bad!r}"):
            mc.run._positive_int(bad, "batch_size")
    assert mc.run._positive_int(3.0, "n") == 3


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_workers(tmp_path, n_processes, n_devices):
    env = dict(
        os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n_devices}", JAX_PLATFORMS="cpu"
    )
    coordinator = f"127.0.0.1:{_free_port()}"
    workers = []
    for process_id in range(n_processes):
        args = {
            "path": str(tmp_path / "result"), "n_processes": n_processes, "process_id": process_id, "n_devices": n_devices,
            "coordinator": coordinator, "tests": os.path.dirname(__file__),
        }  # fmt: skip
        workers.append(
            subprocess.Popen(
                [sys.executable, "-c", WORKER, json.dumps(args)], env=env, stderr=subprocess.PIPE, text=True
            )
        )
    for worker in workers:
        _, err = worker.communicate(timeout=120)
        assert worker.returncode == 0, err[-3000:]
    return [np.load(tmp_path / f"result.{p}.npz") for p in range(n_processes)]


def test_four_devices_give_identical_statistics(reference, tmp_path):
    _, result = reference
    (four,) = _run_workers(tmp_path, n_processes=1, n_devices=4)
    assert_same_statistics(result, four)


def test_two_processes_give_identical_statistics(reference, tmp_path):
    _, result = reference
    for partial in _run_workers(tmp_path, n_processes=2, n_devices=1):
        assert_same_statistics(result, partial)


def test_controller_from_sampled_params_cancels_their_spread():
    # Computed torque with the sample's own params: e'' + e' + 100 e = 0 whatever the
    # params (MODEL.md section 4), so every rollout follows the same analytic path.
    q_d = jnp.array([0.32, 1.0])
    q0 = np.array([0.3, 0.5])
    controller = mc.PerSample(lambda key, p: ComputedTorque(MODEL, p, lambda t: q_d, Kp=100.0, Kv=1.0))
    result = js.montecarlo(
        MODEL, PARAMS, n_samples=16, dt=1e-3, t1=0.1, save_every=10, batch_size=16, q0=q0, inputs=controller,
        param_dists={"kb": mc.LogNormal(0.5), "mass": mc.Uniform(0.05, 0.2)}, n_bins=64,
    )  # fmt: skip
    t = result.t[:, None]
    w = np.sqrt(99.75)
    e0 = np.asarray(q_d) - q0
    e = np.exp(-t / 2) * (e0 * np.cos(w * t) + e0 / 2 / w * np.sin(w * t))
    assert result.n_ok == 16
    np.testing.assert_allclose(result.mean[:, :2], np.asarray(q_d) - e, atol=1e-8)
    assert np.all(result.std[:, :2] < 1e-8)


def test_tree_merge_is_exact_and_split_invariant():
    rng = np.random.default_rng(0)
    units = [rng.normal(3.0, 2.0, size=(n, 4, 3)) for n in [8] * 10 + [5]]
    single = Tree()
    for u, x in enumerate(units):
        single.push(0, u, Moments.of(x))
    total = single.total((4, 3))
    everything = np.concatenate(units)
    np.testing.assert_allclose(total.mean, everything.mean(axis=0), rtol=1e-14)
    np.testing.assert_allclose(
        total.m2, ((everything - everything.mean(axis=0)) ** 2).sum(axis=0), rtol=1e-12
    )
    # Two "processes" over units [0, 3) and [3, 11), merged afterwards: bitwise the same.
    parts = [Tree(), Tree()]
    for u, x in enumerate(units):
        parts[u >= 3].push(0, u, Moments.of(x))
    merged = Tree()
    for part in parts:
        for level, start, moments in part.stack:
            merged.push(level, start, moments)
    split = merged.total((4, 3))
    np.testing.assert_array_equal(split.mean, total.mean)
    np.testing.assert_array_equal(split.m2, total.m2)


def test_accumulator_reduces_a_large_unit_in_blocks_exactly():
    """A float32 unit of 2.5 blocks with failed samples in it: moments, extrema, histogram
    and failure list as NumPy computes them over the successful samples in float64."""
    rng = np.random.default_rng(1)
    b = 2 * BLOCK + BLOCK // 2
    x = rng.normal(1.0, 3.0, size=(b, 5, 2)).astype(np.float32)
    code = np.where(rng.random(b) < 0.1, 1, 0)
    lo, hi = np.full((5, 2), -8.0), np.full((5, 2), 10.0)
    acc = Accumulator(lo, hi, 16, 3, n_listed=b)
    acc.add(0, np.arange(b), x, code)
    good = x[code == 0].astype(np.float64)
    total = acc.tree.total((5, 2))
    assert total.n == good.shape[0]
    np.testing.assert_allclose(total.mean, good.mean(axis=0), rtol=1e-13)
    np.testing.assert_allclose(total.m2, ((good - good.mean(axis=0)) ** 2).sum(axis=0), rtol=1e-11)
    np.testing.assert_array_equal(acc.vmin, good.min(axis=0))
    np.testing.assert_array_equal(acc.vmax, good.max(axis=0))
    np.testing.assert_array_equal(acc.counts, bin_counts(good, lo, hi, 16))
    np.testing.assert_array_equal(acc.failed, np.flatnonzero(code))
    assert list(acc.codes) == [int(np.sum(code == 0)), int(np.sum(code == 1)), 0]


def test_histogram_quantiles_within_one_bin_of_the_sample_quantile():
    rng = np.random.default_rng(1)
    pilot = rng.lognormal(size=(64, 3, 2))
    x = rng.lognormal(size=(2000, 3, 2))  # wider than the pilot: under/overflow bins used
    lo, hi = histogram_edges(pilot, 200)
    counts = bin_counts(x, lo, hi, 200)
    levels = (0.0, 0.01, 0.1, 0.5, 0.9, 1.0)
    estimate = quantiles_from_histogram(counts, lo, hi, x.min(axis=0), x.max(axis=0), levels)
    width = (hi - lo) / 200
    for k, level in enumerate(levels):
        exact = np.quantile(x, level, axis=0, method="inverted_cdf")
        inside = (exact >= lo) & (exact < hi)
        assert np.all(np.abs(estimate[k] - exact)[inside] <= width[inside] * (1 + 1e-9)), level
    np.testing.assert_array_equal(estimate[0], x.min(axis=0))
    np.testing.assert_array_equal(estimate[-1], x.max(axis=0))


def test_posterior_draws_follow_the_fitted_covariance(tmp_path):
    estimate = np.log([0.05, 50.0])
    covariance = np.array([[0.04, 0.012], [0.012, 0.01]])
    path = tmp_path / "params.json"
    fitted = {
        "mass": [0.1],
        "kb": [0.05],
        "ke": [50.0],
        "rest_length": [0.3],
        "damping": [0.0, 0.0],
        "gravity": 9.81,
    }
    path.write_text(json.dumps(fitted | {"free": ["kb", "ke[1]"], "covariance_log": covariance.tolist()}))
    dists = normalize_param_dists(mc.Posterior.load(path, n_sections=1))
    inputs = normalize_inputs(None)
    draw = jax.vmap(
        lambda i: draw_sample(
            jax.random.key(0), i, PARAMS, dists, jnp.zeros(2), jnp.zeros(2), None, None, inputs, jnp.float64
        )[0]
    )
    params = draw(jnp.arange(4000))
    z = np.log(np.stack([params.kb[:, 0], params.ke[:, 0]], axis=1))
    assert np.all(np.abs(z.mean(axis=0) - estimate) < 4 * np.sqrt(np.diag(covariance) / 4000))
    np.testing.assert_allclose(np.cov(z.T), covariance, rtol=0.1)
    np.testing.assert_array_equal(params.mass, 0.1)
    np.testing.assert_array_equal(params.damping, 0.0)  # from the file, not the run's base (0.1)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"param_dists": {"stiffness": mc.Normal(0.1)}}, "unknown parameter 'stiffness'"),
        ({"param_dists": {"kb": {"dist": "gamma"}}}, "'dist' must be one of"),
        ({"quantiles": (0.5, 1.5)}, r"quantiles must lie in \[0, 1\]"),
        ({"n_samples": 0}, "n_samples must be a positive integer"),
        ({"resume": True}, "need a run folder"),
        ({"q0": [0.3, 0.5, 0.1]}, r"q0 and qd0 must have shape \(2,\)"),
        ({"t1": 0.0205}, "not a whole number of steps"),
        ({"chunk_size": 12}, "must be a multiple of batch_size"),
    ],
)
def test_bad_input_names_the_problem(change, message):
    with pytest.raises(ValueError, match=message):
        js.montecarlo(MODEL, PARAMS, **(RUN | change))


def test_bad_posterior_file_names_the_problem(tmp_path):
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"free": ["kb"], "estimate_log": [0.0, 1.0], "covariance_log": [[1.0]]}))
    with pytest.raises(ValueError, match="params.json.*estimate of shape"):
        mc.Posterior.load(path, n_sections=1)
    path.write_text(json.dumps({"free": ["kb[2]"], "estimate_log": [0.0], "covariance_log": [[1.0]]}))
    with pytest.raises(ValueError, match="out of range"):
        mc.Posterior.load(path, n_sections=1)


def test_horizon_windows_give_the_single_window_result_bitwise(reference, monkeypatch):
    """The 10 saved intervals run as 10 windows (each continuing the last through
    `simulate(step0=)`) or as one: the same statistics, failures and stored trajectories."""
    assert mc.run.window_count(10) == 10 and mc.run.window_count(1000) == 8 and mc.run.window_count(7) == 1
    monkeypatch.setattr(mc.run, "_WINDOWS", (1, 1))
    single = js.montecarlo(MODEL, PARAMS, chunk_size=8, **RUN)
    assert_same_statistics(single, result_arrays(reference[1]))
    assert single.first_failures == reference[1].first_failures


def test_one_long_call_reports_progress_by_window(monkeypatch):
    """A run that is a single call per device advances the meter window by window, and the
    meter then reports rollouts done, a rate and an ETA while the call runs."""
    fractions = []
    advance = mc.progress.Meter.advance
    monkeypatch.setattr(mc.progress.Meter, "advance", lambda self, f: fractions.append(f) or advance(self, f))
    run = RUN | {"n_samples": 16, "batch_size": 16, "t1": 0.4, "save_every": 5}  # 80 saves: 8 windows
    js.montecarlo(MODEL, PARAMS, **run)
    assert fractions == [(k + 1) / 8 for k in range(8)]
    monkeypatch.setattr(mc.progress, "HEARTBEAT_S", 0.05)
    seen = []
    meter = mc.progress.Meter(seen.append, n_chunks=1, n_samples=16)
    meter.run(lambda: (time.sleep(0.1), meter.advance(0.5), time.sleep(0.3)), n_rollouts=16)
    during = [p for p in seen if p.samples_done == 8]
    assert during and all(np.isfinite(p.rollouts_per_s) and p.eta_s > 0 for p in during)
    assert [p.samples_done for p in seen] == sorted(p.samples_done for p in seen)
