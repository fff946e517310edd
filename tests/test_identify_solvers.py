"""The identification's solvers on residuals written out in the test (no rollout): the damped
Gauss-Newton of a segment's initial state, Levenberg-Marquardt and its dense system, optax
optimizer names and `minimize_optax`'s loop (on a loss written out here). Fast, for the
mutation run (issue 15, `benchmarks/mutation.py`).
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from test_identify_parts import sidecar_log

from jaxsoft.identify import gauss_newton, problem, solvers
from jaxsoft.identify.problem import make_problem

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


def test_damped_gauss_newton_stops_once_the_cost_stalls():
    """A linear residual is solved by the first step: the second evaluation finds the cost
    unchanged and the loop stops, where 50 steps were allowed."""
    A = jnp.asarray([[1.0, 2.0], [3.0, -1.0], [0.5, 0.5]])
    b = jnp.asarray([1.0, 2.0, -1.0])
    calls = []

    def residual(y):
        jax.debug.callback(lambda: calls.append(1))
        return A @ y - b

    y = jax.jit(lambda y0: gauss_newton.damped_gauss_newton(residual, y0, 50))(jnp.zeros(2))
    jax.effects_barrier()
    np.testing.assert_allclose(y, np.linalg.lstsq(A, b, rcond=None)[0], rtol=1e-6)
    # One call per vmapped evaluation: the start, the solution, the one that finds it stalled.
    assert 0 < len(calls) <= 3


def test_damped_gauss_newton_keeps_the_best_point_when_steps_fail():
    """A residual that is NaN away from the start (a diverged rollout): the start comes back."""
    y0 = jnp.asarray([0.5, -0.25])

    def residual(y):
        return jnp.where(jnp.all(y == y0), y - 1.0, jnp.nan)

    np.testing.assert_array_equal(gauss_newton.damped_gauss_newton(residual, y0, 5), y0)


def test_gauss_newton_blocks_refuse_an_unknown_jacobian_method():
    with pytest.raises(ValueError, match="jacobian must be 'fd' or 'jvp', got 'bfgs'"):
        gauss_newton.evaluator(None, None, None, "bfgs")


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


def counting(blocks):
    """`(counted, calls)`: `blocks` that also keeps each point it is evaluated at in `calls`."""
    calls = []

    def counted(theta, states):
        calls.append(np.asarray(theta))
        return blocks(theta, states)

    return counted, calls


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


def test_a_step_that_gains_far_less_than_the_model_promised_does_not_end_the_fit():
    """In Rosenbrock's curved valley (here 100 (theta_2 - theta_1^2)) steps gain less than 1 %
    while the Gauss-Newton model promises more: taking that for convergence stopped at
    (0.10, 0.01), far from the minimum at (1, 1) (measured with the model's promise ignored)."""
    prob = lm_problem()

    def valley(theta, states):
        r = jnp.stack([100.0 * (theta[1] - theta[0] ** 2), 1.0 - theta[0]])
        return jnp.broadcast_to(r, (states.shape[0], 2))

    start = problem.Variables(jnp.asarray([-1.2, 1.0]), prob.segments.y0)
    solution, _ = solvers.levenberg_marquardt(
        prob, synthetic_blocks(valley, 2), start, max_iter=300, ftol=1e-2
    )
    assert solution.converged
    np.testing.assert_allclose(solution.variables.log_params, [1.0, 1.0], atol=1e-6)


@pytest.mark.parametrize("with_states", [False, True])
def test_the_predicted_decrease_is_exact_for_linear_residuals(with_states):
    """For `r = J x - b` the Gauss-Newton model is the cost itself: any step's predicted
    decrease is its actual one."""
    rng = np.random.default_rng(4)
    J, b = rng.normal(size=(9, 5)), rng.normal(size=9)
    x, step = rng.normal(size=5), rng.normal(size=5)
    columns = 5 if with_states else 3  # the last two unknowns are a segment's state, or not unknowns
    Jc, x_rest = J[:, :columns], J[:, columns:] @ x[columns:]
    r0 = Jc @ x[:columns] + x_rest - b
    r1 = Jc @ (x[:columns] + step[:columns]) + x_rest - b
    H, g, cost = Jc.T @ Jc, Jc.T @ r0, r0 @ r0
    expected = solvers.predicted_decrease(H, g, step[:3], step[3:columns].reshape(1, -1))
    assert expected == pytest.approx(cost - r1 @ r1, rel=1e-12)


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


def test_levenberg_marquardt_with_no_iterations_evaluates_the_start_and_times_itself():
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([-1.2, 1.0]), prob.segments.y0)
    blocks = jax.jit(synthetic_blocks(rosenbrock, 2))
    none, at = solvers.levenberg_marquardt(prob, blocks, start, max_iter=0)
    assert none.iterations == 0 and not none.converged and none.message == "reached max_iter"
    assert none.cost == none.history[0] == pytest.approx(24.2) and float(at.cost) == none.cost
    np.testing.assert_array_equal(none.variables.log_params, start.log_params)
    begin = time.perf_counter()
    short, _ = solvers.levenberg_marquardt(prob, blocks, start, max_iter=3)  # compiled: milliseconds
    assert 0.0 < short.seconds <= time.perf_counter() - begin


