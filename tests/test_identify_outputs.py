"""A fit's and a prediction's outputs: `params.json` read back, `metrics.json`, plots,
refusals before writing (`identify/report.py`), and open-loop predictions from each kind of
initial state (`identify/predict.py`). Fast, for the mutation run (issue 15).
"""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest
from test_identify_parts import TWO

from jaxsoft import PCC, InputTable, Params, simulate
from jaxsoft.identify import metrics, report
from jaxsoft.identify.fit import FitResult
from jaxsoft.identify.output_error import substeps
from jaxsoft.identify.parameterization import FreeSet
from jaxsoft.identify.predict import Prediction, fit_state_arguments, predict, predict_one
from jaxsoft.identify.smoothing import smoothed_states
from jaxsoft.io import Log

# -- the fit's files: params.json read back, refusals before writing --

ONE = Params(mass=[0.4], kb=2.0, ke=600.0, rest_length=0.35, damping=[1.0, 0.05])


def fit_result(traces=()):
    """A `FitResult` written out by hand (no fit): one place to adapt if its fields change."""
    free = FreeSet(("kb", "damping"), 1)
    per = {"kb": np.array([0.1]), "damping": np.array([0.01, 0.002])}
    return FitResult(
        model=PCC(1), params=ONE, init=ONE.replace(kb=1.0), free=free, labels=free.labels(), std_error=per,
        ci95_low={k: v * 0 + 1 for k, v in per.items()}, ci95_high={k: v * 0 + 2 for k, v in per.items()},
        covariance_log=np.eye(3) * 1e-4, correlation=np.eye(3), history=[3.0, 2.0, 1.5], converged=True,
        message="converged", iterations=2, metrics={"chi2_dof": 1.01}, warnings=["w"], timings={"total": 1.0},
        n_sub=1, segment_length=51, traces=list(traces),
    )  # fmt: skip


def test_fit_outputs_round_trip_through_params_json(tmp_path):
    result = fit_result()
    written = report.write_outputs(result, tmp_path / "out", plot=False)
    assert [p.name for p in written] == ["params.json", "metrics.json"]
    model, params = report.load_params(tmp_path / "out" / "params.json")
    assert model == PCC(1)
    for name in ("mass", "kb", "ke", "rest_length", "damping", "gravity"):
        np.testing.assert_array_equal(getattr(params, name), getattr(ONE, name))
    saved = json.loads((tmp_path / "out" / "params.json").read_text())
    assert saved["free"] == ["kb[1]", "damping[1]", "damping[2]"]
    np.testing.assert_allclose(saved["estimate_log"], np.log([2.0, 1.0, 0.05]))
    assert saved["uncertainty"]["damping"]["std_error"] == [0.01, 0.002]
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["history"] == [3.0, 2.0, 1.5] and m["iterations"] == 2 and m["chi2_dof"] == 1.01
    assert m["initial_estimate"] == {"kb": [1.0], "damping": [1.0, 0.05]} and m["warnings"] == ["w"]
    with pytest.raises(FileExistsError, match="already holds params.json, metrics.json"):
        report.write_outputs(result, tmp_path / "out", plot=False)
    assert len(report.write_outputs(result, tmp_path / "out", plot=False, force=True)) == 2


def test_output_names_follow_the_traces():
    t = np.arange(3.0)
    trace = metrics.Trace("fit", "a.csv", t, np.zeros((3, 2)), np.zeros((3, 2)), np.ones(2))
    holdout = dataclasses.replace(trace, kind="holdout")
    assert report.output_names(fit_result([trace, holdout])) == [
        "params.json", "metrics.json", "loss.png", "fit_0.png", "residuals_0.png", "holdout_1.png",
    ]  # fmt: skip


@pytest.mark.parametrize(
    "content, message",
    [
        ("{", "not valid JSON"),
        ('{"mass": [1], "kb": [1], "ke": [1]}', r"missing Params fields \['rest_length'\]"),
        (
            '{"mass": [1], "kb": [1], "ke": [1], "rest_length": [0.3], "model": "Cosserat"}',
            "unknown model 'Cosserat'",
        ),
        ('{"mass": [1], "kb": [-1], "ke": [1], "rest_length": [0.3]}', "p.json: "),
    ],
)
def test_parameter_files_are_refused_by_name(tmp_path, content, message):
    (tmp_path / "p.json").write_text(content)
    with pytest.raises(ValueError, match=message):
        report.load_params(tmp_path / "p.json")


