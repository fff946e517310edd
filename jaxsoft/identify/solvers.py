"""Solvers of the identification problem, each returning a `Solution`.

- `levenberg_marquardt`: over (log-parameters, segment initial states), a numpy outer loop
  around the jitted Gauss-Newton blocks (`gauss_newton.normal_equations`). The states of
  different segments do not interact, so the system is bordered block-diagonal, solved
  densely (a few hundred unknowns). The default: few iterations on least squares.
- `minimize_optax`: any optax optimizer on `problem.loss` with reverse-mode gradients, for
  problems where a dense Jacobian does not scale (many logs, many free parameters) and for
  non-quadratic losses. Bounds are kept by projection.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.identify.problem import Variables, loss, prior_residuals

# The largest change of a logarithm in one Levenberg-Marquardt trial (a factor e), in both
# fits (joint space and markers): the data hardly see some unknowns (a damping below the modes
# it acts on), and an unlimited Gauss-Newton step sends those to a bound, where the rollout
# fails or the unknown is lost, or flings a loss time up to where every rollout needs many
# more RK4 sub-steps. Measured on the Cosserat logs (the bundled job's settings, 2026-12-22,
# rayleigh+material unless named; against no cap): chirp converged in one pass instead of
# two, at a lower cost (8754.1 against 8755.5); decay and multisine converged instead of
# stopping at max_iter, at lower costs (8791.8 against 8837.4; 408391 against 409340); steps
# converged, sag took 20 iterations at 6 sub-steps instead of 26 at 13 (both at costs 0.03 %
# and 0.2 % higher); chirp viscous reached a lower cost in max_iter (9806.6 against 9806.9),
# chirp rayleigh the same. A cap of ln 10 converged on chirp viscous only.
MAX_LOG_STEP = 1.0
# A rejected trial raises the Marquardt damping to at least this: below it the step hardly
# changes where the Gauss-Newton model is good, so climbing back a decade at a time from a
# tiny damping would cost one rejected trial (a full evaluation) per decade.
REJECTED_LAMBDA = 1e-6
# A step that gains less than `ftol` ends the fit only if the Gauss-Newton model expected
# less than this many noise variances (cost / dof) of decrease from it: the estimate is then
# within about sqrt(0.04) = 0.2 standard errors of the model's minimum (the cost of weighted
# residuals is a chi^2). Without it, a poor step in a curved valley (5e-7 of the cost gained
# where the model promised 1.9e-3, the bundled chirp job's viscous fit) read as convergence.
EXPECTED_GAIN_TOL = 0.04


class EndSolve(Exception):
    """Raised by `levenberg_marquardt`'s `admissible` to end the solve at the current
    point, not converged, with this exception's message as the solution's."""


@dataclasses.dataclass
class Solution:
    """A solver's outcome: `variables` (`Variables`, numpy), `cost`, `history` (cost per
    accepted iterate, the start first), `iterations`, `converged`, `message`, `seconds`."""

    variables: Variables
    cost: float
    history: list
    iterations: int
    converged: bool
    message: str
    seconds: float


def prior_terms(problem, log_params):
    """`(cost, gradient, Gauss-Newton Hessian)` of the prior residuals (numpy)."""
    mean, std = np.asarray(problem.prior_mean), np.asarray(problem.prior_std)
    log_params = np.asarray(log_params, dtype=float)
    r = prior_residuals(log_params, mean, std)
    has = np.isfinite(std)
    # exp only where a prior is (a trial step far out in log space must not overflow).
    j = np.where(has, np.exp(np.where(has, log_params, 0.0)) / np.where(has, std, 1.0), 0.0)
    return float(r @ r), j * r, np.diag(j * j)


def assemble(problem, blocks, log_params):
    """Dense `(H, g, cost)` of the full problem from `NormalEquations` and the priors,
    unknowns `[log_params, states_1, states_2, ...]` (states only if free)."""
    pc, pg, pH = prior_terms(problem, log_params)
    Htt = np.asarray(blocks.Htt) + pH
    gt = np.asarray(blocks.gt) + pg
    cost = float(blocks.cost) + pc
    if not problem.free_states:
        return Htt, gt, cost
    Hty, Hyy, gy = (np.asarray(x) for x in (blocks.Hty, blocks.Hyy, blocks.gy))
    S, P, Y = Hty.shape
    H = np.zeros((P + S * Y, P + S * Y))
    H[:P, :P] = Htt
    for s in range(S):
        rows = slice(P + s * Y, P + (s + 1) * Y)
        H[:P, rows] = Hty[s]
        H[rows, :P] = Hty[s].T
        H[rows, rows] = Hyy[s]
    return H, np.concatenate([gt, gy.reshape(-1)]), cost


def predicted_decrease(H, g, d_theta, d_states):
    """The cost decrease the Gauss-Newton model `cost + 2 g.s + s^T H s` (`H`, `g` from
    `assemble`) predicts for the step `s = [d_theta, d_states]` (the states' part only where
    `H` has it)."""
    s = np.concatenate([d_theta, np.ravel(d_states)]) if g.size > d_theta.size else d_theta
    return float(-(2.0 * g @ s + s @ H @ s))


def pressed_against_bounds(theta, gradient, lower, upper):
    """`(P,)` bool: entries of `theta` at a bound that the descent direction `-gradient`
    points out of (held for the next step)."""
    return ((theta <= lower) & (gradient > 0)) | ((theta >= upper) & (gradient < 0))


def _lowers(cost_new, cost):
    """Whether a trial's cost is finite and below the current one."""
    return bool(np.isfinite(cost_new) and cost_new < cost)


