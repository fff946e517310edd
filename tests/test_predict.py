"""Predictions from a parameter file (`jaxsoft predict`, `jaxsoft.identify.predict`) and
diagnostics that tell the truth: parameters at a bound, strict JSON, placeholders, motion
below the noise level. One-section arm of test_identify.py."""

import dataclasses
import json
import math

import numpy as np
import pytest
from test_identify import MODEL, TRUE, clean_log, noisy

from jaxsoft.cli import main
from jaxsoft.identify import fit
from jaxsoft.identify.predict import predict
from jaxsoft.io import Log, write_log


@pytest.fixture(scope="module")
def log():
    return noisy(clean_log(), 3)


def strict_load(path):
    """JSON with NaN or infinities refused, as strict parsers (browsers, jq) do."""
    return json.loads(path.read_text(), parse_constant=lambda name: pytest.fail(f"{path.name} holds {name}"))


def test_predicting_with_the_truth_matches_the_log_to_its_noise(log):
    (prediction,) = predict(TRUE, [log], model=MODEL)  # initial state fitted to the first 0.2 s
    entry = prediction.entry
    assert entry["ok"] and not any(entry["below_noise"])
    assert max(entry["rmse_over_noise"]) < 1.3 and max(entry["nrmse"]) < 0.015  # to the noise level
    # The smoothed first sample invents a velocity: its prediction is off for the first seconds.
    smoothed = predict(TRUE, [log], model=MODEL, initial="log")[0].entry
    assert max(smoothed["rmse_over_noise"]) > 3 * max(entry["rmse_over_noise"])
    worse = predict(TRUE.replace(kb=1.3 * TRUE.kb), [log], model=MODEL)[0].entry
    assert min(np.divide(worse["rmse_over_noise"], entry["rmse_over_noise"])) > 3.0
    np.testing.assert_allclose(entry["rmse_over_noise"], np.divide(entry["rmse"], log.noise_std), rtol=1e-12)


def test_rest_start_has_no_invented_velocity():
    """A log that starts at rest: `initial="rest"` takes zero velocity, `"log"` the smoothed
    estimate of noisy samples (not zero). (The held samples are not an equilibrium of the
    model, so a fitted state is not compared here; see the prediction test above.)"""
    t, q, tau = clean_log()
    rest = np.concatenate([np.full((50, 2), q[0]), q[:-50]])  # held still for 1 s, then moving
    tau = np.concatenate([np.full((50, 2), tau[0]), tau[:-50]])
    still = Log(t=t, q=rest + np.random.default_rng(0).normal(size=q.shape) * 1e-3 * np.std(q, 0),
                tau=tau, qd=None, meta={"section_mass_kg": [0.4]}, source="still")  # fmt: skip
    states = {kind: predict(TRUE, [still], model=MODEL, initial=kind)[0].initial_state for kind in ("rest", "log")}
    assert np.all(states["rest"][2:] == 0) and np.all(states["rest"][:2] == still.q[0])
    assert np.all(np.abs(states["log"][2:]) > 0)


def test_channel_without_motion_is_flagged_not_scored(log):
    flat = dataclasses.replace(log, q=log.q.copy())
    flat.q[:, 0] = TRUE.rest_length[0] + np.random.default_rng(1).normal(size=log.t.shape) * 1e-6
    entry = predict(TRUE, [flat], model=MODEL, noise_std=[1e-5, log.noise_std[1]])[0].entry
    assert entry["below_noise"] == [True, False]
    assert entry["nrmse"][0] is None and entry["nrmse"][1] is not None


def test_parameter_at_bound_is_reported_and_json_is_strict(tmp_path, log):
    write_log(tmp_path / "arm.csv", log.t, log.q, log.tau, metadata=log.meta)
    job = tmp_path / "job.toml"
    job.write_text('free = ["kb", "ke", "damping"]\n[fixed]\nrest_length = 0.35\n[bounds]\nkb = [2.5, 10.0]\n')
    out = tmp_path / "run"
    assert main(["identify", str(tmp_path / "arm.csv"), "--config", str(job), "--out", str(out), "--no-plots"]) == 0
    params = strict_load(out / "params.json")
    metrics = strict_load(out / "metrics.json")
    assert math.isclose(params["kb"][0], 2.5, rel_tol=1e-6)
    assert params["uncertainty"]["kb"]["ci95_low"] == [None] and params["uncertainty"]["kb"]["ci95_high"] == [None]
    assert any("kb[1] is at a bound" in w for w in metrics["warnings"])
    assert all(v is not None for v in params["uncertainty"]["ke"]["ci95_high"])
    # The fit's parameter file predicts the log from the command line.
    assert main(["predict", "--params", str(out / "params.json"), str(tmp_path / "arm.csv"),
                 "--out", str(tmp_path / "pred"), "--initial", "rest"]) == 0  # fmt: skip
    predicted = strict_load(tmp_path / "pred" / "predictions.json")["predictions"][0]
    assert predicted["ok"] and predicted["initial_state"][2:] == [0.0, 0.0]
    assert (tmp_path / "pred" / "prediction_0.png").stat().st_size > 1000


def test_placeholders_and_misfit_are_named(log):
    result = fit(log, model=MODEL, free=("kb",), init=TRUE, open_loop=False)
    text = " ".join(result.warnings)
    for name in ("ke", "rest_length", "damping"):
        assert f"{name} is neither free nor given" in text, text
    assert result.metrics["chi2_per_dof"] > 4 and "placeholder values (ke, rest_length, damping)" in text


def test_noise_corrected_nrmse_scores_the_error_against_the_signal_not_the_noise():
    from jaxsoft.identify.metrics import noise_corrected_nrmse, nrmse

    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 20.0, 20001)
    signal = np.stack([np.sin(t), 0.3 * np.cos(2 * t)], axis=1)
    sigma = np.array([0.3, 0.1])  # noise of the order of the motion
    measured = signal + rng.normal(size=signal.shape) * sigma
    for error in (0.1, 0.3):
        simulated = signal * (1.0 + error)  # relative error 10 %, 30 % against the signal
        np.testing.assert_allclose(noise_corrected_nrmse(measured, simulated, sigma), error, rtol=0.1)
        assert np.all(nrmse(measured, simulated) > error + 0.1)  # the plain score adds the noise floor
    # A perfect prediction: the plain score is the noise floor (~0.4), the corrected one near 0.
    perfect = noise_corrected_nrmse(measured, signal, sigma)
    assert np.all(nrmse(measured, signal) > 0.3) and np.all(perfect < 0.06)
