"""Levenberg-Marquardt over (parameters, segment initial states), numpy outer loop.

The jitted `normal_equations` returns Gauss-Newton blocks; the states of different
segments do not interact, so the system is a bordered block-diagonal one, solved here
densely (a few hundred unknowns). Priors add Gaussian residuals on the physical values.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np


@dataclasses.dataclass
class Problem:
    """What the solver needs: `blocks(theta, y0) -> dict` (see `normal_equations`; its
    `cost` is inf if a rollout fails), `prior_mean`, `prior_std` `(P,)` on `exp(theta)`
    (NaN where none), `lower`, `upper` `(P,)` bounds on theta."""

    blocks: object
    free_states: bool
    prior_mean: np.ndarray
    prior_std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


def prior_terms(problem, theta):
    """`(cost, gradient, Hessian)` of the prior residuals `(exp(theta) - mean) / std`."""
    has = np.isfinite(problem.prior_std)
    value = np.exp(theta)
    r = np.where(
        has, (value - np.nan_to_num(problem.prior_mean)) / np.where(has, problem.prior_std, 1.0), 0.0
    )
    j = np.where(has, value / np.where(has, problem.prior_std, 1.0), 0.0)
    return float(r @ r), j * r, np.diag(j * j)


def assemble(problem, blocks, theta):
    """Dense `(H, g, cost)` of the full problem, unknowns `[theta, y0_1, y0_2, ...]`."""
    Htt = np.asarray(blocks["Htt"]).copy()
    gt = np.asarray(blocks["gt"]).copy()
    cost = float(blocks["cost"])
    pc, pg, pH = prior_terms(problem, theta)
    Htt += pH
    gt += pg
    cost += pc
    if not problem.free_states:
        return Htt, gt, cost
    Hty, Hyy, gy = (np.asarray(blocks[k]) for k in ("Hty", "Hyy", "gy"))
    S, P, Y = Hty.shape
    H = np.zeros((P + S * Y, P + S * Y))
    H[:P, :P] = Htt
    for s in range(S):
        rows = slice(P + s * Y, P + (s + 1) * Y)
        H[:P, rows] = Hty[s]
        H[rows, :P] = Hty[s].T
        H[rows, rows] = Hyy[s]
    return H, np.concatenate([gt, gy.reshape(-1)]), cost


def levenberg_marquardt(problem, theta, y0, *, max_iter=40, ftol=1e-7, xtol=1e-7, lam=1e-3, callback=None):
    """Minimise the sum of squares from `(theta (P,), y0 (S, 4N))`.

    Marquardt's scaling (`H + lam diag(H)`), lam x10 on a rejected step (a failed
    rollout counts as rejected), /10 on an accepted one. Each trial point is evaluated
    with its Jacobian (one compiled function; an accepted trial, the usual case, needs
    no second evaluation). Stops when the relative cost decrease falls below `ftol`,
    the step below `xtol`, or after `max_iter`.

    **Returns:** dict `theta`, `y0`, `cost`, `history` (cost per accepted iterate),
    `iterations`, `converged` (bool), `message`, `blocks` (at the solution), `seconds`.
    """
    start = time.perf_counter()
    theta = np.asarray(theta, dtype=float)
    y0 = np.asarray(y0, dtype=float)
    P = theta.size
    blocks = problem.blocks(theta, y0)
    H, g, cost = assemble(problem, blocks, theta)
    if not np.isfinite(cost):
        raise ValueError(
            "the simulation from the initial estimate fails (non-finite state or a length <= 0): "
            "give a better init, or bounds"
        )
    history = [cost]
    converged, message = False, "reached max_iter"
    iteration = 0
    for iteration in range(1, max_iter + 1):
        diag = np.maximum(np.diag(H), 1e-12 * max(np.max(np.diag(H)), 1e-300))
        accepted = False
        while lam < 1e12:
            step = -np.linalg.solve(H + lam * np.diag(diag), g)
            theta_new = np.clip(theta + step[:P], problem.lower, problem.upper)
            y0_new = y0 + step[P:].reshape(y0.shape) if problem.free_states else y0
            trial = problem.blocks(theta_new, y0_new)
            H_new, g_new, cost_new = assemble(problem, trial, theta_new)
            if np.isfinite(cost_new) and cost_new < cost and np.all(np.isfinite(H_new)):
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            converged, message = True, "no step decreases the cost (at a minimum to working precision)"
            break
        decrease = (cost - cost_new) / cost
        step_size = float(np.max(np.abs(theta_new - theta)))
        theta, y0, cost, blocks, H, g = theta_new, y0_new, cost_new, trial, H_new, g_new
        lam = max(lam / 10.0, 1e-12)
        history.append(cost)
        if callback is not None:
            callback(iteration, cost, lam, step_size)
        if decrease < ftol or step_size < xtol:
            converged, message = True, "converged (cost or step below tolerance)"
            break
    return {
        "theta": theta,
        "y0": y0,
        "cost": cost,
        "history": history,
        "iterations": iteration,
        "converged": converged,
        "message": message,
        "blocks": blocks,
        "seconds": time.perf_counter() - start,
    }
