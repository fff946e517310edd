"""Multiple shooting in observation space (`jaxsoft.identify.fit_experiment`) on a synthetic
tendon-driven experiment: markers only, inputs at 500 Hz, markers at 100 Hz, 1 mm noise.

Protects: kb, ke, rest lengths, damping, the tendon gains and lags recovered from 3x off
(equation-error start on the inverted markers, then Levenberg-Marquardt) within their
95 % intervals, from markers with occlusions too; the intervals cover the truth in at
least 16 of 20 noise seeds; bad requests get errors that say what to give.
"""

import dataclasses
import re
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft
from jaxsoft.actuation import Channels, Tendon
from jaxsoft.experiment import invert_experiment, load_experiment, write_experiment
from jaxsoft.identify import fit_experiment
from jaxsoft.observe import Markers
from jaxsoft.synthetic import Occlusion, observe_rollout

MODEL = jaxsoft.PCC(n_sections=2)
TRUE = jaxsoft.Params(mass=[0.3, 0.3], kb=[1.0, 0.6], ke=[2000.0, 1500.0], rest_length=[0.35, 0.35],
                      damping=[3.0, 3.0, 0.05, 0.03])  # fmt: skip
GAIN, LAG = np.array([0.85, 0.9]), np.array([0.03, 0.02])
ARCS = [0.2, 0.35, 0.7]
META = {
    "n_sections": 2,
    "section_mass_kg": [0.3, 0.3],
    "section_lengths_m": [0.35, 0.35],
    "markers": [{"arc_length_m": s, "offset_m": [0.0, 0.01]} for s in ARCS],
    "marker_noise_m": 1e-3,
    "inputs": [
        {"unit": "N", "actuator": {"kind": "tendon", "offset_m": 0.03, "last_section": 1}},
        {"unit": "N", "actuator": {"kind": "tendon", "offset_m": -0.03, "last_section": 2}},
    ],
}
DT_U, OBS_DT, T1, NOISE = 1 / 500, 1 / 100, 3.0, 1e-3
FREE = ("kb", "ke", "rest_length", "damping", "gain", "lag")
DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    """`(log, clean)`: the experiment written and read back, and its noise-free markers."""
    return tendon_experiment(tmp_path_factory.mktemp("tendon"))


def tendon_experiment(folder, params=TRUE, t1=T1, meta=META, n_sub=2):
    """`(log, clean)` of `params`' arm through the multisine tendon tensions over `t1` s,
    written to `folder` with the sidecar `meta` and read back; `n_sub` RK4 sub-steps."""
    t_u = np.arange(round(t1 / DT_U) + 1) * DT_U
    rng = np.random.default_rng(0)
    freq = np.geomspace(0.2, 15.0, 8)  # up to the axial modes (~12 Hz): the extension damping is seen
    phase = rng.uniform(0, 2 * np.pi, (2, 8))
    u = 12.0 + 3.0 * np.sin(2 * np.pi * freq[None, None] * t_u[:, None, None] + phase[None]).sum(axis=2)
    actuators = (Tendon(jnp.asarray(0.03), 0), Tendon(jnp.asarray(-0.03), 1))
    markers = Markers.at_arc(ARCS, [0.35, 0.35], offset=[[0.0, 0.01]] * len(ARCS))
    channels = Channels(jnp.asarray(GAIN), jnp.zeros(2), jnp.asarray(LAG))
    t, clean, _ = observe_rollout(MODEL, params, actuators, u, DT_U, (markers,), obs_dt=OBS_DT, t1=t1,
                                  channels=channels, n_sub=n_sub)  # fmt: skip
    path = folder / "arm.csv"
    noisy = clean + NOISE * rng.normal(size=clean.shape)
    write_experiment(path, t, noisy, meta, t_u=t_u, u=u)
    return load_experiment(path), np.asarray(clean)


def truth():
    values = {name: np.asarray(getattr(TRUE, name)) for name in ("kb", "ke", "rest_length", "damping")}
    return values | {"gain": GAIN, "lag": LAG}


