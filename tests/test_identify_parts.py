"""The identification's small parts through their public functions: the free-parameter
vector (`parameterization`), the fit's segments (`segments`) and its scores (`metrics`).

Written for the mutation run (issue 15, `benchmarks/mutation.py`): fast, no rollout, each
test names the behaviour a user relies on.
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import PCC, InputTable, Params, simulate
from jaxsoft.identify import gauss_newton, metrics, problem, report, solvers
from jaxsoft.identify.fit import FitResult
from jaxsoft.identify.parameterization import FITTABLE, FreeSet, as_params
from jaxsoft.identify.predict import Prediction, predict
from jaxsoft.identify.problem import make_problem
from jaxsoft.identify.segments import make_segments, spread_over_devices
from jaxsoft.identify.smoothing import estimate_noise, smoothed_states
from jaxsoft.integrate import NONFINITE, Status
from jaxsoft.io import Log

TWO = Params(mass=[0.4, 0.3], kb=[2.0, 3.0], ke=[600.0, 500.0], rest_length=[0.35, 0.3],
             damping=[1.0, 2.0, 0.05, 0.07])  # fmt: skip

# -- parameterization: which entries are free, and their log-space vector --


def test_fittable_fields_are_every_params_field_but_gravity():
    assert FITTABLE == ("mass", "kb", "ke", "rest_length", "damping")


def test_free_vector_layout_follows_the_names_with_every_entry():
    free = FreeSet(("damping", "kb"), 2)
    assert free.size == 6
    assert free.slices() == {"damping": slice(0, 4), "kb": slice(4, 6)}
    assert free.labels() == ["damping[1]", "damping[2]", "damping[3]", "damping[4]", "kb[1]", "kb[2]"]


def test_free_set_is_hashable_and_immutable_to_be_a_static_jit_argument():
    free = FreeSet(("kb", "ke"), 2)
    assert hash(free) == hash(FreeSet(("kb", "ke"), 2)) and {free: 1}[FreeSet(("kb", "ke"), 2)] == 1
    with pytest.raises(AttributeError):
        free.names = ("mass",)


def test_pack_is_the_log_of_the_free_fields_and_unpack_inverts_it():
    free = FreeSet(("ke", "damping"), 2)
    theta = free.pack(TWO)
    np.testing.assert_allclose(theta, np.log([600.0, 500.0, 1.0, 2.0, 0.05, 0.07]), rtol=1e-14)
    base = TWO.replace(ke=[1.0, 1.0], damping=[1.0, 1.0, 1.0, 1.0])
    back = free.unpack(theta, base)
    np.testing.assert_allclose(back.ke, TWO.ke, rtol=1e-14)
    np.testing.assert_allclose(back.damping, TWO.damping, rtol=1e-14)
    np.testing.assert_array_equal(back.kb, base.kb)  # fixed fields come from the base
    split = free.split(np.arange(6.0))
    assert list(split) == ["ke", "damping"]
    np.testing.assert_array_equal(split["ke"], [0.0, 1.0])
    np.testing.assert_array_equal(split["damping"], [2.0, 3.0, 4.0, 5.0])


@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf, np.nan])
def test_pack_refuses_a_start_that_is_not_positive_and_finite(bad):
    free = FreeSet(("kb",), 2)
    paths, tree = jax.tree_util.tree_flatten_with_path(TWO)  # a computed start: not validated
    leaves = [np.array([2.0, bad]) if path[0].name == "kb" else leaf for path, leaf in paths]
    with pytest.raises(ValueError, match="free parameter kb must start positive and finite"):
        free.pack(jax.tree_util.tree_unflatten(tree, leaves))


@pytest.mark.parametrize(
    "names, message",
    [(("kb", "gravity"), r"cannot fit \['gravity'\]"), (("kb", "kb"), "distinct"), ((), "not empty")],
)
def test_free_set_refuses_unknown_repeated_or_no_names(names, message):
    with pytest.raises(ValueError, match=message):
        FreeSet(names, 2)


def test_as_params_takes_params_a_dict_of_fields_or_none():
    template = TWO
    assert as_params(None, template) is template
    other = TWO.replace(kb=[5.0, 6.0])
    assert as_params(other, template) is other
    merged = as_params({"ke": [7.0, 8.0]}, template)
    np.testing.assert_array_equal(merged.ke, [7.0, 8.0])
    np.testing.assert_array_equal(merged.kb, template.kb)
    with pytest.raises(ValueError, match=r"unknown parameter names \['stiffness'\]"):
        as_params({"stiffness": 1.0}, template)
    with pytest.raises(ValueError, match="expected Params or a dict of fields, got list"):
        as_params([1.0], template)


# -- segments: logs cut for multiple shooting --


def smooth_log(n_samples=101, dt=0.01, source="a", phase=0.0):
    """A smooth one-section log (a cubic: the smoother reproduces it exactly)."""
    t = np.arange(n_samples) * dt
    q = np.stack([0.3 + 0.01 * t + 0.002 * t**3, 0.5 * np.sin(t + phase)], axis=1)
    tau = np.stack([t, -t + phase], axis=1)
    return Log(t=t, q=q, tau=tau, qd=None, meta={}, source=source)


def test_segments_cut_each_log_dropping_the_remainder():
    logs = [smooth_log(101, source="a"), smooth_log(75, source="b", phase=1.0)]
    noise = [np.array([1e-3, 2e-3]), np.array([4e-3, 5e-3])]
    seg = make_segments(logs, 25, noise)
    assert seg.length == 25 and seg.count == 4 + 3
    assert seg.log_index == (0, 0, 0, 0, 1, 1, 1)
    assert seg.start == (0, 25, 50, 75, 0, 25, 50)
    np.testing.assert_array_equal(seg.q[5], logs[1].q[25:50])
    np.testing.assert_array_equal(seg.tau[3], logs[0].tau[75:100])
    np.testing.assert_allclose(seg.weight[0], [1e3, 5e2])
    np.testing.assert_allclose(seg.weight[6], [250.0, 200.0])
    assert float(seg.dt) == pytest.approx(0.01, rel=1e-12)
    q_s, qd_s, _ = smoothed_states(logs[1].q, logs[1].dt)
    np.testing.assert_allclose(seg.y0[6], np.concatenate([q_s[50], qd_s[50]]), rtol=1e-12)


def test_segments_of_a_span_stay_inside_it():
    seg = make_segments([smooth_log(101)], 10, [np.ones(2)], span=(60, 95))
    assert seg.start == (60, 70, 80)
    np.testing.assert_array_equal(seg.q[2], smooth_log(101).q[80:90])


def test_segments_refuse_mixed_steps_and_logs_shorter_than_one_segment():
    with pytest.raises(ValueError, match="one sampling step: a has 0.01 s, b 0.02 s"):
        make_segments([smooth_log(101), smooth_log(101, dt=0.02, source="b")], 10, [np.ones(2)] * 2)
    with pytest.raises(ValueError, match="shorter than one segment of 200 samples"):
        make_segments([smooth_log(101)], 200, [np.ones(2)])


def test_one_device_keeps_the_segments_as_they_are():
    seg = make_segments([smooth_log(101)], 25, [np.ones(2)])
    same, place = spread_over_devices(seg)
    assert same is seg
    np.testing.assert_array_equal(place(np.ones((4, 4))), np.ones((4, 4)))


# -- metrics: what a fit and a prediction report --


def test_rms_and_nrmse_per_channel():
    measured = np.array([[0.0, 1.0], [2.0, 1.0], [4.0, 1.0], [6.0, 1.0]])
    error = np.array([[1.0, 3.0], [-1.0, -3.0], [1.0, 3.0], [-1.0, 3.0]])
    np.testing.assert_allclose(metrics.rms(error), [1.0, 3.0])
    scores = metrics.nrmse(measured, measured + error)
    np.testing.assert_allclose(scores[0], 1.0 / np.std(measured[:, 0]))
    assert scores[1] > 1e290  # a channel that never moves: huge, not a division by zero


def test_fit_traces_put_each_segment_back_in_its_log():
    logs = [smooth_log(101, source="a"), smooth_log(60, source="b", phase=1.0)]
    noise = [np.array([0.5, 0.25]), np.array([1.0, 2.0])]
    seg = make_segments(logs, 25, noise)
    err = np.zeros(seg.q.shape)
    err[..., 0] = 0.1  # simulated = measured + 0.1 on channel 0
    err[5, :, 1] = -0.4  # second log, second segment, channel 1
    r = err * np.asarray(seg.weight)[:, None, :]
    out, traces = metrics.fit_traces(r.reshape(seg.count, -1), seg, logs, noise)
    assert [trace.kind for trace in traces] == ["fit", "fit"] and traces[1].log == "b"
    np.testing.assert_allclose(traces[0].simulated[:100], logs[0].q[:100] + err[0, 0], rtol=1e-12)
    assert np.isnan(traces[0].simulated[100]).all() and np.isnan(traces[1].simulated[50:]).all()
    np.testing.assert_allclose(traces[1].simulated[25:50, 1], logs[1].q[25:50, 1] - 0.4, rtol=1e-12)
    np.testing.assert_array_equal(traces[1].noise_std, noise[1])
    assert out[0]["log"] == "a"
    np.testing.assert_allclose(out[0]["rms_error"], [0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(out[1]["rms_error"], [0.1, 0.4 / np.sqrt(2)], rtol=1e-12)
    np.testing.assert_allclose(out[1]["nrmse"][0], 0.1 / np.std(logs[1].q[:50, 0]), rtol=1e-12)


def test_prediction_entry_scores_moving_channels_and_flags_still_ones():
    log = smooth_log(101)
    log = Log(log.t + 2.0, log.q, log.tau, None, {}, "p")
    simulated = log.q + np.array([0.01, 0.02])
    noise = np.array([1e-4, 0.5])  # channel 1 moves less than 2 noise stds
    entry = metrics.prediction_entry("holdout", log, simulated, noise, Status(np.int32(0), 0, 0.0))
    assert entry["kind"] == "holdout" and entry["log"] == "p" and entry["ok"] is True
    assert entry["start_s"] == pytest.approx(2.0) and entry["duration_s"] == pytest.approx(1.0)
    assert entry["below_noise"] == [False, True]
    assert entry["nrmse"][1] is None
    assert entry["nrmse"][0] == pytest.approx(0.01 / np.std(log.q[:, 0]), rel=1e-9)
    np.testing.assert_allclose(entry["rmse"], [0.01, 0.02], rtol=1e-9)
    np.testing.assert_allclose(entry["rmse_over_noise"], [100.0, 0.04], rtol=1e-9)


def test_failed_prediction_is_reported_not_scored():
    log = smooth_log(101)
    simulated = log.q.copy()
    simulated[40:] = np.nan
    entry = metrics.prediction_entry(
        "open_loop", log, simulated, np.ones(2), Status(np.int32(NONFINITE), 40, 0.4)
    )
    assert entry["ok"] is False
    assert entry["nrmse"] is None and entry["rmse"] is None and entry["rmse_over_noise"] is None
    assert entry["failure"].startswith("failed at t = 0.4 s (step 40): the state diverged")
    quiet = metrics.prediction_entry("open_loop", log, simulated, np.ones(2), Status(np.int32(0), 0, 0.0))
    assert quiet["failure"] == "the prediction is not finite"


# -- Gauss-Newton on a segment's initial state (predictions fit it this way) --


def test_damped_gauss_newton_solves_a_linear_least_squares_problem():
    A = jnp.asarray([[1.0, 2.0], [3.0, -1.0], [0.5, 0.5]])
    b = jnp.asarray([1.0, 2.0, -1.0])
    y = gauss_newton.damped_gauss_newton(lambda y: A @ y - b, jnp.zeros(2), 2)
    np.testing.assert_allclose(y, np.linalg.lstsq(A, b, rcond=None)[0], rtol=1e-6)


def test_damped_gauss_newton_converges_on_a_nonlinear_residual():
    def residual(y):
        return jnp.stack([y[0] ** 2 - 4.0, 3.0 * (y[1] - 1.0), y[0] * y[1] - 2.0])

    y = gauss_newton.damped_gauss_newton(residual, jnp.asarray([1.0, 0.0]), 10)
    np.testing.assert_allclose(y, [2.0, 1.0], rtol=1e-8)
    few = gauss_newton.damped_gauss_newton(residual, jnp.asarray([1.0, 0.0]), 1)
    assert 0.0 < float(jnp.sum(residual(few) ** 2)) < float(jnp.sum(residual(jnp.asarray([1.0, 0.0])) ** 2))


def test_damped_gauss_newton_keeps_the_best_point_when_steps_fail():
    """A residual that is NaN away from the start (a diverged rollout): the start comes back."""
    y0 = jnp.asarray([0.5, -0.25])

    def residual(y):
        return jnp.where(jnp.all(y == y0), y - 1.0, jnp.nan)

    np.testing.assert_array_equal(gauss_newton.damped_gauss_newton(residual, y0, 5), y0)


def test_gauss_newton_blocks_refuse_an_unknown_jacobian_method():
    with pytest.raises(ValueError, match="jacobian must be 'fd' or 'jvp', got 'bfgs'"):
        gauss_newton.evaluator(None, None, None, "bfgs")


# -- the problem: bounds, priors, segments, fixed values and noise levels (no rollout: n_sub given) --


def sidecar_log(n_samples=101, dt=0.01, mass=(0.4,), noise=None, source="a"):
    log = smooth_log(n_samples, dt, source)
    meta = {"section_mass_kg": list(mass)} | ({"measurement_noise": noise} if noise else {})
    return Log(log.t, log.q, log.tau, None, meta, source)


def test_problem_bounds_and_priors_land_on_their_fields_in_log_space():
    prob = make_problem(
        [sidecar_log()], free=("kb", "damping"), bounds={"damping": (0.0, 5.0), "kb": ([0.5], [2.0])},
        priors={"kb": (1.5, 0.25)}, noise_std=1e-3, n_sub=1,
    )  # fmt: skip
    np.testing.assert_allclose(prob.lower, [np.log(0.5), np.log(1e-300), np.log(1e-300)])
    np.testing.assert_allclose(prob.upper, np.log([2.0, 5.0, 5.0]))
    np.testing.assert_array_equal(prob.prior_mean[0], 1.5)
    np.testing.assert_array_equal(prob.prior_std[0], 0.25)
    assert np.isnan(prob.prior_mean[1:]).all() and np.isnan(prob.prior_std[1:]).all()
    free = make_problem([sidecar_log()], free=("kb", "ke"), noise_std=1e-3, n_sub=1)
    assert np.isneginf(free.lower).all() and np.isposinf(free.upper).all()


@pytest.mark.parametrize(
    "change, message",
    [
        ({"bounds": {"ke": (1.0, 2.0)}}, r"bounds given for 'ke', which is not free \(\('kb',\)\)"),
        ({"priors": {"mass": (1.0, 2.0)}}, r"prior given for 'mass', which is not free"),
        ({"priors": {"kb": (1.0, 0.0)}}, "prior std for kb must be positive, got 0.0"),
        ({"robust": "l1"}, r"robust must be None or one of \('huber', 'cauchy'\), got 'l1'"),
        ({"robust_scale": 0.0}, "robust_scale must be a positive number of noise stds, got 0.0"),
        ({"robust_scale": np.inf}, "robust_scale must be a positive number of noise stds, got inf"),
        ({"noise_std": [1e-3, 0.0]}, "a: measurement noise levels must be positive"),
        ({"model": PCC(2)}, "PCC has 2 sections, the logs 1"),
    ],
)
def test_problem_refuses_bad_arguments_by_name(change, message):
    with pytest.raises(ValueError, match=message):
        make_problem([sidecar_log()], **({"free": ("kb",), "noise_std": 1e-3, "n_sub": 1} | change))


def test_problem_segments_from_the_segment_duration_and_the_holdout():
    prob = make_problem([sidecar_log(101)], free=("kb",), noise_std=1e-3, n_sub=3, segment_s=0.2)
    assert prob.segments.length == 21 and prob.segments.start == (0, 21, 42, 63)
    assert prob.n_sub == 3 and prob.free_states and prob.robust is None
    held = make_problem([sidecar_log(101)], free=("kb",), noise_std=1e-3, n_sub=1, segment_s=0.2, holdout=0.4)
    assert held.segments.start == (0, 21)  # 61 samples fitted: the last 40 % held out
    assert problem.train_stop([sidecar_log(101), sidecar_log(90)], 0.25) == 68
    tiny = make_problem([sidecar_log(101)], free=("kb",), noise_std=1e-3, n_sub=1, segment_s=0.0)
    assert tiny.segments.length == 4
    whole = make_problem([sidecar_log(101)], free=("kb",), noise_std=1e-3, n_sub=1, segment_s=5.0)
    assert whole.segments.length == 101 and whole.segments.count == 1


def test_problem_starts_from_the_fixed_values_the_sidecar_and_placeholders():
    log = sidecar_log(mass=(0.7,))
    prob = make_problem([log], free=("kb",), fixed={"ke": 321.0}, noise_std=1e-3, n_sub=1)
    np.testing.assert_array_equal(prob.base.mass, [0.7])
    np.testing.assert_array_equal(prob.base.ke, [321.0])
    np.testing.assert_allclose(prob.base.rest_length, [np.mean(log.q[:, 0])])
    assert float(prob.base.gravity) == 9.81
    assert problem.placeholder_fields([log], prob.free, {"ke": 321.0}) == ["rest_length", "damping"]
    fixed = Params(mass=[0.2], kb=2.0, ke=600.0, rest_length=0.35, damping=[1.0, 0.05])
    assert make_problem([log], free=("kb",), fixed=fixed, noise_std=1e-3, n_sub=1).base is fixed
    assert problem.placeholder_fields([log], prob.free, fixed) == []
    bare = Log(log.t, log.q, log.tau, None, {}, "bare")
    with pytest.raises(ValueError, match="section masses are unknown"):
        make_problem([bare], free=("kb",), noise_std=1e-3, n_sub=1)
    assert make_problem([bare], free=("mass",), noise_std=1e-3, n_sub=1).free.names == ("mass",)
    np.testing.assert_array_equal(
        make_problem([bare], free=("kb",), fixed={"mass": [0.3]}, noise_std=1e-3, n_sub=1).base.mass, [0.3]
    )
    assert problem.placeholder_fields([bare], prob.free, None) == ["mass", "ke", "rest_length", "damping"]


def test_noise_levels_given_else_from_the_sidecar_else_estimated():
    noisy = sidecar_log(noise={"d_std_m": 1e-4, "kappa_std_per_m": 2e-3})
    plain = sidecar_log()
    given, sidecar = problem.noise_levels([noisy, plain], 5e-3, 0.05)
    np.testing.assert_array_equal(given, [5e-3, 5e-3])
    np.testing.assert_array_equal(sidecar, [5e-3, 5e-3])
    from_sidecar, estimated = problem.noise_levels([noisy, plain], None, 0.05)
    np.testing.assert_allclose(from_sidecar, [1e-4, 2e-3])
    np.testing.assert_allclose(estimated, estimate_noise(plain.q, plain.dt, 0.05))


def test_problem_maps_variables_to_params_and_back():
    prob = make_problem([sidecar_log()], free=("kb", "ke"), noise_std=1e-3, n_sub=1)
    start = prob.base.replace(kb=2.0, ke=500.0)
    theta = prob.variables(start)
    np.testing.assert_allclose(theta.log_params, np.log([2.0, 500.0]))
    np.testing.assert_array_equal(theta.states, prob.segments.y0)
    np.testing.assert_allclose(prob.params(theta).ke, [500.0])
    np.testing.assert_allclose(prob.params(theta.log_params).kb, [2.0])
    np.testing.assert_allclose(prob.variables().log_params, np.log([1.0, 1000.0]))
    assert prob.with_substeps(7).n_sub == 7 and prob.n_sub == 1


def test_robust_costs_and_their_weights_at_known_points():
    s = jnp.asarray([0.25, 4.0, 16.0])  # squared residuals; scale 2: threshold s = 4
    np.testing.assert_allclose(problem.robust_cost(s, None, 2.0), s)
    np.testing.assert_allclose(problem.robust_cost(s, "huber", 2.0), [0.25, 4.0, 2 * 2 * 4 - 4])
    np.testing.assert_allclose(problem.robust_cost(s, "cauchy", 2.0), 4 * np.log1p(np.asarray(s) / 4))
    np.testing.assert_allclose(problem.robust_weight(s, None, 2.0), 1.0)
    np.testing.assert_allclose(problem.robust_weight(s, "huber", 2.0), [1.0, 1.0, 0.5])
    np.testing.assert_allclose(problem.robust_weight(s, "cauchy", 2.0), 1 / (1 + np.asarray(s) / 4))


def test_prior_residuals_only_where_a_prior_is_given():
    r = problem.prior_residuals(jnp.log(jnp.asarray([2.0, 3.0])), jnp.asarray([1.5, np.nan]),
                                jnp.asarray([0.25, np.nan]))  # fmt: skip
    np.testing.assert_allclose(r, [2.0, 0.0])


def test_logs_are_taken_one_or_many_and_an_empty_list_is_refused():
    log = sidecar_log()
    assert problem.as_logs(log) == [log] and problem.as_logs([log, log]) == [log, log]
    with pytest.raises(ValueError, match="fit: no logs given"):
        problem.as_logs([])
    assert problem.model_for([log], None) == PCC(1)


# -- Levenberg-Marquardt and its dense system, on residuals written out here (no rollout) --


def synthetic_blocks(residual, n_params):
    """`blocks(theta, states)` of `residual(theta, states) -> (S, R)`, as `gauss_newton.evaluator`'s."""

    def blocks(theta, states):
        theta, states = jnp.asarray(theta), jnp.asarray(states)
        r = residual(theta, states)
        Jt = jax.jacfwd(residual, 0)(theta, states)  # (S, R, P)
        Jy = jnp.einsum("srtx->srx", jax.jacfwd(residual, 1)(theta, states))  # each segment's own state
        return gauss_newton.NormalEquations(
            cost=jnp.sum(r**2), r=r, Htt=jnp.einsum("srp,srk->pk", Jt, Jt), gt=jnp.einsum("srp,sr->p", Jt, r),
            Hty=jnp.einsum("srp,sry->spy", Jt, Jy), Hyy=jnp.einsum("srx,sry->sxy", Jy, Jy),
            gy=jnp.einsum("sry,sr->sy", Jy, r),
        )  # fmt: skip

    return blocks


