"""Observation-space output error (`jaxsoft.identify.observation_error`) and synthetic
experiments (`jaxsoft.synthetic.observe_rollout`).

Protects: a synthetic experiment written to files and read back gives zero residuals at
the true parameters, gain, lag and delay (inputs at 500 Hz, markers at 120 Hz); a wrong
gain or delay does not; occluded samples are masked; the residuals' derivatives in kb,
the gain, the lag and the delay match finite differences; a failed rollout gives inf.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft
from jaxsoft.actuation import Channels, Tendon
from jaxsoft.experiment import actuators_from_meta, load_experiment, write_experiment
from jaxsoft.identify.observation_error import ObservedRun, observation_residuals
from jaxsoft.identify.observation_fit import fit_observations
from jaxsoft.observe import Calibration, Markers
from jaxsoft.synthetic import observe_rollout

MODEL = jaxsoft.PCC(n_sections=2)
PARAMS = jaxsoft.Params(mass=[0.3, 0.3], kb=[1.0, 0.6], ke=[2000.0, 1500.0], rest_length=[0.35, 0.35],
                        damping=[3.0, 3.0, 0.05, 0.05])  # fmt: skip
CHANNELS = Channels(jnp.array([0.85]), jnp.array([0.0]), jnp.array([0.03]))
CALIBRATION = Calibration(jnp.array([0.1, 0.2]), jnp.asarray(0.05), jnp.asarray(0.004))
META = {
    "n_sections": 2,
    "section_mass_kg": [0.3, 0.3],
    "section_lengths_m": [0.35, 0.35],
    "markers": [{"section": 1, "fraction": 1.0}, {"section": 2, "fraction": 1.0, "offset_m": [0.0, 0.01]}],
    "marker_noise_m": 1e-3,
    "inputs": [{"unit": "N", "actuator": {"kind": "tendon", "offset_m": 0.03, "last_section": 2}}],
}
DT_U, T1 = 1 / 500, 0.4


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """The synthetic experiment written to files and read back (`ExperimentLog`)."""
    t_u = np.arange(round(T1 / DT_U) + 1) * DT_U
    u = (10.0 + 5.0 * np.sin(2 * np.pi * 2.0 * t_u))[:, None]
    markers = Markers.create((0, 1), (1.0, 1.0), [[0.0, 0.0], [0.0, 0.01]])
    actuators = (Tendon(jnp.asarray(0.03), 1),)
    t, y, _ = observe_rollout(MODEL, PARAMS, actuators, u, DT_U, (markers,), obs_dt=1 / 120, t1=T1,
                              channels=CHANNELS, calibration=CALIBRATION, n_sub=2)  # fmt: skip
    path = tmp_path_factory.mktemp("exp") / "arm.csv"
    write_experiment(path, t, y, META, t_u=t_u, u=u)
    return load_experiment(path)


@pytest.fixture(scope="module")
def run(log):
    actuators, _ = actuators_from_meta(log.meta, 2, "test")
    return ObservedRun.of(log, actuators)


Y0 = jnp.array([0.35, 0.35, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


_residuals = jax.jit(lambda *args: observation_residuals(MODEL, *args, 2))  # one compile for all tests


def residuals(run, params=PARAMS, channels=CHANNELS, calibration=CALIBRATION):
    return _residuals(params, channels, calibration, Y0, run)


def test_zero_at_the_truth_and_not_elsewhere(run):
    r = np.asarray(residuals(run))
    # In noise stds: 1e-3 is 1 um, the Hermite interpolation between 2 ms input samples
    # (the synthetic log was observed between its 1 ms RK4 steps).
    assert r.shape == (run.y.size,) and np.max(np.abs(r)) < 1e-3
    wrong_gain = dataclasses.replace(CHANNELS, gain=jnp.array([0.8]))
    assert np.sqrt(np.mean(np.asarray(residuals(run, channels=wrong_gain)) ** 2)) > 0.5
    no_delay = dataclasses.replace(CALIBRATION, delay=jnp.asarray(0.0))
    assert np.sqrt(np.mean(np.asarray(residuals(run, calibration=no_delay)) ** 2)) > 0.1


def test_occluded_samples_are_masked(run):
    weight = run.weight.at[5, 2:4].set(0.0)
    y = run.y.at[5, 2:4].set(123.0)  # whatever a masked sample holds
    r = np.asarray(residuals(dataclasses.replace(run, weight=weight, y=y))).reshape(run.y.shape)
    assert np.all(r[5, 2:4] == 0.0) and np.max(np.abs(r)) < 1e-3


def test_derivatives_match_finite_differences(run):
    """d r / d (kb_2, gain, lag, delay) by forward mode against central differences."""

    def r_of(x):
        params = PARAMS.replace(kb=PARAMS.kb.at[1].set(x[0]))
        channels = Channels(x[1:2], CHANNELS.offset, x[2:3])
        calibration = dataclasses.replace(CALIBRATION, delay=x[3])
        return residuals(run, params, channels, calibration)

    x = jnp.array([0.6, 0.85, 0.03, 0.004])
    jac = np.asarray(jax.jacfwd(r_of)(x))
    steps = [1e-5, 1e-6, 1e-6, 1e-6]
    fd = np.stack([(np.asarray(r_of(x.at[j].add(h))) - np.asarray(r_of(x.at[j].add(-h)))) / (2 * h)
                   for j, h in enumerate(steps)], axis=1)  # fmt: skip
    scale = np.max(np.abs(fd), axis=0)
    assert np.all(scale > 1.0)  # each variable moves the residuals
    np.testing.assert_allclose(jac / scale, fd / scale, rtol=0, atol=1e-5)


def test_failed_rollout_gives_inf(run):
    crushing = dataclasses.replace(run, u=run.u * 1e6)
    assert np.all(np.isinf(np.asarray(residuals(crushing))))


def test_fit_recovers_kb_gain_and_lag_from_off_starts(run):
    """Exact markers: kb 2x, the gain 1.5x and the lag 3x off are recovered, each inside
    its 95 % interval (for 1 mm noise on 0.4 s of data: kb_2 within a factor 1.5)."""
    start = PARAMS.replace(kb=PARAMS.kb * 2.0)
    channels = Channels(CHANNELS.gain * 1.5, CHANNELS.offset, CHANNELS.lag * 3.0)
    fit = fit_observations(MODEL, start, channels, CALIBRATION, Y0, run, free=("kb", "gain", "lag"), n_sub=2)
    truth = {"kb": PARAMS.kb, "gain": CHANNELS.gain, "lag": CHANNELS.lag}
    for name, value in truth.items():
        np.testing.assert_allclose(fit.values[name], np.asarray(value), rtol=1e-3, err_msg=name)
        low, high = fit.interval95(name)
        assert np.all((low <= value) & (value <= high)) and np.all(high / low < 2.0), name
    with pytest.raises(ValueError, match=r"cannot fit \['stiffness'\]"):
        fit_observations(MODEL, start, channels, CALIBRATION, Y0, run, free=("stiffness",))


def test_fit_recovers_the_tracker_calibration(run):
    """The calibration is fitted as it is (either sign): base 2 cm, angle 0.05 rad and
    delay 4 ms off are recovered (exact markers), each inside its symmetric 95 % interval."""
    off = Calibration(CALIBRATION.base + jnp.array([0.02, -0.02]), CALIBRATION.angle - 0.05, jnp.asarray(0.0))
    fit = fit_observations(MODEL, PARAMS, CHANNELS, off, Y0, run, free=("base", "angle", "delay"), n_sub=2)
    truth = {"base": CALIBRATION.base, "angle": CALIBRATION.angle, "delay": CALIBRATION.delay}
    for name, value in truth.items():
        np.testing.assert_allclose(
            fit.values[name], np.atleast_1d(np.asarray(value)), atol=1e-6, err_msg=name
        )
        low, high = fit.interval95(name)
        assert np.all((low <= value) & (value <= high)) and np.all(high - low < 1e-3), name
    assert fit.labels == ["base[1]", "base[2]", "angle", "delay"]


def test_open_loop_observations_predict_the_log_from_the_fitted_start(log):
    """At the truth the open loop from the first segment's state is the log; each channel's
    noise is the sidecar's, 1 for a channel never seen."""
    from types import SimpleNamespace

    from jaxsoft.identify.observation_fit import open_loop_observations

    fit = SimpleNamespace(params=PARAMS, channels=CHANNELS, calibration=CALIBRATION, states=np.asarray(Y0)[None],
                          n_sub=2)  # fmt: skip
    unseen = dataclasses.replace(log, y=log.y.copy())
    unseen.y[:, 3] = np.nan
    y, status, noise = open_loop_observations(fit, unseen, MODEL)
    assert int(status.code) == 0 and y.shape == log.y.shape
    np.testing.assert_allclose(y, log.y, rtol=0, atol=1e-6)  # 1 um: 1e-3 noise stds
    np.testing.assert_allclose(noise, [1e-3, 1e-3, 1e-3, 1.0], rtol=1e-12)