def covered(fit):
    """`{name: (n,) bool}`: the truth inside the fit's 95 % interval, entry by entry."""
    out = {}
    for name, value in truth().items():
        low, high = fit.interval95(name)
        out[name] = (low <= value) & (value <= high)
    return out


def off_start():
    return {
        "kb": TRUE.kb * 3,
        "ke": TRUE.ke / 3,
        "rest_length": TRUE.rest_length * 1.1,
        "damping": TRUE.damping * 3,
    }


def test_recovers_everything_from_three_times_off(experiment):
    """From 3x off, the fit finds the minimum a start at the truth finds (within 0.25
    standard errors), with informative intervals that hold the truth: each of the 16
    entries within 3.29 standard errors (99.9 %: all 16 at once with probability 98 %;
    the 95 % coverage is the next test's)."""
    log, _ = experiment
    fit = fit_experiment(log, start=off_start(), channels={"gain": GAIN * 1.5, "lag": LAG * 3}, free=FREE)
    assert fit.converged, fit.message
    assert 0.8 < fit.chi2_dof < 1.2, fit.chi2_dof
    assert not [w for w in fit.warnings if "show no signal" in w], fit.warnings  # every joint moves
    # The equation error on the inverted markers cannot see the extension damping: only
    # those two entries start from the fallback.
    assert [w[: w.index(":", 16)] for w in fit.warnings if "undetermined" in w] == [
        "equation error: damping[1, 2] undetermined"
    ], fit.warnings
    start = {name: getattr(TRUE, name) for name in ("kb", "ke", "rest_length", "damping")}
    best = fit_experiment(log, start=start, channels={"gain": GAIN, "lag": LAG}, free=FREE, initialize=False)
    for name, value in truth().items():
        sd_log = fit.std_errors[name] / fit.values[name]
        assert np.all(np.abs(np.log(fit.values[name] / best.values[name])) < 0.25 * sd_log), name
        assert np.all(np.abs(np.log(fit.values[name] / value)) < 3.29 * sd_log), (name, fit.values[name])
        # Informative: every interval within a factor 1.5, the extension damping's within 10.
        low, high = fit.interval95(name)
        widest = np.where(np.arange(low.size) < (2 if name == "damping" else 0), 10.0, 1.5)
        assert np.all(high / low < widest), (name, low, high)
    np.testing.assert_allclose(fit.values["kb"], TRUE.kb, rtol=0.02)
    np.testing.assert_allclose(fit.values["gain"], GAIN, rtol=0.02)


def test_an_occluded_log_is_fitted_as_well(experiment, fraction=0.25, gap_s=0.08, seed=2):
    """25 % of the marker samples hidden in gaps of 80 ms (`Occlusion`; a third or more of
    the frames leave a section undetermined: bridged for the segments' starts, their
    smoothing windows left out of the equation error): from 3x off, the fit converges to
    chi^2/dof near 1 with kb and the gains within 3.29 standard errors of the truth. (20 %
    in gaps of 50 ms passes too; one case is kept for the suite's time.)"""
    log, _ = experiment
    mask = Occlusion(fraction, gap_s).mask(log.t.size, log.sensors, 2, OBS_DT, seed=seed)
    occluded = dataclasses.replace(log, y=np.where(mask, np.nan, log.y))
    inversion, _ = invert_experiment(occluded)
    assert 0.2 < 1 - inversion.determined().mean() < 0.6
    fit = fit_experiment(
        occluded, start=off_start(), channels={"gain": GAIN * 1.5, "lag": LAG * 3}, free=FREE
    )
    assert fit.converged, fit.message
    assert 0.8 < fit.chi2_dof < 1.2, fit.chi2_dof
    for name, value in (("kb", TRUE.kb), ("gain", GAIN)):
        sd = fit.std_errors[name]
        assert np.all(np.abs(fit.values[name] - value) < 3.29 * sd), (name, fit.values[name], sd)