def rosenbrock(theta, states):
    """Rosenbrock's residuals in the parameters, one row per segment; minimum at theta = (1, 1)."""
    r = jnp.stack([10.0 * (theta[1] - theta[0] ** 2), 1.0 - theta[0]])
    return jnp.broadcast_to(r, (states.shape[0], 2))


def lm_problem(free_states=False, **kw):
    return make_problem(
        [sidecar_log()], free=("kb", "ke"), free_states=free_states, noise_std=1e-3, n_sub=1,
        segment_s=0.5, **kw,
    )  # fmt: skip


def test_levenberg_marquardt_finds_the_rosenbrock_minimum():
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([-1.2, 1.0]), prob.segments.y0)
    calls = []
    solution, at = solvers.levenberg_marquardt(
        prob, synthetic_blocks(rosenbrock, 2), start, max_iter=100, callback=lambda *a: calls.append(a)
    )
    np.testing.assert_allclose(solution.variables.log_params, [1.0, 1.0], atol=1e-6)
    assert solution.converged and solution.cost < 1e-12 and solution.history[0] == pytest.approx(24.2)
    assert all(b < a for a, b in zip(solution.history, solution.history[1:]))  # accepted steps only
    assert [c[0] for c in calls] == list(range(1, solution.iterations + 1)) and len(calls) == len(
        solution.history
    ) - 1
    assert calls[-1][1] == solution.cost
    np.testing.assert_array_equal(solution.variables.states, prob.segments.y0)  # states fixed
    np.testing.assert_allclose(float(at.cost), solution.cost)