def _failed_start():
    return ValueError(
        "the simulation from the initial estimate fails (non-finite state or a length <= 0): "
        "give a better init, or bounds"
    )


def levenberg_marquardt(
    problem,
    blocks,
    start,
    *,
    max_iter=40,
    ftol=1e-7,
    xtol=1e-7,
    lam=1e-3,
    max_step=None,
    trial_cost=None,
    admissible=None,
    callback=None,
):
    """Minimise `problem`'s cost from `start` (`Variables`) with the Gauss-Newton blocks
    `blocks(log_params, states) -> NormalEquations` (`gauss_newton.evaluator`).

    Marquardt's scaling (`H + lam diag(H)`): lam x10 (to at least `REJECTED_LAMBDA`) on a
    rejected step (a failed rollout counts as rejected), /10 on an accepted one. A parameter
    at a bound that the gradient presses against is held there for the step (an active
    set): the others then take the step of the reduced problem, not one distorted by
    clipping. Each trial point is evaluated with its Jacobian (an accepted trial needs no
    second evaluation); with `trial_cost(log_params, states) -> float` (the data cost, e.g.
    `gauss_newton.cost_evaluator`), a trial is screened by its cost first, so a rejected one
    costs a forward rollout instead of a Jacobian. `max_step` (scalar or `(P,)`, default
    none): the largest change of each parameter unknown in one trial; a longer step is cut
    back entry by entry (a box trust region), so an unknown the data hardly see is not
    flung across its range by a tiny gradient (`MAX_LOG_STEP` for logarithms).
    `admissible(log_params, trial_log_params) -> bool` (default: all are): a trial it
    refuses is rejected unevaluated, as a failed rollout is (`fit`: one that needs more than
    `MAX_SUBSTEP_GROWTH` times the RK4 sub-steps the pass started with); it may raise
    `EndSolve` to stop at the current point (`fit`: the limit binds there). Stops when an
    accepted step lowers the cost by less than `ftol` (relative) and the Gauss-Newton model
    expected no more than `EXPECTED_GAIN_TOL` noise variances of it (`predicted_decrease`;
    a step that gains little where the model promised much is a poor step in a curved
    valley, not a minimum), when the step falls below `xtol`, or after `max_iter`;
    `callback(iteration, cost, lam, step)` after each accepted step.

    **Returns:** `(Solution, NormalEquations at the solution)`.
    """
    begin = time.perf_counter()
    theta = np.asarray(start.log_params, dtype=float)
    y0 = np.asarray(start.states, dtype=float)
    P = theta.size
    current = blocks(theta, y0)
    H, g, cost = assemble(problem, current, theta)
    if not np.isfinite(cost):
        raise _failed_start()
    history = [cost]
    converged, message = False, "reached max_iter"
    lower, upper = np.asarray(problem.lower), np.asarray(problem.upper)
    reach = np.broadcast_to(np.inf if max_step is None else np.asarray(max_step, float), (P,))
    iteration = 0
    for iteration in range(1, max_iter + 1):
        diag = np.maximum(np.diag(H), 1e-12 * max(np.max(np.diag(H)), 1e-300))
        moving = np.concatenate(
            [~pressed_against_bounds(theta, g[:P], lower, upper), np.ones(g.size - P, bool)]
        )
        if not moving.any():
            converged, message = True, "every unknown is held at a bound (a minimum within the bounds)"
            break
        accepted, ended = False, None
        while lam < 1e12:
            step = np.zeros_like(g)
            step[moving] = -np.linalg.solve((H + lam * np.diag(diag))[np.ix_(moving, moving)], g[moving])
            theta_new = np.clip(theta + np.clip(step[:P], -reach, reach), lower, upper)
            y0_new = y0 + step[P:].reshape(y0.shape) if problem.free_states else y0
            try:
                admitted = admissible is None or admissible(theta, theta_new)
            except EndSolve as stop:
                ended = str(stop)
                break
            if admitted and (
                trial_cost is None
                or _lowers(trial_cost(theta_new, y0_new) + prior_terms(problem, theta_new)[0], cost)
            ):
                trial = blocks(theta_new, y0_new)
                H_new, g_new, cost_new = assemble(problem, trial, theta_new)
                if _lowers(cost_new, cost) and np.all(np.isfinite(H_new)):
                    accepted = True
                    break
            lam = max(lam * 10.0, REJECTED_LAMBDA)
        if ended is not None:
            message = ended
            break
        if not accepted:
            converged, message = True, "no step decreases the cost (at a minimum to working precision)"
            break
        decrease = (cost - cost_new) / cost
        expected = predicted_decrease(H, g, theta_new - theta, y0_new - y0)
        noise_variance = cost / max(np.size(current.r) - g.size, 1)  # chi^2/dof: 1 for a perfect fit
        step_size = float(np.max(np.abs(theta_new - theta)))
        theta, y0, cost, current, H, g = theta_new, y0_new, cost_new, trial, H_new, g_new
        lam = max(lam / 10.0, 1e-12)
        history.append(cost)
        if callback is not None:
            callback(iteration, cost, lam, step_size)
        if (decrease < ftol and expected < EXPECTED_GAIN_TOL * noise_variance) or step_size < xtol:
            converged, message = True, "converged (cost or step below tolerance)"
            break
    solution = Solution(
        Variables(theta, y0), cost, history, iteration, converged, message, time.perf_counter() - begin
    )
    return solution, current