def test_intervals_cover_the_truth_in_at_least_16_of_20_seeds(experiment):
    """Each entry's 95 % interval holds the truth in >= 16 of 20 noise seeds
    (binomial(20, 0.95): P(< 16) = 0.3 %). Started at the truth: this tests the intervals."""
    log, clean = experiment
    start = {name: getattr(TRUE, name) for name in ("kb", "ke", "rest_length", "damping")}
    hits = {name: np.zeros(np.size(value), int) for name, value in truth().items()}
    for seed in range(20):
        noise = NOISE * np.random.default_rng(100 + seed).normal(size=clean.shape)
        # From the truth, stopped once the cost moves by < 1e-5 (about 0.01 in chi^2): 11 iterations, not 17.
        fit = fit_experiment(dataclasses.replace(log, y=clean + noise), start=start, free=FREE,
                             initialize=False, channels={"gain": GAIN, "lag": LAG}, ftol=1e-5)  # fmt: skip
        for name, inside in covered(fit).items():
            hits[name] += inside
    assert min(int(h.min()) for h in hits.values()) >= 16, hits


@pytest.mark.parametrize("noise_in_sidecar", [True, False])
def test_a_fit_names_the_entries_still_lengths_cannot_show(tmp_path, noise_in_sidecar):
    """An arm 100 times stiffer in extension: the tensions move its lengths by tens of
    microns, far below the 0.9-1.3 mm that the markers' noise leaves on the inverted lengths.
    Its ke and extension damping get intervals, but the fit warns that the data do not show
    them, and names nothing else (the bends move). Without the sidecar's noise level, the
    fit's residual gives it. (A few iterations from the truth: the warning does not depend
    on where the fit stops.)"""
    stiff = dataclasses.replace(TRUE, ke=TRUE.ke * 100)
    meta = META if noise_in_sidecar else {k: v for k, v in META.items() if k != "marker_noise_m"}
    log, _ = tendon_experiment(tmp_path, stiff, meta=meta, n_sub=8)
    start = {name: getattr(stiff, name) for name in ("kb", "ke", "rest_length", "damping")}
    fit = fit_experiment(log, start=start, free=("kb", "ke", "rest_length", "damping"), initialize=False,
                         channels={"gain": GAIN, "lag": LAG}, max_iter=3)  # fmt: skip
    (unseen,) = [w for w in fit.warnings if "show no signal" in w]
    assert unseen.startswith("ke[1], ke[2], damping[1], damping[2] act on"), unseen
    ratios = re.search(r"signal / noise: d1 (\S+), d2 (\S+); 0\.5 needed", unseen)
    assert ratios and max(float(r.rstrip(",")) for r in ratios.groups()) < 0.5, unseen


def test_bad_requests_say_what_to_give(experiment):
    log, _ = experiment
    with pytest.raises(ValueError, match=r"give start values for \['kb', 'ke', 'damping'\]"):
        fit_experiment(log)
    with pytest.raises(ValueError, match=r"cannot fit \['stiffness'\]"):
        fit_experiment(log, start=off_start(), free=("kb", "stiffness"))
    with pytest.raises(ValueError, match="has no inputs"):
        fit_experiment(dataclasses.replace(log, u=None, t_u=None), start=off_start())
    with pytest.raises(ValueError, match="jacobian must be 'fd' or 'jvp', got 'exact'"):
        fit_experiment(log, start=off_start(), jacobian="exact")