def test_levenberg_marquardt_stops_at_max_iter_and_keeps_to_the_bounds():
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([-1.2, 1.0]), prob.segments.y0)
    short, _ = solvers.levenberg_marquardt(prob, synthetic_blocks(rosenbrock, 2), start, max_iter=2)
    assert short.iterations == 2 and not short.converged and short.message == "reached max_iter"
    bounded = lm_problem(bounds={"kb": (np.exp(-2.0), np.exp(0.5))})  # theta[0] <= 0.5
    solution, _ = solvers.levenberg_marquardt(bounded, synthetic_blocks(rosenbrock, 2), start, max_iter=100)
    assert solution.variables.log_params[0] == pytest.approx(0.5, abs=1e-6)
    assert solution.variables.log_params[1] == pytest.approx(0.25, abs=1e-3)
    assert solution.cost == pytest.approx(0.25, rel=1e-5)  # (1 - 0.5)^2 at the bound


def test_levenberg_marquardt_refuses_a_start_whose_rollout_fails():
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([1.0, 1.0]), prob.segments.y0)
    with pytest.raises(ValueError, match="the simulation from the initial estimate fails"):
        solvers.levenberg_marquardt(prob, synthetic_blocks(lambda t, y: rosenbrock(t, y) * jnp.inf, 2), start)


