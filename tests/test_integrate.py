"""RK4 rollouts: failure reporting, gradients (finite differences, bounded memory),
accuracy against scipy and diffrax, convergence order, inputs and chunked runs."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from jaxsoft import PCC, InputTable, Params, integrate, simulate
from jaxsoft.control import multisine, on_joint
from jaxsoft.integrate import NONFINITE, NONPOSITIVE_LENGTH, OK, SOLVERS, simulate_in_chunks


def arm(n):
    """A soft n-section PCC arm, bent upward, at rest, driven on its last curvature."""
    params = Params.soft_arm(n)
    q0 = jnp.concatenate([params.rest_length, jnp.linspace(0.5, 1.5, n)])
    inputs = on_joint(multisine([0.05, 0.02], [1.0, 3.0]), 2 * n - 1, 2 * n)
    return PCC(n), params, q0, jnp.zeros(2 * n), inputs


def rhs(model, params, inputs):
    n = model.n_sections * 2

    def f(t, y):
        q, qd = y[:n], y[n:]
        return jnp.concatenate([qd, model.acceleration(params, q, qd, inputs(t, q, qd))])

    return f


# -- failure reporting ------------------------------------------------------------------


def test_unstable_step_reports_nonfinite_with_step_and_time():
    """Far too large a step blows up: status NONFINITE, the step and time of the first
    non-finite state, NaN from then on, finite before, and a message suggesting a smaller dt."""
    model, params, q0, qd0, _ = arm(1)
    dt, t0 = 0.05, 2.0
    traj = simulate(model, params, q0, qd0, dt=dt, t1=2.0, t0=t0)
    # The blow-up may drive a length through zero before the state leaves the bound.
    assert int(traj.status.code) in (NONFINITE, NONPOSITIVE_LENGTH)
    k = int(traj.status.step)
    assert float(traj.status.time) == pytest.approx(t0 + (k + 1) * dt)
    # Sample j is the state after j steps: step k (0-based) produced sample k + 1.
    assert np.all(np.isfinite(np.asarray(traj.q[: k + 1])))
    assert np.all(np.isnan(np.asarray(traj.q[k + 1 :])))
    last = np.concatenate([np.asarray(traj.q[k]), np.asarray(traj.qd[k])])
    assert np.isfinite(last).all()
    assert np.abs(last).max() > 10 * np.abs(np.asarray(q0)).max()  # it was blowing up
    assert "smaller dt" in traj.message() and f"step {k}" in traj.message()


def test_finite_but_diverged_state_reports_nonfinite():
    """A state beyond DIVERGENCE_BOUND (here a curvature rate of 1e9 1/(m s)) is a failure
    at step 0, even though every number is still finite."""
    model, params, q0, _, _ = arm(1)
    qd0 = jnp.array([0.0, 1e9])
    traj = simulate(model, params, q0, qd0, dt=1e-3, t1=0.01)
    assert int(traj.status.code) == NONFINITE and int(traj.status.step) == 0
    assert np.all(np.isnan(np.asarray(traj.q[1:])))


def test_outside_jit_one_compilation_serves_every_parameter_value():
    """Calling simulate from Python twice with the same configuration but other parameter
    values and initial states reuses the compiled rollout (it used to recompile each call)."""
    model, params, q0, qd0, _ = arm(1)
    first = simulate(model, params, q0, qd0, dt=1e-3, t1=0.02)
    size = integrate._rollout_jit._cache_size()
    second = simulate(model, params.replace(kb=2.0 * params.kb), 1.01 * q0, qd0, dt=1e-3, t1=0.02)
    assert integrate._rollout_jit._cache_size() == size
    assert not np.allclose(np.asarray(first.q), np.asarray(second.q))


def test_collapsing_length_reports_nonpositive_length():
    """A constant pull that shortens section 1 past zero: status NONPOSITIVE_LENGTH at the
    first step whose result has d_1 <= 0; earlier samples have d_1 > 0."""
    model, params, _, qd0, _ = arm(1)
    q0 = jnp.array([1.1, 0.0])  # straight, no gravity: a 1-D mass-spring pulled shut
    pull = jnp.array([-1000.0, 0.0])
    traj = simulate(model, params.replace(gravity=0.0), q0, qd0, lambda t, q, qd: pull, dt=1e-3, t1=0.5)
    assert int(traj.status.code) == NONPOSITIVE_LENGTH
    k = int(traj.status.step)
    d = np.asarray(traj.q[:, 0])
    assert np.all(d[: k + 1] > 0) and np.all(np.isnan(d[k + 1 :]))
    assert d[k] < 0.05  # it was close to zero the step before
    assert float(traj.status.time) == pytest.approx((k + 1) * 1e-3)
    assert "collapsed" in traj.message()


def test_status_ok_and_vmap_reports_per_trajectory():
    """Under vmap each trajectory carries its own status."""
    model, params, q0, qd0, _ = arm(1)

    def run(dt_scale):  # dt is static: vary the stiffness instead, to make one unstable
        return simulate(model, params.replace(ke=params.ke * dt_scale), q0, qd0, dt=0.02, t1=1.0).status

    status = jax.vmap(run)(jnp.array([1.0, 1e4]))
    assert int(status.code[0]) == OK and int(status.code[1]) in (NONFINITE, NONPOSITIVE_LENGTH)
    assert int(status.step[0]) == -1 and np.isnan(float(status.time[0]))


# -- gradients --------------------------------------------------------------------------


def test_gradient_matches_central_finite_differences():
    """d(loss)/d(kb, ke, damping, q0) by reverse mode through a checkpointed rollout, vs
    central differences in float64."""
    model, params, q0, qd0, inputs = arm(1)

    def loss(theta):
        kb, ke, c, q_start = theta
        p = params.replace(kb=kb, ke=ke, damping=c)
        traj = simulate(model, p, q_start, qd0, inputs, dt=2e-3, t1=0.2, save_every=10)
        return jnp.sum(traj.q[:, 1:] ** 2) + jnp.sum(traj.q[:, :1])

    theta = (params.kb, params.ke, params.damping, q0)
    grad = jax.jit(jax.grad(loss))(theta)
    flat, unravel = jax.flatten_util.ravel_pytree(theta)
    g_flat = jax.flatten_util.ravel_pytree(grad)[0]
    f = jax.jit(lambda x: loss(unravel(x)))
    fd = []
    for i in range(flat.shape[0]):
        h = 1e-6 * max(1.0, abs(float(flat[i])))
        e = jnp.zeros_like(flat).at[i].set(h)
        fd.append((f(flat + e) - f(flat - e)) / (2 * h))
    np.testing.assert_allclose(np.asarray(g_flat), np.asarray(fd), rtol=1e-5, atol=1e-8)


def test_reverse_mode_through_100k_steps_has_bounded_memory():
    """jax.grad through 100 000 RK4 steps needs a few MiB of XLA temporaries: one state is
    kept per step and each step's internals are recomputed (jax.checkpoint). Keeping every
    intermediate would take ~28 KiB/step, ~2.8 GB here. The compiled program's own
    accounting, not a run (9 s here; benchmarks/bench_simulate.py measures the peak RSS of
    the same run, test_gradient_matches_central_finite_differences the gradient)."""
    model, params = PCC(1), Params.soft_arm(1)
    q0, qd0 = jnp.array([1.1, 0.5]), jnp.zeros(2)

    def loss(kb):
        traj = simulate(model, params.replace(kb=kb), q0, qd0, dt=1e-4, t1=10.0, save_every=100)
        return jnp.sum(traj.q**2)

    compiled = jax.jit(jax.grad(loss)).lower(params.kb).compile()
    temp_mib = compiled.memory_analysis().temp_size_in_bytes / 2**20
    assert temp_mib < 16, f"{temp_mib:.1f} MiB of temporaries"


# -- accuracy ---------------------------------------------------------------------------


def test_matches_scipy_solve_ivp():
    """Same right-hand side, scipy's DOP853 at rtol 1e-12: RK4 at dt = 1 ms agrees to its
    own truncation error (omega_max dt ~ 0.27 here)."""
    model, params, q0, qd0, inputs = arm(3)
    traj = simulate(model, params, q0, qd0, inputs, dt=1e-3, t1=0.5, save_every=50)
    f = jax.jit(rhs(model, params, inputs))
    ref = solve_ivp(
        lambda t, y: np.asarray(f(t, jnp.asarray(y))),
        (0.0, 0.5),
        np.concatenate([q0, qd0]),
        method="DOP853",
        t_eval=np.asarray(traj.t),
        rtol=1e-12,
        atol=1e-12,
    )
    assert ref.success
    err = np.abs(np.asarray(traj.q) - ref.y.T[:, :6])
    assert err.max() < 1e-7, err.max()
    assert err.max() > 0  # a real comparison, not the same computation


class _RK4(diffrax.AbstractERK):
    tableau = diffrax.ButcherTableau(
        a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
        b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
        b_error=np.zeros(4),
        c=np.array([0.5, 0.5, 1.0]),
    )
    interpolation_cls = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms):
        return 4


def test_matches_diffrax_rk4_tableau_to_rounding():
    """diffrax with the classical RK4 tableau and constant steps computes the same method:
    the trajectories agree to rounding."""
    model, params, q0, qd0, inputs = arm(2)
    traj = simulate(model, params, q0, qd0, inputs, dt=2e-3, t1=0.4, save_every=20)
    f = rhs(model, params, inputs)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, y, args: f(t, y)),
        _RK4(),
        t0=0.0,
        t1=0.4,
        dt0=2e-3,
        y0=jnp.concatenate([q0, qd0]),
        stepsize_controller=diffrax.ConstantStepSize(),
        saveat=diffrax.SaveAt(t0=True, steps=True),
        max_steps=200,
    )
    ys = np.asarray(sol.ys)[::20]  # every 20th step, as saved by simulate
    np.testing.assert_allclose(np.asarray(sol.ts)[::20], np.asarray(traj.t), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(traj.q), ys[:, :4], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(traj.qd), ys[:, 4:], rtol=0, atol=1e-10)


@pytest.mark.parametrize("solver, order", [("rk4", 4), ("semi_implicit_euler", 1)])
def test_convergence_order(solver, order):
    """Halving dt divides the end-state error by 2^order (16 for RK4, 2 for symplectic
    Euler). One compiled loop serves every dt (simulate itself is the scan of this step,
    checked against diffrax above)."""
    model, params, q0, qd0, inputs = arm(2)
    step = SOLVERS[solver]
    t1 = 0.24

    @jax.jit
    def end(n):
        dt = t1 / n
        y = jax.lax.fori_loop(
            0, n, lambda k, y: step(model, params, y, k * dt, dt, inputs), jnp.concatenate([q0, qd0])
        )
        return y[:4]

    ns = [60, 120, 240] if solver == "rk4" else [600, 1200, 2400]
    ref = end(960 if solver == "rk4" else 24000)
    errors = [float(jnp.max(jnp.abs(end(n) - ref))) for n in ns]
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    np.testing.assert_allclose(rates, order, atol=0.25 * order)


# -- inputs and chunks ------------------------------------------------------------------


def test_array_inputs_are_linear_in_time_from_t0():
    """An array of samples at t0 + k dt is interpolated linearly; InputTable 'zoh' holds."""
    table = InputTable(jnp.array([0.0, 1.0, 2.0]), jnp.array([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]]), "zoh")
    np.testing.assert_allclose(table(1.5), [2.0, 3.0])
    np.testing.assert_allclose(table(-1.0), [0.0, 1.0])
    np.testing.assert_allclose(table(9.0), [4.0, 5.0])
    model, params, q0, qd0, _ = arm(1)
    samples = jnp.stack([jnp.linspace(0.0, 1.0, 11), jnp.linspace(0.0, -0.1, 11)], axis=1)
    traj = simulate(model, params, q0, qd0, samples, dt=0.01, t1=0.1, t0=5.0)
    np.testing.assert_allclose(np.asarray(traj.tau), np.asarray(samples), atol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        simulate(model, params, q0, qd0, jnp.zeros((11, 3)), dt=0.01, t1=0.1)


def test_chunked_run_equals_single_run():
    """simulate_in_chunks (the CLI's progress runner) gives simulate's result."""
    model, params, q0, qd0, inputs = arm(1)
    whole = simulate(model, params, q0, qd0, inputs, dt=1e-3, t1=0.6, save_every=10)
    seen = []
    chunks = simulate_in_chunks(
        model, params, q0, qd0, inputs, dt=1e-3, t1=0.6, save_every=10, progress=seen.append
    )
    assert seen == pytest.approx([(i + 1) / 20 for i in range(20)])
    np.testing.assert_allclose(np.asarray(chunks.q), np.asarray(whole.q), atol=1e-12)
    np.testing.assert_allclose(np.asarray(chunks.t), np.asarray(whole.t), atol=1e-12)


def test_chunked_run_reports_failure_with_global_step():
    model, params, q0, qd0, _ = arm(1)
    whole = simulate(model, params, q0, qd0, dt=0.05, t1=2.0)
    chunks = simulate_in_chunks(model, params, q0, qd0, dt=0.05, t1=2.0, n_chunks=8)
    assert [int(x) for x in chunks.status[:2]] == [int(x) for x in whole.status[:2]]
    assert float(chunks.status.time) == pytest.approx(float(whole.status.time))
    assert chunks.q.shape == whole.q.shape
    np.testing.assert_array_equal(np.isnan(np.asarray(chunks.q)), np.isnan(np.asarray(whole.q)))


def test_bad_arguments_raise_clear_errors():
    model, params, q0, qd0, _ = arm(1)
    for kwargs, match in [
        ({"dt": 0.0, "t1": 1.0}, "dt must be a positive"),
        ({"dt": 0.3, "t1": 1.0}, "whole number of steps"),
        ({"dt": 0.1, "t1": 1.0, "save_every": 3}, "save intervals"),
        ({"dt": 0.1, "t1": 1.0, "solver": "euler"}, "solver must be"),
    ]:
        with pytest.raises(ValueError, match=match):
            simulate(model, params, q0, qd0, **kwargs)
    with pytest.raises(ValueError, match="shape"):
        simulate(model, params, q0[:1], qd0, dt=0.1, t1=1.0)