def test_a_parameter_pressed_against_its_bound_is_held_while_the_others_step():
    """r = (t0 + t1 - 1, 2 t0 - t1 + 3) with t0 >= 0, from (0, 0): the unconstrained minimum
    (-2/3, 5/3) lies past the bound, the constrained one is (0, 2). Held at its bound, t0
    leaves t1 the reduced problem's step, so one iteration lands there; a clipped full step
    would stop at (0, 5/3)."""
    prob = lm_problem(bounds={"kb": (1.0, np.inf)})  # theta[0] = log kb >= 0
    start = problem.Variables(jnp.zeros(2), prob.segments.y0)

    def residual(theta, states):
        r = jnp.stack([theta[0] + theta[1] - 1.0, 2.0 * theta[0] - theta[1] + 3.0])
        return jnp.broadcast_to(r, (states.shape[0], 2))

    one, _ = solvers.levenberg_marquardt(prob, synthetic_blocks(residual, 2), start, max_iter=1)
    np.testing.assert_allclose(one.variables.log_params, [0.0, 2.0], atol=1e-2)
    solution, _ = solvers.levenberg_marquardt(prob, synthetic_blocks(residual, 2), start, max_iter=20)
    np.testing.assert_allclose(solution.variables.log_params, [0.0, 2.0], atol=1e-6)


def test_levenberg_marquardt_stops_at_once_when_every_unknown_is_held_at_a_bound():
    prob = lm_problem(bounds={"kb": (1.0, np.inf), "ke": (1.0, np.inf)})  # both logarithms >= 0
    start = problem.Variables(jnp.zeros(2), prob.segments.y0)
    blocks = synthetic_blocks(lambda theta, states: jnp.broadcast_to(theta + 1.0, (states.shape[0], 2)), 2)

    counted, calls = counting(blocks)

    solution, _ = solvers.levenberg_marquardt(prob, counted, start, max_iter=20)
    assert solution.converged and "held at a bound" in solution.message and len(calls) == 1
    np.testing.assert_allclose(solution.variables.log_params, [0.0, 0.0])


def test_levenberg_marquardt_refuses_a_start_whose_rollout_fails():
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([1.0, 1.0]), prob.segments.y0)
    with pytest.raises(ValueError, match="the simulation from the initial estimate fails"):
        solvers.levenberg_marquardt(prob, synthetic_blocks(lambda t, y: rosenbrock(t, y) * jnp.inf, 2), start)


def test_levenberg_marquardt_keeps_its_point_when_every_trial_rollout_fails():
    """Residuals finite only at the start (every trial diverges): no step is taken, and the
    solver says why instead of accepting the last failed trial."""
    prob = lm_problem()
    theta0 = jnp.asarray([0.5, -0.25])
    start = problem.Variables(theta0, prob.segments.y0)

    def residual(theta, states):
        return jnp.where(jnp.all(theta == theta0), rosenbrock(theta, states), jnp.nan)

    solution, _ = solvers.levenberg_marquardt(prob, synthetic_blocks(residual, 2), start, max_iter=10)
    assert solution.message == "no step decreases the cost (at a minimum to working precision)"
    assert solution.converged and solution.iterations == 1 and len(solution.history) == 1
    np.testing.assert_array_equal(solution.variables.log_params, theta0)
    per_segment = (10.0 * (-0.25 - 0.5**2)) ** 2 + (1.0 - 0.5) ** 2
    assert solution.cost == solution.history[0] == pytest.approx(prob.segments.count * per_segment)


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


def test_levenberg_marquardt_keeps_a_parameter_the_data_do_not_see():
    """A parameter with no information (a zero column of J): the step still solves, and leaves it."""
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([-1.2, 0.7]), prob.segments.y0)

    def residual(theta, states):
        return jnp.broadcast_to(jnp.stack([theta[0] - 2.0, 3.0 * (theta[0] - 2.0)]), (states.shape[0], 2))

    solution, _ = solvers.levenberg_marquardt(prob, synthetic_blocks(residual, 2), start, max_iter=20)
    np.testing.assert_allclose(solution.variables.log_params, [2.0, 0.7], atol=1e-6)


