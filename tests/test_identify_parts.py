"""The identification's small parts through their public functions: the free-parameter
vector (`parameterization`), the fit's segments (`segments`) and its scores (`metrics`).

Written for the mutation run (issue 15, `benchmarks/mutation.py`): fast, no rollout, each
test names the behaviour a user relies on.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import PCC, Params
from jaxsoft.identify import metrics, output_error, problem
from jaxsoft.identify.parameterization import FITTABLE, FreeSet, as_params
from jaxsoft.identify.problem import make_problem
from jaxsoft.identify.segments import make_segments, spread_over_devices
from jaxsoft.identify.smoothing import estimate_noise, smoothed_states
from jaxsoft.integrate import NONFINITE, Status
from jaxsoft.io import Log
from jaxsoft.models.analysis import natural_frequencies_and_rate

TWO = Params(mass=[0.4, 0.3], kb=[2.0, 3.0], ke=[600.0, 500.0], rest_length=[0.35, 0.3],
             damping=[1.0, 2.0, 0.05, 0.07])  # fmt: skip

# -- parameterization: which entries are free, and their log-space vector --


def test_fittable_fields_are_every_params_field_but_gravity():
    assert FITTABLE == ("mass", "kb", "ke", "rest_length", "damping", "rayleigh", "loss_time")


def test_a_scalar_field_has_one_entry_and_keeps_its_shape():
    free = FreeSet(("rayleigh", "kb"), 2)
    assert free.size == 3 and free.labels() == ["rayleigh", "kb[1]", "kb[2]"]
    base = Params(mass=[0.3, 0.2], kb=0.1, ke=10.0, rest_length=0.3)
    theta = free.pack(base.replace(rayleigh=0.5))
    np.testing.assert_allclose(theta, np.log([0.5, 0.1, 0.1]))
    assert free.unpack(jnp.asarray(theta), base).rayleigh.shape == ()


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


def test_problem_built_by_hand_defaults_to_free_states_one_substep_and_least_squares():
    made = make_problem([sidecar_log()], free=("kb",), noise_std=1e-3, n_sub=2)
    by_hand = problem.Problem(made.segments, made.base, made.prior_mean, made.prior_std, made.lower,
                              made.upper, made.model, made.free)  # fmt: skip
    assert by_hand.free_states is True and by_hand.n_sub == 1
    assert by_hand.robust is None and by_hand.robust_scale == 1.0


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


# -- output_error.substeps: RK4 sub-steps from the fastest mode and the damped rate --

ONE = Params(mass=[0.4], kb=2.0, ke=600.0, rest_length=0.35, damping=[1.0, 0.05])


def _modes(params, dt):
    """`(omegas (8, 2), rates (8,))` at the 8 states `substeps` probes of
    `smooth_log(101, dt)`, and that log."""
    log = smooth_log(101, dt)
    probes = jnp.asarray(log.q[np.linspace(0, 100, 8).astype(int)])
    modes = jax.jit(jax.vmap(natural_frequencies_and_rate, (None, None, 0)), static_argnums=0)
    return [np.asarray(x) for x in modes(PCC(1), params, probes)], log


def test_substeps_take_the_larger_of_the_accuracy_and_the_stability_counts():
    (omegas, rates), log = _modes(ONE, 0.01)
    omega, rate = float(np.max(omegas)), float(np.max(rates))
    n_sub, omega_max = output_error.substeps(PCC(1), ONE, [log])
    assert omega_max == omega and n_sub == max(math.ceil(omega * 0.01 / 0.5), math.ceil(rate * 0.01 / 2.0))
    assert output_error.substeps(PCC(1), ONE, [log], omega_dt=0.05)[0] == math.ceil(omega * 0.01 / 0.05)
    heavy = ONE.replace(damping=[1.0, 50.0])  # the curvature joint's damped rate rules
    heavy_rate = float(np.max(_modes(heavy, 0.01)[0][1]))
    assert output_error.substeps(PCC(1), heavy, [log])[0] == math.ceil(heavy_rate * 0.01 / 2.0) > n_sub
    slow = ONE.replace(ke=1e-3, kb=1e-4, damping=1e-4)
    assert output_error.substeps(PCC(1), slow, [log])[0] == 1  # at least one


def test_a_mode_faster_than_the_samples_resolve_needs_only_a_stable_substep():
    """An axial mode above the Nyquist rate pi / dt (314 rad/s at 100 Hz) shows in the log
    only aliased: the accuracy count follows the modes below it, while the damped rate's
    stability count holds for all (11 sub-steps, not the 43 of `omega_max h <= 0.5`).
    Sampled ten times finer, the axial mode is resolved and sets the accuracy count; with
    Kelvin-Voigt loss times (fitted through the fastest modes) the aliased modes count too,
    to `omega h <= 2 omega_dt`."""
    stiff = ONE.replace(ke=6e5)  # bending about 61 rad/s, axial about 2.1e3 rad/s
    for dt, axial_resolved in ((0.01, False), (0.001, True)):
        (omegas, rates), log = _modes(stiff, dt)
        n_sub, omega_max = output_error.substeps(PCC(1), stiff, [log])
        assert omega_max == np.max(omegas) and (omega_max < np.pi / dt) == axial_resolved
        accuracy = np.max(omegas if axial_resolved else omegas[:, 0]) * dt / 0.5
        assert n_sub == max(math.ceil(accuracy), math.ceil(np.max(rates) * dt / 2.0))
        assert (n_sub == math.ceil(omega_max * dt / 0.5)) == axial_resolved
    material = stiff.replace(loss_time=[1e-6, 1e-6])
    (omegas, _), log = _modes(material, 0.01)
    aliased = math.ceil(np.max(omegas) * 0.01 / (output_error.ALIASED_OMEGA_FACTOR * 0.5))
    assert output_error.substeps(PCC(1), material, [log])[0] == aliased > 11


def test_the_stability_bound_keeps_a_margin_inside_rk4s_stability_region():
    """RK4's amplification `1 + z + z^2/2 + z^3/6 + z^4/24` has modulus <= 1 for every `z`
    of the left half plane with `|z| <= 2.61`, not at 2.62 (near 123 degrees); the sub-step
    rule's `STABLE_RATE_H` stays more than 25 % below that, for states the probes miss."""
    angles = np.exp(1j * np.radians(np.linspace(90.0, 180.0, 3601)))

    def worst(radius):
        z = radius * angles
        return np.max(np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24))

    assert worst(2.61) <= 1.0 < worst(2.62)
    assert 1.25 * output_error.STABLE_RATE_H < 2.61


