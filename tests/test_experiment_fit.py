"""Multiple shooting in observation space (`jaxsoft.identify.fit_experiment`) on a synthetic
tendon-driven experiment: markers only, inputs at 500 Hz, markers at 100 Hz, 1 mm noise.

Protects: kb, ke, rest lengths, damping, the tendon gains and lags recovered from 3x off
(equation-error start on the inverted markers, then Levenberg-Marquardt) within their
95 % intervals, from markers with occlusions too; the intervals cover the truth in at
least 16 of 20 noise seeds; bad requests get errors that say what to give.
"""

import dataclasses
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
    t_u = np.arange(round(T1 / DT_U) + 1) * DT_U
    rng = np.random.default_rng(0)
    freq = np.geomspace(0.2, 15.0, 8)  # up to the axial modes (~12 Hz): the extension damping is seen
    phase = rng.uniform(0, 2 * np.pi, (2, 8))
    u = 12.0 + 3.0 * np.sin(2 * np.pi * freq[None, None] * t_u[:, None, None] + phase[None]).sum(axis=2)
    actuators = (Tendon(jnp.asarray(0.03), 0), Tendon(jnp.asarray(-0.03), 1))
    markers = Markers.at_arc(ARCS, [0.35, 0.35], offset=[[0.0, 0.01]] * len(ARCS))
    channels = Channels(jnp.asarray(GAIN), jnp.zeros(2), jnp.asarray(LAG))
    t, clean, _ = observe_rollout(MODEL, TRUE, actuators, u, DT_U, (markers,), obs_dt=OBS_DT, t1=T1,
                                  channels=channels, n_sub=2)  # fmt: skip
    path = tmp_path_factory.mktemp("tendon") / "arm.csv"
    noisy = clean + NOISE * rng.normal(size=clean.shape)
    write_experiment(path, t, noisy, META, t_u=t_u, u=u)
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


@pytest.mark.parametrize("fraction, gap_s, seed", [(0.2, 0.05, 1), (0.25, 0.08, 2)])
def test_an_occluded_log_is_fitted_as_well(experiment, fraction, gap_s, seed):
    """20 % of the marker samples hidden in gaps of 50 ms, or 25 % in gaps of 80 ms
    (`Occlusion`; a third or more of the frames leave a section undetermined: bridged for
    the segments' starts, their smoothing windows left out of the equation error): from 3x
    off, the fit converges to chi^2/dof near 1 with kb and the gains within 3.29 standard
    errors of the truth."""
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
    joint_only = tmp_path / "joint.toml"
    joint_only.write_text(f'logs = ["{DATA / "synthetic_pcc.csv"}"]\nfree = ["kb", "gain"]\n')
    assert cli.main(["identify", "--config", str(joint_only), "--out", str(tmp_path / "j"), "--quiet"]) == 2
    assert "experiment logs (markers) only" in capsys.readouterr().err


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