def test_levenberg_marquardt_cuts_each_unknown_to_max_step():
    """A box trust region: an unknown whose step exceeds `max_step` moves by `max_step`, the
    others take their own step; without the limit the first step goes all the way."""
    prob = lm_problem()
    target = jnp.asarray([5.0, -0.3])
    start = problem.Variables(jnp.zeros(2), prob.segments.y0)

    def residual(theta, states):
        return jnp.broadcast_to(theta - target, (states.shape[0], 2))

    blocks, steps = synthetic_blocks(residual, 2), []
    one, _ = solvers.levenberg_marquardt(prob, blocks, start, max_iter=1, max_step=1.0)
    assert one.variables.log_params[0] == pytest.approx(1.0, abs=1e-12)  # cut back
    assert one.variables.log_params[1] == pytest.approx(-0.3, rel=2e-3)  # its own step (lam = 1e-3)
    free, _ = solvers.levenberg_marquardt(prob, blocks, start, max_iter=1)
    assert free.variables.log_params[0] == pytest.approx(5.0, rel=2e-3)
    solution, _ = solvers.levenberg_marquardt(
        prob, blocks, start, max_iter=20, max_step=1.0, callback=lambda *a: steps.append(a[3])
    )
    np.testing.assert_allclose(solution.variables.log_params, target, atol=1e-6)
    assert max(steps) == pytest.approx(1.0, abs=1e-12) and steps[:4] == pytest.approx([1.0] * 4)


def test_a_rejected_step_raises_a_tiny_marquardt_damping_at_once():
    """From lam = 1e-10 Rosenbrock's first Gauss-Newton steps fail up to lam = 1e-2: the
    trials are 1e-10, then `REJECTED_LAMBDA` = 1e-6 and each decade to 1e-2, not all eight
    decades one by one."""
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([-1.2, 1.0]), prob.segments.y0)
    blocks = synthetic_blocks(rosenbrock, 2)

    counted, calls = counting(blocks)

    solution, _ = solvers.levenberg_marquardt(prob, counted, start, max_iter=1, lam=1e-10)
    assert solution.iterations == 1 and len(solution.history) == 2
    assert len(calls) == 1 + 6  # the start, then trials at 1e-10, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2


def test_a_trial_screened_by_its_cost_skips_the_jacobian_of_a_rejected_step():
    """With `trial_cost`, the six trials of the test above cost five forward evaluations and
    one Jacobian (of the accepted trial), and the solver takes the same path to the minimum."""
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([-1.2, 1.0]), prob.segments.y0)
    blocks, costs = synthetic_blocks(rosenbrock, 2), []

    counted, calls = counting(blocks)

    def cost(theta, states):
        costs.append(theta)
        return float(jnp.sum(rosenbrock(jnp.asarray(theta), jnp.asarray(states)) ** 2))

    screened, _ = solvers.levenberg_marquardt(prob, counted, start, max_iter=1, lam=1e-10, trial_cost=cost)
    assert (len(calls), len(costs)) == (1 + 1, 6)
    np.testing.assert_array_equal(calls[-1], costs[-1])
    plain, _ = solvers.levenberg_marquardt(prob, blocks, start, max_iter=100)
    screened, _ = solvers.levenberg_marquardt(prob, blocks, start, max_iter=100, trial_cost=cost)
    assert screened.history == plain.history and screened.converged
    np.testing.assert_array_equal(screened.variables.log_params, plain.variables.log_params)


def test_a_trial_the_fit_does_not_admit_is_rejected_unevaluated():
    """`admissible(point, trial)` False: the trial costs no evaluation and raises lambda, as
    a failed rollout does; the shorter steps still reach the Rosenbrock minimum."""
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([-1.2, 1.0]), prob.segments.y0)
    blocks, asked = synthetic_blocks(rosenbrock, 2), []

    counted, calls = counting(blocks)

    def short(theta, trial):  # trials at most 0.3 from the current point
        asked.append(float(np.max(np.abs(trial - theta))))
        return asked[-1] <= 0.3

    solution, _ = solvers.levenberg_marquardt(prob, counted, start, max_iter=200, admissible=short)
    np.testing.assert_allclose(solution.variables.log_params, [1.0, 1.0], atol=1e-6)
    assert solution.converged and any(a > 0.3 for a in asked)  # some trials were refused
    assert len(calls) == 1 + sum(a <= 0.3 for a in asked)  # the start, then the admitted trials only
    moves = np.abs(np.diff(np.asarray(calls), axis=0)).max(axis=1)
    assert np.all(moves <= 0.3 * 2 + 1e-12)  # never a jump: each trial left an evaluated point