def test_kelvin_voigt_count_holds_a_ringing_aliased_mode_to_its_accuracy():
    """A lightly damped axial mode (2.1e3 rad/s, loss time 0.1 ms) above the Nyquist rate
    of 100 Hz samples, excited by a force step: the open loop with the count `substeps_at`
    chooses (22, `omega h <= 1`) is within 3e-4 of the motion's range of one with 8 times
    as many sub-steps; with the stability count alone (11) it is more than 10 times off."""
    params = ONE.replace(ke=6e5, damping=[0.0, 0.0], loss_time=[1e-4, 1e-3])
    dt, t = 0.01, np.arange(101) * 0.01
    tau = np.stack([20.0 * np.sin(7.0 * t) + 50.0 * (t > 0.3), 0.5 * np.sin(3.0 * t)], axis=1)
    y0 = jnp.array([0.35, 0.5, 0.0, 0.0])
    n_sub, _ = output_error.substeps_at(PCC(1), params, [y0[:2]], dt)
    rate = float(output_error._probe(PCC(1), params, y0[:2])[1])
    stable = math.ceil(rate * dt / output_error.STABLE_RATE_H)
    reference = output_error.open_loop(PCC(1), params, y0, tau, dt, 8 * n_sub)[0]

    def error(n):
        return np.max(np.abs(output_error.open_loop(PCC(1), params, y0, tau, dt, n)[0] - reference)[:, 0])

    span, chosen = np.ptp(reference[:, 0]), error(n_sub)
    assert n_sub == 22 and stable == 11
    assert chosen < 3e-4 * span and error(stable) > 10 * chosen


def test_substeps_refuse_a_count_above_the_cap_and_a_non_finite_mode():
    log = smooth_log(101, 0.01)
    with pytest.raises(
        ValueError, match=r"needs \d+ RK4 sub-steps per sample of 0.01 s, above the cap of 2000"
    ):
        output_error.substeps(PCC(1), ONE.replace(ke=6e11), [log])
    q = log.q.copy()
    q[0] = np.nan  # one probed state without a finite mode: refused, not skipped
    with pytest.raises(ValueError, match="the model's fastest mode is not finite at the logged states"):
        output_error.substeps(PCC(1), ONE, [Log(log.t, q, log.tau, None, {}, "a")])


def test_open_loop_compiles_once_whatever_the_log_length_and_substeps():
    """A stiffer estimate asks for more sub-steps, and a prediction may be of a log of any
    length: neither may cost a new compile (the open loop runs in pieces of one program)."""
    logs = [smooth_log(41, 0.01), smooth_log(2 * output_error.OPEN_LOOP_CHUNK + 31, 0.01)]
    output_error.open_loop_chunk.clear_cache()  # whatever an earlier test compiled
    runs = [
        output_error.open_loop(PCC(1), ONE, *output_error.open_loop_arguments(log, 1)[:3], np.int32(n))
        for log in logs
        for n in (1, 2, 5)
    ]
    assert output_error.open_loop_chunk._cache_size() == 1
    assert all(int(status.code) == 0 for _, status in runs)
    assert runs[0][0].shape == (41, 2) and runs[3][0].shape == (logs[1].t.size, 2)
    errors = [float(np.max(np.abs(run[0] - runs[2][0]))) for run in runs[:2]]
    assert errors[0] > errors[1] > 0.0  # each count is used, and more sub-steps converge


def test_open_loop_in_pieces_is_the_rollout_in_one_piece():
    """Across the pieces' joins the state and the inputs' times carry on: the same samples as
    one rollout of the whole log, to rounding; a failure reports its step and time in the
    whole log, and every sample after it is NaN."""
    log = smooth_log(2 * output_error.OPEN_LOOP_CHUNK + 31, 0.01)
    y0, tau, dt, _ = output_error.open_loop_arguments(log, 1)
    whole = jax.jit(output_error.simulated_joints, static_argnums=(0, 6))
    expected, _ = whole(PCC(1), ONE, y0, tau, dt, np.int32(3), False)
    q, status = output_error.open_loop(PCC(1), ONE, y0, tau, dt, np.int32(3))
    assert int(status.code) == 0 and int(status.step) == -1
    np.testing.assert_allclose(q, expected, rtol=1e-12, atol=1e-14)
    stiff = tau.at[150:].set(1e9)  # a huge force from sample 150 on (in the second piece)
    _, expected = whole(PCC(1), ONE, y0, stiff, dt, np.int32(3), False)
    q, status = output_error.open_loop(PCC(1), ONE, y0, stiff, dt, np.int32(3))
    assert int(status.code) == int(expected.code) != 0 and int(status.step) == int(expected.step) > 100
    assert float(status.time) == pytest.approx(float(expected.time), rel=1e-12)
    bad = int(status.step) + 1
    assert np.all(np.isfinite(q[:bad])) and np.all(np.isnan(q[bad + 1 :]))