def test_an_entry_the_data_push_past_a_bound_is_held_there_without_an_interval(run):
    """kb >= 0.8 N m^2 with kb_2 = 0.6 in truth: kb_2 ends on the bound, reported there
    (no interval); kb_1 is fitted as usual."""
    from jaxsoft.identify.observation_fit import make_observation_problem, solve
    from jaxsoft.identify.observation_segments import cut_segments

    segments = cut_segments(run, float(run.dt_u) * (run.u.shape[0] - 1), float(CALIBRATION.delay))
    problem = make_observation_problem(MODEL, PARAMS, CHANNELS, CALIBRATION, run, segments, ("kb",), False,
                                       bounds={"kb": (0.8, None)})  # fmt: skip
    theta = np.log([1.0, 0.9])
    fit = solve(problem, theta, np.asarray(Y0)[None], n_sub=2, max_iter=10)
    assert fit.at_bound["kb"].tolist() == [False, True]
    np.testing.assert_allclose(fit.values["kb"][1], 0.8, rtol=1e-12)
    assert "kb[2] = 0.8  (at a bound: held there, no interval)" in fit.summary()


def test_a_fit_whose_estimate_needs_more_substeps_is_refitted_once_from_it(monkeypatch):
    """`refit_if_stiffer`: an estimate that needs more RK4 sub-steps than its solve used is
    solved again from it with that count (iterations and seconds added up, a warning); one
    that needs no more is returned as it is; a refit that still needs more says so."""
    import dataclasses
    from types import SimpleNamespace

    from jaxsoft.identify import observation_fit

    @dataclasses.dataclass
    class Fit:
        params: float
        n_sub: int
        iterations: int = 3
        seconds: float = 1.0
        warnings: list = dataclasses.field(default_factory=list)
        channels: object = None
        calibration: object = None
        states: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((2, 4)))

    # The count an estimate needs: its `params` (a number here).
    monkeypatch.setattr(observation_fit, "substeps_at", lambda model, params, states, dt: (int(params), 1.0))
    problem = SimpleNamespace(free=SimpleNamespace(pack=lambda params, channels, calibration: params))
    model = SimpleNamespace(n_sections=1)
    solved = []

    def solve_from(grows):
        def solve(theta, states, n_sub):
            solved.append((theta, n_sub))
            return Fit(
                params=theta * grows, n_sub=n_sub, iterations=2, seconds=0.5, warnings=["from the solve"]
            )

        return solve

    fit = Fit(params=3.0, n_sub=3)
    assert (
        observation_fit.refit_if_stiffer(fit, problem, model, 0.01, solve_from(1.0)) is fit and solved == []
    )
    again = observation_fit.refit_if_stiffer(Fit(params=6.0, n_sub=3), problem, model, 0.01, solve_from(1.0))
    assert solved == [(6.0, 6)] and (again.n_sub, again.iterations, again.seconds) == (6, 5, 1.5)
    assert again.warnings == [
        (
            "the fitted arm needs 6 RK4 sub-steps per input sample, more than the 3 of the start: refitted "
            "from the estimate with that count"
        ),
        "from the solve",
    ]
    still = observation_fit.refit_if_stiffer(Fit(params=6.0, n_sub=3), problem, model, 0.01, solve_from(2.0))
    assert (
        "the refitted arm still needs 12 RK4 sub-steps per input sample, more than its 6"
        in still.warnings[-1]
    )


def test_a_fit_whose_substeps_cannot_be_checked_says_so(monkeypatch):
    """`refit_if_stiffer` where the estimate has no count (no finite mode): the fit as it is,
    with a warning that its sub-steps could not be checked, and no refit."""
    import dataclasses
    from types import SimpleNamespace

    from jaxsoft.identify import observation_fit

    def no_count(model, params, states, dt):
        raise ValueError("the model's fastest mode is not finite")

    monkeypatch.setattr(observation_fit, "substeps_at", no_count)
    Fit = dataclasses.make_dataclass("Fit", ["params", "states", "n_sub", "warnings"])
    fit = Fit(1.0, np.zeros((2, 4)), 3, ["earlier"])
    refits = []
    checked = observation_fit.refit_if_stiffer(
        fit, None, SimpleNamespace(n_sections=1), 0.01, lambda *args: refits.append(args)
    )
    assert refits == [] and checked.n_sub == 3
    assert checked.warnings == [
        "earlier",
        "the fitted arm's RK4 sub-steps could not be checked: the model's fastest mode is not finite",
    ]
