"""Equation-error initializer (`identify/equation_error.py`) on noise-free inverse-dynamics data.

Written against bugs that once passed every other test (issue 15); each test names the
bug it catches, and was checked by putting the bug in by hand: it fails with the bug and
passes without. Fast, so that the mutation run (`benchmarks/mutation.py`) can run it for
every mutant.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import PCC, Params
from jaxsoft.identify import equation_error, smoothing
from jaxsoft.identify.parameterization import FreeSet
from jaxsoft.io import Log

# -- equation error: noise-free data from inverse dynamics, each combination of free fields --

MODEL = PCC(1)
TRUE = Params(mass=[0.4], kb=2.0, ke=600.0, rest_length=0.35, damping=[1.0, 0.05])
WRONG = Params(mass=[0.1], kb=0.5, ke=100.0, rest_length=0.2, damping=[0.1, 0.01])


def free_set(names):
    """The identification's free-field set (one place to adapt if its type changes)."""
    return FreeSet(tuple(names), MODEL.n_sections)


def info_warnings(info):
    """The initializer's warnings (one place to adapt if `info` becomes a dataclass)."""
    return info["warnings"] if isinstance(info, dict) else info.warnings


def exact_log(straight=False):
    """A smooth multi-sine `q(t)` (5 s at 200 Hz) and `tau = M qdd + N` from the true params:
    the equations hold exactly, up to the Savitzky-Golay derivative error. `straight`: the
    curvature stays zero."""
    t = np.arange(1001) * 0.005
    w = 2 * np.pi * np.array([[0.4, 1.1, 1.7], [0.3, 0.9, 1.9]])
    a = np.array([[0.02, 0.01, 0.005], [1.5, 0.8, 0.4]])
    if straight:
        a[1] = 0.0
    phase = np.arange(3)[None, :] * 0.7
    offset = np.array([0.36, 0.0 if straight else 0.3])
    s = np.sin(w[None] * t[:, None, None] + phase)
    c = np.cos(w[None] * t[:, None, None] + phase)
    q = offset + np.sum(a * s, axis=-1)
    qd = np.sum(a * w * c, axis=-1)
    qdd = -np.sum(a * w**2 * s, axis=-1)

    def tau_of(q_, qd_, qdd_):
        M, N = MODEL.dynamics_terms(TRUE, q_, qd_)
        return M @ qdd_ + N

    tau = np.asarray(jax.jit(jax.vmap(tau_of))(jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd)))
    return Log(t=t, q=q, tau=tau, qd=None, meta={}, source="exact")


@pytest.fixture(scope="module")
def exact():
    return exact_log()


@pytest.mark.parametrize(
    "free",
    [
        ("ke",),  # ke free, rest length fixed: the column is ke (d - d*)
        ("kb", "ke", "damping"),
        ("rest_length",),  # ke fixed: the column of c = ke d* gives d* = c / ke
        ("ke", "rest_length"),
        ("mass",),
        ("mass", "kb", "ke", "rest_length", "damping"),
    ],
)
def test_equation_error_recovers_the_free_fields_and_keeps_the_fixed(exact, free):
    """Catches: the sign of the `ke d*` column flipped when `ke` is free and `rest_length`
    fixed (or any column of a free/fixed combination built wrongly)."""
    base = TRUE.replace(**{name: getattr(WRONG, name) for name in free})
    params, info = initialized(MODEL, [exact], free_set(free), base)
    assert info_warnings(info) == []
    for name in ("mass", "kb", "ke", "rest_length", "damping"):
        np.testing.assert_allclose(getattr(params, name), getattr(TRUE, name), rtol=1e-4, err_msg=name)


def test_equation_error_warns_when_the_data_do_not_determine_a_field():
    """A log that never bends does not determine kb: warned, and kb keeps its starting value."""
    params, info = initialized(
        MODEL, [exact_log(straight=True)], free_set(("kb", "ke")), TRUE.replace(kb=0.5, ke=100.0)
    )
    warnings = info_warnings(info)
    assert any("do not determine" in w and "kb[1]" in w and "ke[1]" not in w for w in warnings), warnings
    assert any(w.startswith("equation error: kb[1] estimated <= 0 or undetermined") for w in warnings), (
        warnings
    )
    np.testing.assert_array_equal(params.kb, [0.5])
    np.testing.assert_allclose(params.ke, TRUE.ke, rtol=1e-4)


