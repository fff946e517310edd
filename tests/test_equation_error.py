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
from jaxsoft.identify import equation_error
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
    params, info = equation_error.initialize(MODEL, [exact], free_set(free), base)
    assert info_warnings(info) == []
    for name in ("mass", "kb", "ke", "rest_length", "damping"):
        np.testing.assert_allclose(getattr(params, name), getattr(TRUE, name), rtol=1e-4, err_msg=name)


def test_equation_error_warns_when_the_data_do_not_determine_a_field():
    """A log that never bends does not determine kb: warned, and kb keeps its starting value."""
    params, info = equation_error.initialize(
        MODEL, [exact_log(straight=True)], free_set(("kb", "ke")), TRUE.replace(kb=0.5, ke=100.0)
    )
    warnings = info_warnings(info)
    assert any("do not determine" in w and "kb[1]" in w and "ke[1]" not in w for w in warnings), warnings
    assert any(w.startswith("equation error: kb[1] estimated <= 0 or undetermined") for w in warnings), (
        warnings
    )
    np.testing.assert_array_equal(params.kb, [0.5])
    np.testing.assert_allclose(params.ke, TRUE.ke, rtol=1e-4)