def test_levenberg_marquardt_moves_each_segment_state_with_the_parameters():
    """Free states: each segment's residual wants its own state at a target that depends on theta."""
    prob = lm_problem(free_states=True)
    S = prob.segments.count
    target = jnp.arange(S * 4.0).reshape(S, 4) / 10.0

    def residual(theta, states):
        return jnp.concatenate([rosenbrock(theta, states), states - target * theta[0]], axis=1)

    start = problem.Variables(jnp.asarray([-1.2, 1.0]), jnp.zeros((S, 4)))
    solution, _ = solvers.levenberg_marquardt(prob, synthetic_blocks(residual, 2), start, max_iter=100)
    np.testing.assert_allclose(solution.variables.log_params, [1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(solution.variables.states, target, atol=1e-6)


def test_assembled_system_is_the_dense_normal_equations_with_the_priors():
    prob = lm_problem(free_states=True, priors={"ke": (2.0, 0.5)})
    S = prob.segments.count
    rng = np.random.default_rng(3)
    A, B = jnp.asarray(rng.normal(size=(S, 5, 2))), jnp.asarray(rng.normal(size=(S, 5, 4)))

    def residual(theta, states):  # linear in both
        return jnp.einsum("srp,p->sr", A, theta) + jnp.einsum("sry,sy->sr", B, states) - 1.0

    theta, states = jnp.asarray([0.3, -0.2]), jnp.asarray(rng.normal(size=(S, 4)))
    H, g, cost = solvers.assemble(prob, synthetic_blocks(residual, 2)(theta, states), np.asarray(theta))

    def full(x):  # every residual, the prior's last, over [theta, states_1, states_2, ...]
        t, y = x[:2], x[2:].reshape(S, 4)
        return jnp.concatenate([residual(t, y).reshape(-1), ((jnp.exp(t[1]) - 2.0) / 0.5)[None]])

    x = jnp.concatenate([theta, states.reshape(-1)])
    J, r = jax.jacfwd(full)(x), full(x)
    np.testing.assert_allclose(H, J.T @ J, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g, J.T @ r, rtol=1e-12, atol=1e-12)
    assert cost == pytest.approx(float(r @ r), rel=1e-12)
    fixed = lm_problem(priors={"ke": (2.0, 0.5)})
    Ht, gt, _ = solvers.assemble(fixed, synthetic_blocks(residual, 2)(theta, states), np.asarray(theta))
    np.testing.assert_allclose(Ht, (J.T @ J)[:2, :2], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gt, (J.T @ r)[:2], rtol=1e-12, atol=1e-12)


def test_optimizers_by_name():
    assert solvers.make_optimizer("lbfgs") is not None and solvers.make_optimizer("adam", 0.1) is not None
    with pytest.raises(ValueError, match=r"optimizer must be one of \('lbfgs', 'adam'\), got 'sgd'"):
        solvers.make_optimizer("sgd")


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