def test_identify_command_fits_an_experiment_job(experiment, tmp_path, capsys):
    """`jaxsoft identify --config JOB` on an experiment log: the fit, strict JSON outputs
    readable by `load_params`, the open-loop prediction at the noise level."""
    import json

    from jaxsoft import cli
    from jaxsoft.identify.report import load_params

    log, _ = experiment
    job = tmp_path / "job.toml"
    job.write_text(
        f'logs = ["{log.source}"]\nfree = ["kb", "ke", "rest_length", "damping", "gain", "lag"]\n'
        "[init]\nkb = [3.0, 1.8]\nke = [700.0, 500.0]\ndamping = [9.0, 9.0, 0.15, 0.09]\n"
        "[channels]\ngain = [1.3, 1.3]\nlag = [0.09, 0.06]\n"
    )
    out = tmp_path / "out"
    assert cli.main(["identify", "--config", str(job), "--out", str(out), "--quiet"]) == 0
    assert "gain[2]" in capsys.readouterr().out
    params = json.loads((out / "params.json").read_text())
    np.testing.assert_allclose(params["channels"]["gain"], GAIN, rtol=0.03)
    _, fitted = load_params(out / "params.json")
    np.testing.assert_allclose(np.asarray(fitted.kb), TRUE.kb, rtol=0.03)
    metrics = json.loads((out / "metrics.json").read_text())
    assert np.all(np.asarray(metrics["open_loop"]["rmse_over_noise"]) < 1.5), metrics["open_loop"]
    assert (out / "open_loop_markers.png").stat().st_size > 10_000
    pred = tmp_path / "pred"
    # the fit's own rig (gains, lags) drives the prediction; from the fitted first state
    assert cli.main(["predict", "--params", str(out / "params.json"), log.source, "--out", str(pred)]) == 0
    entry = json.loads((pred / "predictions.json").read_text())["predictions"][0]
    assert entry["coordinates"] == log.names and entry["initial"] == "fit"
    assert np.all(np.asarray(entry["rmse_over_noise"]) < 1.5), entry
    assert (pred / "prediction_0.png").stat().st_size > 10_000
    joint_only = tmp_path / "joint.toml"
    joint_only.write_text(f'logs = ["{DATA / "synthetic_pcc.csv"}"]\nfree = ["kb", "gain"]\n')
    assert cli.main(["identify", "--config", str(joint_only), "--out", str(tmp_path / "j"), "--quiet"]) == 2
    assert "experiment logs (markers) only" in capsys.readouterr().err


def test_a_prediction_of_the_experiment_with_the_truth_is_at_its_noise(experiment):
    """`predict_experiment` with the true parameters and rig, its first state fitted to the
    first 0.2 s, predicts every marker to the noise; a 30 % stiffer arm, or the rig's
    gains dropped for the sidecar's 1, predict it far worse."""
    from jaxsoft.identify.experiment_predict import predict_experiment
    from jaxsoft.identify.output_error import substeps_at

    log, _ = experiment
    rig = {"gain": GAIN, "lag": LAG}

    def over_noise(params, channels):
        entry = predict_experiment(params, log, channels=channels).entry
        assert entry["ok"] and entry["coordinates"] == log.names
        return np.asarray(entry["rmse_over_noise"])

    assert np.all(over_noise(TRUE, rig) < 1.2)
    assert np.max(over_noise(dataclasses.replace(TRUE, kb=TRUE.kb * 1.3), rig)) > 3
    assert np.max(over_noise(TRUE, {"lag": LAG})) > 3
    for size in (1, 3):
        with pytest.raises(ValueError, match=rf"2 inputs but the channels' gain has shape \({size},\)"):
            predict_experiment(TRUE, log, channels={"gain": np.ones(size)})
    # From rest at the inverted first frame, with the fits' sub-steps (omega h <= 0.5) there:
    # several for an arm 100 times stiffer in extension.
    stiff = dataclasses.replace(TRUE, ke=TRUE.ke * 100)
    rest = predict_experiment(stiff, log, channels=rig, initial="rest")
    q0, qd0 = np.split(rest.initial_state, 2)
    inverted, _ = invert_experiment(log)
    np.testing.assert_allclose(q0, inverted.q[0], atol=3e-3)
    assert np.all(qd0 == 0) and rest.entry["initial"] == "rest"
    assert rest.entry["n_sub"] == substeps_at(MODEL, stiff, [q0], DT_U)[0] > 1
    with pytest.raises(ValueError, match="initial must be one of"):
        predict_experiment(TRUE, log, initial="zero")