OPTIMIZERS = ("lbfgs", "adam")


def make_optimizer(name, learning_rate=None):
    """`optax.lbfgs()` (zoom line search, the default) or `optax.adam(learning_rate)`."""
    import optax

    if name == "lbfgs":
        return optax.lbfgs()
    if name == "adam":
        return optax.adam(1e-2 if learning_rate is None else learning_rate)
    raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {name!r}")


def minimize_optax(problem, start, *, optimizer="lbfgs", max_iter=500, ftol=1e-9, state_iterations=3,
                   callback=None):  # fmt: skip
    """Minimise `loss(theta, problem)` from `start` (`Variables`) over the log-parameters
    with an optax optimizer (`make_optimizer` name, or an optax transformation), reverse-mode
    gradients and `problem.n_sub` RK4 sub-steps; log-parameters are projected onto the
    bounds after each step.

    With `problem.free_states`, the segment states are eliminated (variable projection):
    each step first refits every segment's state by `state_iterations` Gauss-Newton steps
    (`gauss_newton.refit_states`, warm-started, parameters held), and the gradient is the
    partial one at those states (the envelope theorem); the line search holds them. First-order steps in the
    joint (parameters, states) space stall on this badly scaled problem; the states'
    4N x 4N systems are cheap and independent, so this keeps the path free of dense
    Jacobians in the parameters. Stops after `max_iter` steps, or when the cost decreases
    by less than `ftol` (relative) 5 steps in a row.

    **Returns:** a `Solution`.
    """
    import optax

    from jaxsoft.identify.gauss_newton import refit_states

    begin = time.perf_counter()
    opt = make_optimizer(optimizer) if isinstance(optimizer, str) else optimizer
    line_search = optimizer == "lbfgs"

    def states_at(log_params, states):
        if not problem.free_states:
            return states
        return refit_states(problem, jax.lax.stop_gradient(log_params), states, state_iterations)

    def value(log_params, states):
        return loss(Variables(log_params, states), problem)

    def reduced(log_params, states):  # the loss at refitted states, which it also returns
        states = states_at(log_params, states)
        return value(log_params, states), states

    @jax.jit
    def step(log_params, states, state):
        (cost, states), grad = jax.value_and_grad(reduced, has_aux=True)(log_params, states)
        if line_search:  # along the step, the states stay at those refitted here
            value_fn = lambda x: value(x, states)
            updates, state = opt.update(grad, state, log_params, value=cost, grad=grad, value_fn=value_fn)
        else:
            updates, state = opt.update(grad, state, log_params)
        log_params = jnp.clip(optax.apply_updates(log_params, updates), problem.lower, problem.upper)
        return log_params, states, state, cost

    theta = jax.tree_util.tree_map(jnp.asarray, start)
    # Strongly typed: optax's initial state holds weak-typed scalars that `step` returns
    # strong, which would trace and compile `step` a second time.
    state = jax.tree_util.tree_map(lambda leaf: jnp.array(leaf, dtype=leaf.dtype), opt.init(theta.log_params))
    history, best, stalled = [], (np.inf, theta), 0
    converged, message = False, "reached max_iter"
    iteration = 0
    for iteration in range(1, max_iter + 1):
        log_params, states, state, cost = step(theta.log_params, theta.states, state)
        theta, theta_next = (
            Variables(theta.log_params, states),
            Variables(log_params, states),
        )  # cost: at theta
        cost = float(cost)
        if iteration == 1 and not np.isfinite(cost):
            raise _failed_start()
        history.append(cost)
        if cost < best[0]:
            small = np.isfinite(best[0]) and (best[0] - cost) < ftol * best[0]
            best, stalled = (cost, theta), (stalled + 1 if small else 0)
        else:
            stalled += 1
        if callback is not None:
            callback(iteration, cost, float("nan"), float("nan"))
        theta = theta_next
        if stalled >= 5:
            converged, message = True, "converged (cost decrease below tolerance)"
            break
    final, states = jax.jit(reduced)(theta.log_params, theta.states)
    final = float(final)
    if final < best[0]:
        best = (final, Variables(theta.log_params, states))
        history.append(final)
    cost, theta = best
    variables = jax.tree_util.tree_map(np.asarray, theta)
    return Solution(
        variables, float(cost), history, iteration, converged, message, time.perf_counter() - begin
    )