def test_missing_parameter_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.json: no such parameter file"):
        report.load_params(tmp_path / "nope.json")


def test_predictions_file_holds_each_entry_and_its_initial_state(tmp_path):
    t = np.arange(3.0)
    trace = metrics.Trace("prediction", "a.csv", t, np.zeros((3, 2)), np.zeros((3, 2)), np.ones(2))
    predictions = [Prediction({"log": "a.csv", "ok": True}, trace, np.array([0.3, 0.1, 0.0, 0.0]))]
    assert [p.name for p in report.write_predictions(predictions, tmp_path, plot=False)] == [
        "predictions.json"
    ]
    saved = json.loads((tmp_path / "predictions.json").read_text())
    assert saved == {"predictions": [{"log": "a.csv", "ok": True, "initial_state": [0.3, 0.1, 0.0, 0.0]}]}
    with pytest.raises(FileExistsError, match="already holds predictions.json"):
        report.write_predictions(predictions, tmp_path, plot=False)


def test_fit_and_prediction_plots_are_written_under_their_names(tmp_path):
    t = np.arange(5.0)
    fit_trace = metrics.Trace("fit", "logs/a.csv", t, np.zeros((5, 2)), np.full((5, 2), 0.1), np.ones(2))
    traces = [fit_trace, dataclasses.replace(fit_trace, kind="validation")]
    written = report.write_outputs(fit_result(traces), tmp_path)
    assert [p.name for p in written] == report.output_names(fit_result(traces))
    assert all(p.read_bytes().startswith(b"\x89PNG") for p in written if p.suffix == ".png")
    predictions = [Prediction({"log": "a"}, dataclasses.replace(fit_trace, kind="prediction"), np.zeros(4))]
    names = [p.name for p in report.write_predictions(predictions, tmp_path / "p")]
    assert names == ["predictions.json", "prediction_0.png"]
    assert (tmp_path / "p" / "prediction_0.png").read_bytes().startswith(b"\x89PNG")


# -- open-loop predictions and their initial state (a 2 s log that starts moving) --

MOVING_Y0 = np.array([0.36, 0.5, 0.05, -1.0])  # [d, kappa, d rate, kappa rate]


@pytest.fixture(scope="module")
def moving():
    """Exact samples at 50 Hz of an arm started at MOVING_Y0, inputs linear between samples."""
    t = np.arange(101) * 0.02
    tau = np.stack([8 + 1.5 * np.sin(2 * np.pi * 0.7 * t), 2 + 0.25 * np.sin(2 * np.pi * 1.3 * t)], axis=1)
    q0, qd0 = jnp.asarray(MOVING_Y0[:2]), jnp.asarray(MOVING_Y0[2:])
    traj = simulate(PCC(1), ONE, q0, qd0, InputTable(jnp.asarray(t), jnp.asarray(tau)), dt=1e-3, t1=2.0,
                    save_every=20)  # fmt: skip
    return Log(t, np.asarray(traj.q), tau, None, {"section_mass_kg": [0.4]}, "moving")


def test_prediction_initial_states_rest_log_and_fit(moving):
    noise = np.array([1e-4, 1e-3])
    rest, smoothed, fitted = (
        predict(ONE, moving, initial=initial, noise_std=noise)[0] for initial in ("rest", "log", "fit")
    )
    np.testing.assert_array_equal(rest.initial_state, [0.36, 0.5, 0.0, 0.0])
    q_s, qd_s, _ = smoothed_states(moving.q, moving.dt)
    np.testing.assert_array_equal(smoothed.initial_state, np.concatenate([q_s[0], qd_s[0]]))
    assert np.all(np.abs(fitted.initial_state - MOVING_Y0) < [1e-4, 1e-3, 0.01, 0.1]), fitted.initial_state
    assert [p.entry["initial"] for p in (rest, smoothed, fitted)] == ["rest", "log", "fit"]
    assert fitted.entry["kind"] == "prediction" and fitted.trace.kind == "prediction" and fitted.entry["ok"]
    # Exact data: the fitted start predicts the log far below the noise; the others do not.
    assert max(fitted.entry["rmse_over_noise"]) < 0.1 < min(rest.entry["rmse_over_noise"])
    assert min(smoothed.entry["rmse_over_noise"]) > 1.0
    np.testing.assert_allclose(fitted.entry["rmse_over_noise"], np.divide(fitted.entry["rmse"], noise))
    np.testing.assert_array_equal(fitted.trace.measured, moving.q)
    assert fitted.trace.simulated.shape == moving.q.shape