def test_an_undetermined_damping_starts_at_five_percent_of_critical():
    """Only the flagged entries change, each to damping ratio 0.05 of its joint alone:
    c / (2 sqrt(K_ii M_ii)) = 0.05 with K the strain stiffness [ke, kb d] and M the mass
    matrix at rest, straight."""
    from jaxsoft.identify.observation_fit import damping_fallback

    flagged = np.array([True, False, False, True])
    out = np.asarray(damping_fallback(MODEL, TRUE, flagged).damping)
    np.testing.assert_array_equal(out[~flagged], np.asarray(TRUE.damping)[~flagged])
    q = jnp.concatenate([TRUE.rest_length, jnp.zeros(2)])
    stiffness = np.concatenate([np.asarray(TRUE.ke), np.asarray(TRUE.kb * TRUE.rest_length)])
    mass = np.diagonal(np.asarray(MODEL.mass_matrix(TRUE, q)))
    np.testing.assert_allclose(out[flagged] / (2 * np.sqrt(stiffness * mass))[flagged], 0.05, rtol=1e-12)
    assert damping_fallback(MODEL, TRUE, np.zeros(4, bool)) is TRUE


SPREAD = """
import jax, jax.numpy as jnp, numpy as np
from jaxsoft.identify.segments import segment_placer
place = segment_placer(3)
start = place(jnp.array([0, 250, 500], jnp.int32))
weight = place(jnp.ones((3, 4)), 0.0)
print(len(jax.devices()), start.dtype, start.tolist(), weight.sum().item(), len(start.sharding.device_set))
"""


def test_segments_spread_over_two_devices_keep_their_types():
    """`segment_placer` (the multiple-shooting fits' padding, one device per core under
    `jaxsoft identify`): integer segment starts stay integer, padded weights are 0."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    done = subprocess.run(
        [sys.executable, "-c", SPREAD], env=env, capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["2", "int32", "[0,", "250,", "500,", "500]", "12.0", "2"], done.stdout


def _observed(t_obs, n_u=11, dt_u=0.125):
    """A stand-in `ObservedRun` for `cut_segments`: `n_u` input samples every `dt_u` s,
    frames at `t_obs` with y = (frame index, -frame index) and weight = frame index + 1."""
    from types import SimpleNamespace

    index = np.arange(len(t_obs), dtype=float)[:, None]
    return SimpleNamespace(u=np.zeros((n_u, 2)), dt_u=dt_u, t_obs=np.asarray(t_obs, float),
                           y=np.hstack([index, -index]), weight=np.hstack([index, index]) + 1.0)  # fmt: skip


def test_segments_share_their_ends_and_take_each_frame_once():
    """11 inputs every 1/8 s in segments of 4 samples: starts 0, 3, 6 and one more ending at
    the last sample (7); a frame on a shared end goes to the later segment, one on the last
    sample to the last segment, frames past the inputs nowhere. Times count from the
    segment's start; padding has weight 0."""
    from jaxsoft.identify.observation_segments import cut_segments

    t_obs = [0.0, 0.1, 0.25, 0.375, 0.5, 0.75, 1.0, 1.125, 1.25, 1.3]
    seg = cut_segments(_observed(t_obs), 0.375)
    assert seg.length == 4 and seg.count == 4
    assert seg.start.tolist() == [0, 3, 6, 7] and seg.start.dtype == jnp.int32
    frames = [[0, 1, 2], [3, 4], [5, 6], [7, 8]]
    for s, f in enumerate(frames):
        np.testing.assert_array_equal(seg.t[s, : len(f)], np.asarray(t_obs)[f] - 0.125 * seg.start[s].item())
        np.testing.assert_array_equal(seg.y[s, : len(f), 0], f)
        np.testing.assert_array_equal(seg.weight[s, : len(f), 1], np.asarray(f) + 1.0)
        assert not np.any(seg.weight[s, len(f) :]) and not np.any(seg.y[s, len(f) :])
    assert seg.t.shape == (4, 3) and seg.y.shape == seg.weight.shape == (4, 3, 2)