def test_admissible_can_end_the_solve_at_the_current_point():
    """`admissible` raising `EndSolve`: the solve stops at the last accepted point, not
    converged, with the exception's message, and evaluates nothing more."""
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([-1.2, 1.0]), prob.segments.y0)
    blocks, points = synthetic_blocks(rosenbrock, 2), []

    counted, calls = counting(blocks)

    def ends_on_the_third(theta, trial):
        points.append(np.asarray(theta))
        if len(points) == 3:
            raise solvers.EndSolve("the limit binds here")
        return True

    solution, _ = solvers.levenberg_marquardt(
        prob, counted, start, max_iter=200, admissible=ends_on_the_third
    )
    assert not solution.converged and solution.message == "the limit binds here"
    np.testing.assert_array_equal(solution.variables.log_params, points[-1])
    assert len(calls) == 3  # the start and the two trials admitted


def test_a_fit_in_float32_says_so():
    assert gauss_newton.precision_warnings() == []  # the tests run in float64
    jax.config.update("jax_enable_x64", False)
    try:
        (warning,) = gauss_newton.precision_warnings()
    finally:
        jax.config.update("jax_enable_x64", True)
    assert "float32" in warning and "jax.config.update('jax_enable_x64', True)" in warning


def test_forward_differences_keep_their_accuracy_in_float32():
    """The step is not below sqrt(eps) of the dtype: in float32 a 1e-6 step is ~8 ulps."""
    from jaxsoft.identify.gauss_newton import _value_and_jacobian

    x = jnp.asarray([1.0, 2.0], jnp.float32)
    value, jac = _value_and_jacobian(lambda v: jnp.sin(v) * v[::-1], x, "fd")
    exact = jax.jacfwd(lambda v: jnp.sin(v) * v[::-1])(x)
    assert value.dtype == jnp.float32
    np.testing.assert_allclose(jac, exact, atol=2e-3)


# -- minimize_optax's loop on a loss written out here (no rollout: `solvers.loss` is replaced) --


def quadratic(target, weights=(1.0, 1.0)):
    """A loss with its minimum 1.0 at `log_params = target`, in the signature of `problem.loss`."""
    target, weights = jnp.asarray(target), jnp.asarray(weights)
    return lambda theta, prob: 1.0 + jnp.sum(weights * (theta.log_params - target) ** 2)


@pytest.fixture
def written_loss(monkeypatch):
    """`use(loss)` makes `minimize_optax` minimise `loss(variables, problem)` instead of the rollout's."""
    return lambda f: monkeypatch.setattr(solvers, "loss", f)


def test_minimize_optax_finds_the_minimum_and_reports_each_step(written_loss):
    written_loss(quadratic([0.5, -0.25], [1.0, 10.0]))
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([-1.0, 1.0]), prob.segments.y0)
    calls = []
    solution = solvers.minimize_optax(prob, start, max_iter=50, callback=lambda *a: calls.append(a))
    np.testing.assert_allclose(solution.variables.log_params, [0.5, -0.25], atol=1e-6)
    assert solution.converged and solution.message == "converged (cost decrease below tolerance)"
    assert solution.cost == pytest.approx(1.0, abs=1e-10) and solution.cost == min(solution.history)
    assert solution.history[0] == pytest.approx(1.0 + 1.5**2 + 10.0 * 1.25**2)  # the start's cost
    assert [c[0] for c in calls] == list(range(1, solution.iterations + 1))
    assert [c[1] for c in calls] == solution.history[: solution.iterations]
    assert all(np.isnan(c[2]) and np.isnan(c[3]) for c in calls)
    assert isinstance(solution.variables.log_params, np.ndarray) and solution.seconds > 0
    np.testing.assert_array_equal(solution.variables.states, prob.segments.y0)  # states fixed