def initialized(*args, **kwargs):
    """`(params, estimate)` of `equation_error.initialize` (an `InitialEstimate`)."""
    estimate = equation_error.initialize(*args, **kwargs)
    return estimate.params, estimate


def info_field(info, name):
    """A field of the initializer's `info` (one place to adapt if it becomes a dataclass)."""
    return info[name] if isinstance(info, dict) else getattr(info, name)


def test_equation_error_uses_logged_rates_and_reports_its_system(exact):
    """With `qd` in the log, the rates come from it (qdd from its derivative); `info`
    gives the rows used, the unknowns, the rank and a finite condition number."""
    t, w = exact.t, 2 * np.pi * 0.4
    base = TRUE.replace(kb=0.5, ke=100.0)
    params, info = initialized(MODEL, [exact], free_set(("kb", "ke")), base)
    half = equation_error.smoothing_window(exact.dt, 0.05) // 2
    assert info_field(info, "rows") == t.size - 2 * half
    assert info_field(info, "n_unknowns") == 2 and info_field(info, "rank") == 2
    assert 1.0 <= info_field(info, "condition") < 1e6
    wrong_rates = Log(
        t=t, q=exact.q, tau=exact.tau, qd=np.sin(w * t)[:, None] * [1.0, 1.0], meta={}, source="x"
    )
    biased, _ = initialized(MODEL, [wrong_rates], free_set(("kb", "ke")), base)
    assert not np.allclose(biased.ke, params.ke, rtol=0.01)  # the logged rates were used


def test_equation_error_strides_long_logs_to_max_rows(exact):
    long = Log(
        t=np.arange(3 * exact.t.size) * exact.dt,
        q=np.tile(exact.q, (3, 1)),
        tau=np.tile(exact.tau, (3, 1)),
        qd=None,
        meta={},
        source="long",
    )
    _, info = initialized(MODEL, [long, exact], free_set(("ke",)), TRUE)
    half = equation_error.smoothing_window(exact.dt, 0.05) // 2
    rows = np.arange(half, long.t.size - half)
    expected = rows[:: int(np.ceil(rows.size / equation_error.MAX_ROWS))].size + exact.t.size - 2 * half
    assert info_field(info, "rows") == expected


def test_smoothing_window_is_odd_and_at_least_seven():
    assert equation_error.smoothing_window(0.005, 0.05) == 11
    assert equation_error.smoothing_window(0.02, 0.05) == 7
    assert equation_error.smoothing_window(0.001, 0.05) == 51
    assert equation_error.smoothing_window(0.001, 0.0) == 7


@pytest.mark.parametrize("n_samples", [9, 10, 200])
def test_smoothed_states_are_exact_on_a_cubic_including_the_ends(n_samples):
    """Local polynomials of degree 4 reproduce a cubic and its derivatives at every sample,
    the first and last half-window too, and short logs shrink the window."""
    dt = 0.001
    t = np.arange(n_samples) * dt
    coef = np.array([[0.3, 2.0, -40.0, 900.0], [1.0, -3.0, 50.0, -700.0]])  # per channel, rising powers
    q = sum(c[None, :] * t[:, None] ** k for k, c in enumerate(coef.T))
    qd = sum(k * c[None, :] * t[:, None] ** (k - 1) for k, c in enumerate(coef.T) if k >= 1)
    qdd = sum(k * (k - 1) * c[None, :] * t[:, None] ** (k - 2) for k, c in enumerate(coef.T) if k >= 2)
    smooth, rate, accel = equation_error.smoothed_states(q, dt)
    np.testing.assert_allclose(smooth, q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rate, qd, rtol=0, atol=1e-6 * np.abs(qd).max())
    np.testing.assert_allclose(accel, qdd, rtol=0, atol=1e-5 * np.abs(qdd).max())