def test_prediction_refuses_an_unknown_start_and_params_of_another_arm(moving):
    with pytest.raises(ValueError, match=r"initial must be one of \('log', 'rest', 'fit'\), got 'zero'"):
        predict(ONE, moving, initial="zero")
    with pytest.raises(ValueError, match="got Params for 2 sections"):
        predict(TWO, moving, model=PCC(1))


def test_predict_one_defaults_are_those_of_predict():
    """`fit` predicts each log with `predict_one`: left to its defaults it gives `predict`'s
    (at 500 Hz, where the 0.05 s smoothing window is above its 7-sample floor)."""
    t = np.arange(251) * 0.002
    tau = np.stack([8 + 1.5 * np.sin(2 * np.pi * 0.7 * t), 2 + 0.25 * np.sin(2 * np.pi * 1.3 * t)], axis=1)
    q0, qd0 = jnp.asarray(MOVING_Y0[:2]), jnp.asarray(MOVING_Y0[2:])
    traj = simulate(PCC(1), ONE, q0, qd0, InputTable(jnp.asarray(t), jnp.asarray(tau)), dt=1e-3, t1=0.5,
                    save_every=2)  # fmt: skip
    fast = Log(t, np.asarray(traj.q), tau, None, {"section_mass_kg": [0.4]}, "fast")
    noise = np.array([1e-4, 1e-3])
    n_sub, _ = substeps(PCC(1), ONE, [fast])
    for initial in ("log", "fit"):
        one = predict_one(PCC(1), ONE, fast, noise, n_sub, initial)
        full = predict(ONE, fast, initial=initial, noise_std=noise)[0]
        np.testing.assert_array_equal(one.initial_state, full.initial_state)
        assert one.entry == full.entry


def test_the_fitted_start_sees_the_first_fit_window_s_both_ends_included(moving):
    noise = np.array([1e-4, 1e-3])
    y0, tau, q, weight, dt, n_sub = fit_state_arguments(moving, noise, 3, fit_window_s=0.2)
    assert tau.shape == (11, 2) and q.shape == (11, 2)  # t = 0, 0.02, ..., 0.2 s at 50 Hz
    np.testing.assert_array_equal(q, moving.q[:11])
    np.testing.assert_array_equal(tau, moving.tau[:11])
    np.testing.assert_allclose(weight, 1.0 / noise)
    q_s, qd_s, _ = smoothed_states(moving.q, moving.dt)
    np.testing.assert_array_equal(y0, np.concatenate([q_s[0], qd_s[0]]))
    assert float(dt) == pytest.approx(0.02) and n_sub == 3 and n_sub.dtype == np.int32
    assert fit_state_arguments(moving, noise, 3, fit_window_s=10.0)[1].shape[0] == 101  # the whole log
    assert fit_state_arguments(moving, noise, 3, fit_window_s=0.01)[1].shape[0] == 4  # at least 4


# -- the fit's own steps, without a fit (identify/fit.py) --


def test_fit_summary_has_a_line_per_free_entry():
    result = fit_result()
    result.ci95_low["damping"] = np.array([np.nan, 1.0])
    lines = result.summary().splitlines()
    assert lines[0] == f"{'parameter':<16}{'estimate':>14}{'std error':>12}{'95 % interval':>30}"
    assert lines[1] == "kb[1]".ljust(16) + f"{2.0:14.6g}{0.1:12.3g}" + "   [1, 2]".rjust(30)
    assert lines[2] == "damping[1]".ljust(16) + f"{1.0:14.6g}{0.01:12.3g}" + "   at bound".rjust(30)
    assert lines[3].startswith("damping[2]      ") and lines[3].endswith("[1, 2]") and len(lines) == 4