def test_segments_place_frames_at_their_delayed_times_and_clip_their_length():
    """The delay moves each frame back in time for the cut (not its stored time); a frame
    a hair before the first input sample still counts; segment lengths are at least 2
    samples and at most the whole input; no frame inside the inputs is an error."""
    from jaxsoft.identify.observation_segments import cut_segments

    # Delayed by 1/8 s: the frame at 0.1 s falls before the inputs, 0.45 s in the first
    # segment (not the second), 1.3 s in the last (not past the inputs).
    seg = cut_segments(_observed([0.1, 0.45, 1.3]), 0.375, delay=0.125)
    assert seg.start.tolist() == [0, 3, 6, 7]
    np.testing.assert_array_equal(seg.t[:, 0], [0.45, 0.0, 0.0, 1.3 - 0.875])
    np.testing.assert_array_equal(seg.weight[:, 0, 0], [2.0, 0.0, 0.0, 3.0])
    np.testing.assert_array_equal(cut_segments(_observed([-1e-12, 0.5]), 0.375).weight[:, 0, 0], [1, 2, 0, 0])
    whole = cut_segments(_observed([0.0, 1.25]), 10.0)
    assert whole.length == 11 and whole.start.tolist() == [0]
    np.testing.assert_array_equal(whole.t[0], [0.0, 1.25])
    short = cut_segments(_observed([0.0]), 0.01)
    assert short.length == 2 and short.start.tolist() == list(range(10))
    with pytest.raises(ValueError, match="no observation falls within the inputs"):
        cut_segments(_observed([1.3, 1.5]), 0.375)


def test_bridged_frames_interpolate_the_occluded_joints():
    from jaxsoft.identify.observation_segments import bridged

    t = np.array([0.0, 1.0, 2.0, 4.0])
    q = np.array([[0.0, 1.0], [np.nan, 2.0], [2.0, np.nan], [6.0, 5.0]])
    np.testing.assert_array_equal(bridged(q, t), [[0.0, 1.0], [1.0, 2.0], [2.0, 3.0], [6.0, 5.0]])
    assert np.isnan(q[1, 0])  # the caller's array is left as it was
    with pytest.raises(ValueError, match="no finite joint values"):
        bridged(np.array([[0.0, np.nan], [1.0, np.nan]]), t[:2])


def test_segment_start_states_are_the_smoothed_joints_and_rates_at_each_start():
    """Joints quadratic in time (Savitzky-Golay of order 4 is exact on them), one frame
    occluded: each start state is `[q, qd]` at the segment's first input sample."""
    from jaxsoft.identify.observation_segments import initial_states

    t = np.arange(40) * 0.01
    a, b, c = (
        np.array([0.3, 0.2, 1.0, -2.0]),
        np.array([0.1, -0.2, 3.0, 0.5]),
        np.array([0.5, 1.0, -4.0, 2.0]),
    )
    q = a + b * t[:, None] + c * t[:, None] ** 2
    q[17, 2] = np.nan
    at = np.array([0, 25, 60, 175])[:, None] * 0.002  # the segments' first input samples, s
    out = initial_states(q, t, at[:, 0])
    expected = np.hstack([a + b * at + c * at**2, b + 2 * c * at])
    # The interpolation between frames is linear: exact at frame times, within c dt^2 / 4 else.
    np.testing.assert_allclose(out, expected, atol=1e-4)
    np.testing.assert_allclose(out[[0, 2]], expected[[0, 2]], atol=1e-9)