def test_minimize_optax_keeps_to_the_bounds(written_loss):
    written_loss(quadratic([0.5, -0.25]))
    bounded = lm_problem(bounds={"kb": (np.exp(-2.0), np.exp(0.2))})  # log_params[0] <= 0.2
    start = problem.Variables(jnp.asarray([-1.0, 1.0]), bounded.segments.y0)
    for optimizer, tol in (("lbfgs", 1e-6), (optax.adam(0.1), 1e-2)):
        solution = solvers.minimize_optax(bounded, start, optimizer=optimizer, max_iter=200)
        # On the bound, not past it:
        assert solution.variables.log_params[0] == float(bounded.upper[0]), optimizer
        assert solution.variables.log_params[1] == pytest.approx(-0.25, abs=tol), optimizer
        assert solution.cost == pytest.approx(1.0 + 0.3**2, abs=tol**2), optimizer


def test_minimize_optax_stops_after_500_steps_by_default():
    """Adam at its default rate moves 0.01 a step: from 10, every step still gains."""
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([10.0, 10.0]), prob.segments.y0)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(solvers, "loss", quadratic([0.0, 0.0]))
        solution = solvers.minimize_optax(prob, start, optimizer="adam")
    assert solution.iterations == 500 and not solution.converged and solution.message == "reached max_iter"
    assert np.all((5.0 < solution.variables.log_params) & (solution.variables.log_params < 6.0))


def test_minimize_optax_stops_after_5_steps_that_gain_less_than_ftol(written_loss):
    written_loss(quadratic([0.0, 0.0]))
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([10.0, 10.0]), prob.segments.y0)
    solution = solvers.minimize_optax(prob, start, optimizer="adam", ftol=1.0)  # no step gains 100 %
    assert solution.iterations == 6 and solution.converged
    assert all(b < a for a, b in zip(solution.history, solution.history[1:]))
    # The point after the last step is evaluated too, and kept: it is the best.
    assert len(solution.history) == 7 and solution.cost == solution.history[-1]
    np.testing.assert_allclose(solution.variables.log_params, 10.0 - 6 * 0.01, atol=1e-4)


def test_minimize_optax_refuses_a_failed_start_and_survives_a_later_failure(written_loss):
    prob = lm_problem()
    start = problem.Variables(jnp.asarray([0.0, 0.0]), prob.segments.y0)
    written_loss(lambda theta, p: jnp.inf * (1.0 + jnp.sum(theta.log_params**2)))
    with pytest.raises(ValueError, match="the simulation from the initial estimate fails"):
        solvers.minimize_optax(prob, start, optimizer="adam")
    # Finite up to log_params[0] = 0.5, NaN beyond (a rollout that diverges): the best finite point.
    good = quadratic([1.0, 0.0])
    written_loss(lambda theta, p: jnp.where(theta.log_params[0] < 0.5, good(theta, p), jnp.nan))
    solution = solvers.minimize_optax(prob, start, optimizer=optax.adam(0.3), max_iter=20)
    assert np.isnan(solution.history).any() and np.isfinite(solution.cost)
    assert solution.cost == min(c for c in solution.history if np.isfinite(c))
    assert 0.0 < solution.variables.log_params[0] < 0.5


def test_minimize_optax_refits_the_segment_states_at_each_step(written_loss, monkeypatch):
    """Free states: the states come back refitted at the solution, by `state_iterations` steps."""
    prob = lm_problem(free_states=True)
    S = prob.segments.count
    target = jnp.arange(S * 4.0).reshape(S, 4) / 10.0
    asked = []

    def refit(p, log_params, states, iterations):
        asked.append(iterations)
        return target * log_params[0]

    monkeypatch.setattr(gauss_newton, "refit_states", refit)
    good = quadratic([0.5, -0.25])
    written_loss(lambda theta, p: good(theta, p) + jnp.sum((theta.states - target * 0.5) ** 2))
    start = problem.Variables(jnp.asarray([-1.0, 1.0]), jnp.zeros((S, 4)))
    solution = solvers.minimize_optax(prob, start, max_iter=50, state_iterations=2)
    np.testing.assert_allclose(solution.variables.log_params, [0.5, -0.25], atol=1e-5)
    refitted = target * solution.variables.log_params[0]
    np.testing.assert_allclose(solution.variables.states, refitted, rtol=1e-12)
    assert solution.cost == pytest.approx(1.0, abs=1e-9) and set(asked) == {2}


def test_forward_differences_scale_their_step_with_the_point():
    """The step is relative: at |x| = 1e6 an absolute 1e-6 step would be a few ulps of x."""
    from jaxsoft.identify.gauss_newton import _value_and_jacobian

    x = jnp.asarray([1e6, -3e6])
    _, jac = _value_and_jacobian(lambda v: v**2 / 1e6, x, "fd")
    np.testing.assert_allclose(jac, np.diag([2.0, -6.0]), rtol=1e-5, atol=1e-9)