def test_fit_refuses_an_unknown_solver_jacobian_or_initial_state_before_any_work():
    from jaxsoft.identify.fit import fit

    with pytest.raises(ValueError, match=r"solver must be one of \('lm', 'optax'\), got 'bfgs'"):
        fit("nowhere.csv", solver="bfgs")
    with pytest.raises(ValueError, match="jacobian must be 'fd' or 'jvp', got 'ad'"):
        fit("nowhere.csv", jacobian="ad")
    with pytest.raises(ValueError, match=r"initial must be one of .*, got 'zero'"):
        fit("nowhere.csv", initial="zero")


def test_given_rest_length_comes_from_init_before_fixed():
    from jaxsoft.identify.fit import _given_rest_length

    assert _given_rest_length(None, None) is None and _given_rest_length({"kb": 1.0}, {}) is None
    np.testing.assert_array_equal(_given_rest_length({"rest_length": [0.3]}, None), [0.3])
    np.testing.assert_array_equal(_given_rest_length({"rest_length": [0.3]}, ONE), [0.35])
    np.testing.assert_array_equal(_given_rest_length(ONE.replace(rest_length=[0.2]), {"kb": 1.0}), [0.2])


def test_prediction_plan_lists_open_loops_held_out_ends_and_validation_logs(moving):
    """Per fitted log its open loop and its held-out end (the last quarter, from the same
    sample for every log), then each validation log with its own noise level."""
    from jaxsoft.identify.fit import prediction_plan

    short = Log(moving.t[:81], moving.q[:81], moving.tau[:81], moving.q[:81], moving.meta, "short")
    noise = [np.array([1.0, 2.0]), np.array([3.0, 4.0])]
    plan = prediction_plan([moving, short], noise, 0.25, True, [moving], None, 0.05)
    assert [(kind, log.source) for kind, log, _ in plan] == [
        ("open_loop", "moving"), ("holdout", "moving"), ("open_loop", "short"), ("holdout", "short"),
        ("validation", "moving"),
    ]  # fmt: skip
    assert plan[0][1] is moving and plan[0][2] is noise[0] and plan[3][2] is noise[1]
    for (_, held, _), log in ((plan[1], moving), (plan[3], short)):
        np.testing.assert_array_equal(held.t, log.t[61:])  # round(81 * 0.75): the shortest log's split
        np.testing.assert_array_equal(held.q, log.q[61:])
        np.testing.assert_array_equal(held.tau, log.tau[61:])
        assert held.meta is log.meta
    assert plan[1][1].qd is None
    np.testing.assert_array_equal(plan[3][1].qd, short.qd[61:])
    assert plan[4][1].q.shape == moving.q.shape and plan[4][2].shape == (2,)
    assert [kind for kind, _, _ in prediction_plan([moving], noise, 0.0, False, None, None, 0.05)] == []
    given = prediction_plan([moving], noise, 0.0, False, [moving], [0.5, 0.25], 0.05)
    np.testing.assert_array_equal(given[0][2], [0.5, 0.25])


class _Stub:
    """A stand-in `Problem` for `refine`: its sub-step count and `params` of theta."""

    model = None
    n_sub = 0

    def params(self, theta):
        return theta

    def with_substeps(self, n_sub):
        stub = _Stub()
        stub.n_sub = n_sub
        return stub