def test_joint_log_forces_are_linear_in_the_gain_and_the_offset():
    """`tau + inputs @ gain` is the generalized force of the effective inputs (gain, offset
    and lag applied) at the frame times, on the inverted joints with occluded frames
    left NaN; the log keeps the frames' times, the meta and the source."""
    from types import SimpleNamespace

    import jax

    from jaxsoft.actuation import effective_inputs, generalized_force
    from jaxsoft.identify.observation_segments import joint_log

    rng = np.random.default_rng(1)
    actuators = (Tendon(jnp.asarray(0.03), 0), Tendon(jnp.asarray(-0.03), 1))
    run = SimpleNamespace(u=10.0 + rng.normal(size=(101, 2)), dt_u=0.002, t_obs=0.003 + np.arange(20) * 0.01,
                          actuators=actuators)  # fmt: skip
    log = SimpleNamespace(n_sections=2, meta={"n_sections": 2}, source="arm.csv")
    q = np.array([0.35, 0.34, 0.5, -0.8]) + 0.05 * rng.normal(size=(20, 4))
    occluded = q.copy()
    occluded[5, 1] = np.nan
    channels = Channels(jnp.array([0.8, 1.3]), jnp.array([0.5, -0.2]), jnp.array([0.03, 0.01]))
    joints, inputs = joint_log(log, SimpleNamespace(determined_q=lambda: occluded), run, channels)
    q = occluded  # a frame the inversion does not determine stays NaN (the equation error skips it)
    np.testing.assert_allclose(joints.q, q, rtol=1e-12)
    np.testing.assert_array_equal(joints.t, run.t_obs)
    assert joints.meta is log.meta and joints.source == "arm.csv" and joints.qd is None
    assert inputs.shape == (20, 4, 2)
    u = np.asarray(effective_inputs(jnp.asarray(run.u), run.dt_u, channels))
    u_t = np.stack([np.interp(run.t_obs, np.arange(101) * run.dt_u, u[:, j]) for j in range(2)], axis=1)
    expected = jax.vmap(lambda a, b: generalized_force(2, a, b, actuators))(jnp.asarray(q), jnp.asarray(u_t))
    total = joints.tau + np.einsum("fjk,k->fj", inputs, channels.gain)
    np.testing.assert_allclose(total, expected, rtol=1e-9, atol=1e-9 * float(np.nanmax(np.abs(expected))))


def test_start_params_take_the_sidecar_under_the_given_fields():
    """Mass and rest lengths from the sidecar (gravity 9.81 unless it says), the given
    fields over them, a `Params` as it is; what is missing is named, in order."""
    from types import SimpleNamespace

    from jaxsoft.identify.observation_fit import start_params

    log = SimpleNamespace(meta={"section_mass_kg": [0.3, 0.2], "section_lengths_m": [0.35, 0.3]})
    params = start_params(log, {"kb": [1.0, 0.5], "ke": [900.0, 800.0], "damping": 0.1, "mass": [0.4, 0.1]})
    np.testing.assert_array_equal(params.mass, [0.4, 0.1])
    np.testing.assert_array_equal(params.rest_length, [0.35, 0.3])
    np.testing.assert_array_equal(params.kb, [1.0, 0.5])
    assert float(params.gravity) == 9.81
    log.meta["gravity_m_s2"] = 0.0
    assert float(start_params(log, {"kb": 1.0, "ke": 900.0, "damping": 0.1}).gravity) == 0.0
    assert start_params(log, TRUE) is TRUE
    with pytest.raises(ValueError, match=r"give start values for \['mass', 'rest_length', 'ke'\]"):
        start_params(SimpleNamespace(meta={}), {"kb": 1.0, "damping": 0.1})