def test_savgol_refuses_a_bad_window():
    x = np.zeros((20, 2))
    for window in (8, 5, 21):  # even; not above the order; longer than the data
        with pytest.raises(ValueError, match=f"need an odd window > order 5 and <= 20 samples, got {window}"):
            equation_error.savgol(x, window, 5)


def test_estimate_noise_recovers_white_noise_on_a_smooth_signal():
    """The residual of a projection smoother keeps `1 - c_0` of white noise's variance; the
    estimate divides it back out. A quartic signal leaves no residual of its own."""
    dt, sigma = 0.001, np.array([2e-4, 5e-3])
    t = np.arange(20000) * dt
    signal = np.stack([0.3 + 0.01 * (t / t[-1]) ** 4, 1.0 - (t / t[-1]) ** 3], axis=1)
    q = signal + sigma * np.random.default_rng(0).normal(size=signal.shape)
    np.testing.assert_allclose(smoothing.estimate_noise(q, dt), sigma, rtol=0.03)


def test_estimate_noise_caps_the_order_below_the_window():
    """At 100 Hz the 0.05 s window is the minimum 7 samples: any order above 5 means 5."""
    q = np.random.default_rng(1).normal(size=(300, 2))
    np.testing.assert_array_equal(
        smoothing.estimate_noise(q, 0.01, order=9), smoothing.estimate_noise(q, 0.01, order=5)
    )


def test_equation_error_without_any_excitation_of_the_free_field():
    """A log that never bends, kb alone free: its column is zero, nothing is determined."""
    params, info = initialized(MODEL, [exact_log(straight=True)], free_set(("kb",)), TRUE.replace(kb=0.5))
    assert info_field(info, "rank") == 0 and info_field(info, "condition") == float("inf")
    np.testing.assert_array_equal(params.kb, [0.5])


def test_equation_error_uses_at_most_max_rows_per_log(exact):
    """2001 usable rows are one too many: every second row is used."""
    n = 2001 + 2 * (equation_error.smoothing_window(exact.dt, 0.05) // 2)
    long = Log(
        t=np.arange(n) * exact.dt,
        q=np.tile(exact.q, (3, 1))[:n],
        tau=np.tile(exact.tau, (3, 1))[:n],
        qd=None,
        meta={},
        source="long",
    )
    _, info = initialized(MODEL, [long], free_set(("ke",)), TRUE)
    assert info_field(info, "rows") == 1001


def test_a_negative_estimate_falls_back_to_the_start(exact):
    """Curvature torques of the wrong sign make kb come out negative: warned, start kept."""
    flipped = Log(t=exact.t, q=exact.q, tau=exact.tau * [1.0, -1.0], qd=None, meta={}, source="flipped")
    params, info = initialized(MODEL, [flipped], free_set(("kb",)), TRUE.replace(kb=0.5, ke=100.0))
    warnings = info_warnings(info)
    assert any(
        w.startswith("equation error: kb[1] estimated <= 0 or undetermined: starting from") for w in warnings
    )
    np.testing.assert_array_equal(params.kb, [0.5])


def test_estimate_noise_default_window_is_50_ms():
    q = np.random.default_rng(2).normal(size=(400, 2))
    np.testing.assert_array_equal(
        smoothing.estimate_noise(q, 0.002), smoothing.estimate_noise(q, 0.002, window_s=0.05)
    )
    assert not np.array_equal(
        smoothing.estimate_noise(q, 0.002), smoothing.estimate_noise(q, 0.002, window_s=0.02)
    )


def test_savgol_derivative_without_a_step_is_per_sample():
    """`dt` defaults to one sample: the derivative of a ramp rising 3 per sample is 3."""
    x = np.stack([3.0 * np.arange(20.0), -0.5 * np.arange(20.0)], axis=1)
    np.testing.assert_allclose(smoothing.savgol(x, 7, 2, deriv=1), np.broadcast_to([3.0, -0.5], x.shape))
    np.testing.assert_allclose(
        smoothing.savgol(x, 7, 2, deriv=1, dt=0.5), np.broadcast_to([6.0, -1.0], x.shape)
    )