def test_substep_counter_counts_each_point_once_and_admits_a_bounded_growth(monkeypatch):
    """`count` is `output_error.substeps` at the point, asked once per point; a trial is
    admitted while it needs at most `MAX_SUBSTEP_GROWTH` (4) times the pass's starting count
    (`problem.n_sub`), and not where the count cannot be had (above the cap, no finite
    mode); `admissible.refused` tells `refine` that a trial was refused. A refusal from a
    point that needs more than half the limit ends the solve there (`EndSolve`)."""
    from jaxsoft.identify import output_error
    from jaxsoft.identify.fit import MAX_SUBSTEP_GROWTH, substep_counter
    from jaxsoft.identify.solvers import EndSolve

    asked = []

    def substeps(model, params, logs, omega_dt):
        asked.append(float(params[0]))
        if params[0] > 100:
            raise ValueError("needs 4000 RK4 sub-steps per sample, above the cap")
        return int(params[0]), 1.0

    monkeypatch.setattr(output_error, "substeps", substeps)
    count, admissible = substep_counter(_Stub().with_substeps(3), [], 0.5)
    assert MAX_SUBSTEP_GROWTH == 4
    assert count(np.array([3.0])) == 3 and count(np.array([3.0])) == 3 and asked == [3.0]
    assert admissible(np.array([3.0]), np.array([12.0])) and not admissible.refused
    assert not admissible(np.array([6.0]), np.array([13.0]))  # from the pass's start, not the point's
    assert admissible.refused
    assert not admissible(np.array([3.0]), np.array([101.0]))
    with pytest.raises(EndSolve, match="more than 12 RK4 sub-steps per sample, the pass's limit, from an "
                       "estimate that needs 7 \\(the limit binds there\\)"):  # fmt: skip
        admissible(np.array([7.0]), np.array([13.0]))
    assert asked == [3.0, 12.0, 13.0, 6.0, 101.0, 7.0]  # a point's count is asked when a trial is refused