def test_observation_fit_intervals_and_summary():
    """Fields fitted as they are get `value +- z sd` (z = 1.96), the others a log-normal
    interval `value / f .. value f` with `f = exp(z sd / value)`; the summary gives each entry
    its interval, or says it was held at a bound."""
    from jaxsoft.identify.observation_fit import ObservationFit
    from jaxsoft.identify.uncertainty import Z95

    values = {"kb": np.array([2.0, 4.0]), "delay": np.array([0.01])}
    std = {"kb": np.array([0.2, 0.4]), "delay": np.array([0.001])}
    fit = ObservationFit(None, None, None, values, std, ["kb[1]", "kb[2]", "delay"], 1.0, 1.0, 3, True, "",
                         0.1, np.zeros((1, 8)), [], 1, linear=("delay",),
                         at_bound={"kb": np.array([False, True])})  # fmt: skip
    low, high = fit.interval95("delay")
    np.testing.assert_allclose([low[0], high[0]], [0.01 - Z95 * 0.001, 0.01 + Z95 * 0.001], rtol=1e-12)
    low, high = fit.interval95("kb")
    factor = np.exp(Z95 * 0.1)
    np.testing.assert_allclose(low, values["kb"] / factor, rtol=1e-12)
    np.testing.assert_allclose(high, values["kb"] * factor, rtol=1e-12)
    lines = fit.summary().splitlines()
    assert lines[0] == f"         kb[1] = 2  (95 %: {2 / factor:.6g} to {2 * factor:.6g})"
    assert lines[1] == "         kb[2] = 4  (at a bound: held there, no interval)"
    assert lines[2] == f"         delay = 0.01  (95 %: {0.01 - Z95 * 0.001:.6g} to {0.01 + Z95 * 0.001:.6g})"


def test_observation_problem_bounds_default_to_a_range_around_the_start():
    """Log-fitted entries stay within a factor 1e4 of their start, those fitted as they are
    are unbounded; given bounds (SI, None for none) replace that; a bound on a fixed field
    is refused."""
    from types import SimpleNamespace

    from jaxsoft.identify.observation_fit import make_observation_problem
    from jaxsoft.observe import Calibration

    run = SimpleNamespace(u=np.zeros((5, 2)))
    channels = Channels(jnp.array([0.8, 1.2]), jnp.array([0.1, -0.1]), jnp.array([0.02, 0.03]))
    args = (MODEL, TRUE, channels, Calibration.identity(), run, None, ("kb", "offset", "lag"))
    problem = make_observation_problem(*args)
    theta = np.concatenate([np.log(TRUE.kb), [0.1, -0.1], np.log([0.02, 0.03])])
    reach, linear = np.log(1e4), np.array([0, 0, 1, 1, 0, 0], bool)
    np.testing.assert_allclose(problem.lower, np.where(linear, -np.inf, theta - reach), rtol=1e-12)
    np.testing.assert_allclose(problem.upper, np.where(linear, np.inf, theta + reach), rtol=1e-12)
    assert problem.free_states and np.isnan(problem.prior_mean).all() and np.isnan(problem.prior_std).all()
    bounded = make_observation_problem(*args, bounds={"kb": (0.5, None), "offset": (None, 2.0)})
    np.testing.assert_allclose(bounded.lower[:4], [np.log(0.5), np.log(0.5), -np.inf, -np.inf], rtol=1e-12)
    np.testing.assert_allclose(bounded.upper[:4], [np.inf, np.inf, 2.0, 2.0], rtol=1e-12)
    np.testing.assert_allclose(bounded.lower[4:], problem.lower[4:], rtol=1e-12)
    assert not make_observation_problem(*args, free_states=False).free_states
    with pytest.raises(ValueError, match="bounds given for 'ke', which is not free"):
        make_observation_problem(*args, bounds={"ke": (1.0, 2.0)})


def test_the_start_lag_grid_holds_the_given_lag_and_spreads_evenly_in_log():
    """The equation-error start tries the given lag itself (factor 1: a right lag is kept
    as it is) and factors evenly spaced in log, as many below as above, up to 10x off."""
    from jaxsoft.identify.observation_fit import LAG_GRID

    grid = np.log10(LAG_GRID)
    np.testing.assert_allclose(grid, -grid[::-1], atol=1e-12)
    assert np.any(np.abs(grid) < 1e-12) and grid[0] == pytest.approx(-1.0) and grid[-1] == pytest.approx(1.0)
    np.testing.assert_allclose(np.diff(grid), grid[1] - grid[0], rtol=1e-9)