def test_a_trial_whose_parameters_overflow_is_refused_quietly(monkeypatch):
    """A wild trial whose exp(log-parameter) overflows (a loss time without bounds) is
    refused, without numpy's overflow warning reaching the user."""
    import warnings

    from jaxsoft.identify import output_error
    from jaxsoft.identify.fit import substep_counter

    class Exponential(_Stub):
        def params(self, theta):
            return np.exp(theta)

    def substeps(model, params, logs, omega_dt):
        if not np.all(np.isfinite(params)):
            raise ValueError("the model's fastest mode is not finite")
        return 2, 1.0

    monkeypatch.setattr(output_error, "substeps", substeps)
    problem = Exponential()
    problem.n_sub = 2
    _, admissible = substep_counter(problem, [], 0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not admissible(np.array([0.0]), np.array([1000.0]))
        assert admissible(np.array([0.0]), np.array([1.0]))


def test_a_pass_that_refused_trials_for_their_count_is_followed_by_one_from_its_estimate(monkeypatch):
    """A refused trial (it needed more than the pass's limit, 4 times its start) starts another
    pass from the estimate once the estimate's count is within a factor 2 of the limit; the
    estimate's count raises the next limit, and the last pass says the limit may have held
    it. A refusal far from the estimate (a wild trial) is only a rejected step."""
    from types import SimpleNamespace

    from jaxsoft.identify import output_error
    from jaxsoft.identify.fit import refine

    monkeypatch.setattr(output_error, "substeps", lambda model, point, *a: (int(point), 1.0))

    def run(growth):
        seen = []

        def solve(problem, theta):
            seen.append(problem.n_sub)
            estimate = growth * theta
            return SimpleNamespace(variables=estimate, history=[1.0], iterations=1), "normal", estimate, True

        return refine(_Stub(), 2, [], solve, 0.5), seen

    refined, seen = run(3)  # 2 -> 6, over half the limit of 8
    assert seen == [2, 6, 18] and refined.problem.n_sub == 54 and refined.iterations == 3
    assert refined.warnings[0] == (
        "pass 1 refused trial steps that need more than 8 RK4 sub-steps per sample (4 times its start): "
        "refitting from its estimate"
    )
    assert "in the last of 3 passes: the estimate may sit where that limit held it" in refined.warnings[-1]
    refined, seen = run(1)  # the estimate stays at 2 of a limit of 8
    assert seen == [2] and refined.warnings == []


def test_a_solve_that_evaluates_each_point_with_its_own_count_needs_one_pass(monkeypatch):
    """Levenberg-Marquardt with `substep_counter` reports the count it used at the estimate:
    a stiffer estimate then needs no second pass, and the result carries that count."""
    from types import SimpleNamespace

    from jaxsoft.identify import output_error
    from jaxsoft.identify.fit import refine

    monkeypatch.setattr(output_error, "substeps", lambda model, point, *a: (max(2, int(point)), 1.0))
    seen, said = [], []

    def solve(problem, theta):
        seen.append(problem.n_sub)
        return SimpleNamespace(variables=7, history=[1.0], iterations=5), "normal", 7, False

    refined = refine(_Stub(), 1, [], solve, 0.5, said.append)
    assert seen == [2] and refined.problem.n_sub == 7 and refined.warnings == []
    assert said[-1] == "the estimate is evaluated with 7 RK4 sub-steps per sample"


@pytest.mark.parametrize(
    "needed, passes, warning",
    [
        ([2, 2], [2], None),
        ([2, 1], [2], None),
        ([1, 3, 3, 3], [1, 3], "stiffer than the start: refitting with 3 RK4"),
        ([1, 2, 2, 4, 4, 9], [1, 2, 4], "needs 9 RK4 sub-steps per sample, more than the 4 of the last of 3"),
    ],
)
def test_refine_refits_with_more_substeps_at_most_three_times(monkeypatch, needed, passes, warning):
    """Each pass solves with the sub-steps its start needs; it passes again only when the
    estimate needs more, at most 3 passes in all, with a warning for each refit and one
    when the last pass still needs more. History and iterations add up over the passes."""
    from types import SimpleNamespace

    from jaxsoft.identify import output_error
    from jaxsoft.identify.fit import refine

    counts = iter(needed)
    monkeypatch.setattr(output_error, "substeps", lambda *a: (next(counts), 10.0 * len(seen)))
    seen = []

    def solve(problem, theta):
        seen.append(problem.n_sub)
        solution = SimpleNamespace(variables=theta + 1, history=[float(theta)], iterations=2)
        return solution, f"normal {len(seen)}", problem.n_sub, False

    refined = refine(_Stub(), 0, [], solve, 0.5)
    assert seen == passes and refined.problem.n_sub == passes[-1]
    assert refined.history == list(map(float, range(len(passes)))) and refined.iterations == 2 * len(passes)
    assert refined.normal == f"normal {len(passes)}" and refined.solution.variables == len(passes)
    assert refined.omega == 10.0 * len(passes)
    assert len(refined.warnings) == (warning is not None) * (len(passes) if "needs" in (warning or "") else 1)
    assert warning is None or warning in refined.warnings[-1]


def test_starting_point_takes_the_given_fields_clipped_into_the_bounds():
    """With `init`, the free fields come from it (the others from the base), clipped into
    the bounds, and there are no equation-error diagnostics."""
    from types import SimpleNamespace

    from jaxsoft.identify.fit import starting_point

    free = FreeSet(("kb", "damping"), 1)
    lower, upper = np.log([1.0, 0.5, 0.01]), np.log([3.0, 2.0, 0.1])
    problem = SimpleNamespace(model=PCC(1), free=free, base=ONE, lower=lower, upper=upper)
    start, warnings = starting_point(problem, [], {"kb": 5.0, "damping": [1.0, 0.001], "ke": 1.0}, 0.05)
    np.testing.assert_allclose(start.params.kb, [3.0], rtol=1e-12)
    np.testing.assert_allclose(start.params.damping, [1.0, 0.01], rtol=1e-12)
    np.testing.assert_array_equal(start.params.ke, ONE.ke)
    assert start.rank is None and start.condition is None and warnings == []


def test_fit_has_the_defaults_of_the_problem_it_builds():
    """`make_problem` takes its arguments "as for `fit`": each one `fit` passes on has the
    same default in both (a user building the problem gets the fit's)."""
    import inspect

    from jaxsoft.identify.fit import fit
    from jaxsoft.identify.problem import make_problem

    ours = inspect.signature(fit).parameters
    shared = [name for name in inspect.signature(make_problem).parameters if name not in ("logs", "n_sub")]
    assert len(shared) == 12
    for name in shared:
        assert ours[name].default == inspect.signature(make_problem).parameters[name].default, name
