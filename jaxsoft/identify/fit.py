"""`fit`: equation-error start, multiple-shooting output-error refinement, uncertainty,
open-loop predictions; each a named step over typed values (`Problem`, `InitialEstimate`,
`Solution`, `Uncertainty`, `Trace`)."""

from __future__ import annotations

import dataclasses
import time

import jax.numpy as jnp
import numpy as np

from jaxsoft.identify import (
    equation_error,
    gauss_newton,
    output_error,
    selection,
    shared_programs,
    solvers,
    uncertainty,
    visibility,
)
from jaxsoft.identify.compile_ahead import CompileAhead, submit_fit_programs
from jaxsoft.identify.metrics import fit_traces
from jaxsoft.identify.parameterization import FITTABLE, FreeSet, as_params
from jaxsoft.identify.predict import INITIAL_STATES, predict_one
from jaxsoft.identify.problem import (
    DEFAULT_FREE,
    PLACEHOLDER_UNITS,
    Problem,
    Variables,
    as_logs,
    make_problem,
    noise_levels,
    placeholder_fields,
    train_stop,
)  # fmt: skip
from jaxsoft.identify.segments import spread_over_devices
from jaxsoft.io import Log
from jaxsoft.params import _FIELDS, Params
from jaxsoft.plausibility import check_log

SOLVERS = ("lm", "optax")
CHI2_WARNING = 4.0  # chi^2/dof above this: the residuals are far above the noise level
MAX_PASSES = 3  # fits with more sub-steps when the fitted arm is stiffer than the start
# A Levenberg-Marquardt trial that needs more than this many times the RK4 sub-steps its
# pass started with is rejected unevaluated: a smaller step is tried (`substep_counter`).
MAX_SUBSTEP_GROWTH = 4


@dataclasses.dataclass
class FitResult:
    """Outcome of `fit`.

    `params`: the estimate (`Params`); `init`: the starting point; `labels` `(P,)` of the
    free entries (e.g. `kb[2]`); `std_error`, `ci95_low`, `ci95_high`: dicts field ->
    array over the free fields (physical units); `covariance_log`, `correlation`
    `(P, P)` (log-space, i.e. relative); `history`: cost per iteration (all passes);
    `iterations` (all passes); `metrics`: dict (NRMSE per channel of the fit and of
    open-loop predictions, residual RMS, chi^2/dof); `warnings`: identifiability and other
    notes; `timings` (s); `traces`: `Trace`s (`kind`: `fit`, `open_loop`, `holdout`,
    `validation`) for plots; `problem` and `variables`: the fitted `Problem` and the
    solution's `Variables`, to evaluate `jaxsoft.identify.loss` or refine further.
    """

    model: object
    params: Params
    init: Params
    free: FreeSet
    labels: list
    std_error: dict
    ci95_low: dict
    ci95_high: dict
    covariance_log: np.ndarray
    correlation: np.ndarray
    history: list
    converged: bool
    message: str
    iterations: int
    metrics: dict
    warnings: list
    timings: dict
    n_sub: int
    segment_length: int
    traces: list = dataclasses.field(default_factory=list, repr=False)
    problem: Problem | None = dataclasses.field(default=None, repr=False)
    variables: Variables | None = dataclasses.field(default=None, repr=False)

    def params_dict(self):
        """The estimate as JSON-ready dict: `Params` fields at the top level (readable by
        `jaxsoft simulate`), plus `model`, `n_sections`, `uncertainty` per free field, and
        `free`, `estimate_log`, `covariance_log` (read by `jaxsoft montecarlo`'s posterior)."""
        out = {name: np.asarray(getattr(self.params, name)).tolist() for name in FITTABLE + ("gravity",)}
        out["model"] = type(self.model).__name__
        out["n_sections"] = self.model.n_sections
        out["free"] = list(self.labels)
        out["estimate_log"] = self.free.pack(self.params).tolist()
        out["covariance_log"] = np.asarray(self.covariance_log).tolist()
        out["uncertainty"] = {
            name: {
                "std_error": self.std_error[name].tolist(),
                "ci95_low": self.ci95_low[name].tolist(),
                "ci95_high": self.ci95_high[name].tolist(),
            }
            for name in self.free.names
        }
        return out

    def summary(self):
        """A table of the free parameters, one line each."""
        lines = [f"{'parameter':<16}{'estimate':>14}{'std error':>12}{'95 % interval':>30}"]
        for name in self.free.names:
            value = np.asarray(getattr(self.params, name)).reshape(-1)
            for i in range(value.size):
                low, high = self.ci95_low[name][i], self.ci95_high[name][i]
                interval = "at bound" if np.isnan(low) else f"[{low:.6g}, {high:.6g}]"
                lines.append(
                    self.free.labels()[self.free.slices()[name].start + i].ljust(16)
                    + f"{value[i]:14.6g}{self.std_error[name][i]:12.3g}"
                    + f"   {interval}".rjust(30)
                )
        return "\n".join(lines)


@dataclasses.dataclass
class Refinement:
    """The output-error step: the final `solution` and its `normal` equations, the
    `problem` with the last pass's sub-steps, `omega` (rad/s) at the estimate, every
    pass's `history`, summed `iterations`, and `warnings`."""

    solution: solvers.Solution
    normal: gauss_newton.NormalEquations
    problem: Problem
    omega: float
    history: list
    iterations: int
    warnings: list


def fit(
    logs,
    *,
    model=None,
    free=DEFAULT_FREE,
    fixed=None,
    init=None,
    bounds=None,
    priors=None,
    noise_std=None,
    segment_s=0.5,
    free_states=True,
    holdout=0.0,
    validate=None,
    open_loop=True,
    window_s=0.05,
    omega_dt=0.5,
    max_iter=40,
    ftol=1e-6,
    jacobian="fd",
    solver="lm",
    optimizer="lbfgs",
    robust=None,
    robust_scale=1.0,
    initial="fit",
    damping=None,
    share_programs=None,
    callback=None,
    progress=None,
):
    """Fit model parameters to logs: equation error, then multiple-shooting output error.

    **Arguments:**
    - `logs`: a `Log`, a list of them, or paths (fitted jointly, one parameter set).
    - `model`: `PCC(N)` by default, N from the logs.
    - `free`: names of fitted `Params` fields (`kb`, `ke`, `rest_length`, `damping`,
      `mass`); all entries of each field are fitted, in log-space (positive).
    - `fixed`: `Params` or dict of the known values (default: sidecar mass and gravity).
    - `init`: where to start instead of the equation-error estimate: `Params`, a dict of
      fields, or an earlier `FitResult` of the same arm (its estimate of the fields both fits
      free, and its fitted segment states where it had a segment at the same sample of the
      same log; the smoothed data give the other states). The free fields `init` leaves out
      start from the equation-error estimate, made with the given ones held.
    - `bounds`: `{name: (low, high)}`; a free `rayleigh` or `loss_time` without one is kept
      at or above `problem.DISSIPATION_FLOORS` (1e-6 1/s, 1e-6 s); `priors`: `{name: (mean,
      std)}` (Gaussian, physical units).
    - `noise_std`: `(2N,)` measurement noise used as channel weights; default: the sidecar's
      `measurement_noise`, else estimated from the data.
    - `segment_s`: multiple-shooting segment duration, s; `free_states`: fit each
      segment's initial state (else take it from the smoothed data).
    - `holdout`: fraction at the end of each log left out of the fit and predicted open
      loop; `validate`: further logs predicted open loop; `open_loop`: also predict each
      fitted log open loop from its first sample; `initial`: the initial state of each
      prediction, `"fit"` (fitted to its first 0.2 s, parameters frozen), `"log"` (smoothed
      first sample) or `"rest"` (see `jaxsoft.identify.predict.predict`).
    - `solver`: `"lm"` (Levenberg-Marquardt on the Gauss-Newton blocks, default; a trial
      changes each fitted field by at most a factor e, `solvers.MAX_LOG_STEP`) or
      `"optax"` (`optimizer` `"lbfgs"` (default) or `"adam"`, or an optax transformation,
      on `jaxsoft.identify.loss` with reverse-mode gradients, `max_iter` steps).
    - `robust`: None (least squares), `"huber"` or `"cauchy"` on the weighted residuals,
      departing from least squares at `robust_scale` noise stds (outliers such as dropped
      motion-capture frames); both solvers minimise the same loss.
    - `damping`: a dissipation model (docs/dissipation.md): `"viscous"`, `"rayleigh"`,
      `"material"` or a sum such as `"rayleigh+material"`: its fields are freed, the other
      dissipation fields held at 0 unless `fixed` gives them (None: `free` as given; several
      candidates: `jaxsoft.identify.select_damping`).
    - `share_programs`: a `shared_programs.SharedPrograms` naming free sets, this fit's
      among them: its compiled Gauss-Newton programs are laid out for all of them, so a
      later fit of another set, on logs cut the same way, compiles nothing new
      (`select_damping` passes its candidates').
    - `jacobian` (LM): `"fd"` (vmapped forward differences of the rollout, default) or
      `"jvp"` (`jax.jacfwd` through the rollout, exact; about 7x slower here).
    - `omega_dt`: RK4 sub-steps are chosen so that `omega h <= omega_dt` for every mode
      the samples resolve (below the Nyquist rate pi / dt; with Kelvin-Voigt loss times
      the faster ones too, to `2 omega_dt`), and the damped rate times h <= 2 for all
      (`output_error.substeps_at`);
      Levenberg-Marquardt evaluates each point with the count it needs (`substep_counter`).
    - `max_iter`, `ftol`: stop after `max_iter` iterations (per pass) or when an accepted
      step lowers the cost by less than `ftol` (relative) where the Gauss-Newton model
      expected little more (`solvers.EXPECTED_GAIN_TOL`).
    - `callback(iteration, cost, lam, step)`: after each iteration (`lam`, `step` NaN for
      optax); `progress(message)`: one line per stage as it starts.

    Each log is checked for plausible values first (`jaxsoft.plausibility.check_log`: a
    clear error for a likely unit mistake, warnings otherwise).

    **Returns:** a `FitResult`.
    """
    begin = time.perf_counter()
    timings = {}
    say = progress or (lambda message: None)
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if jacobian not in ("fd", "jvp"):
        raise ValueError(f"jacobian must be 'fd' or 'jvp', got {jacobian!r}")
    if initial not in INITIAL_STATES:
        raise ValueError(f"initial must be one of {INITIAL_STATES}, got {initial!r}")
    if damping is not None:
        free, fixed = selection.apply_candidate(selection.parse_candidate(damping), free, fixed)
        bounds, priors = (selection.only_free(table, free) for table in (bounds, priors))
    logs = as_logs(logs)
    given = estimated_fields(init) if isinstance(init, FitResult) else init
    checks = [w for log in logs for w in check_log(log, _given_rest_length(fixed, given))]
    problem = make_problem(
        logs, model=model, free=free, fixed=fixed, bounds=bounds, priors=priors, noise_std=noise_std,
        segment_s=segment_s, free_states=free_states, holdout=holdout, window_s=window_s, robust=robust,
        robust_scale=robust_scale, n_sub=1,
    )  # fmt: skip
    start_fields = given_start(problem, init)  # a bad init raises here, before any program compiles
    noise = noise_levels(logs, noise_std, window_s)
    predictions = prediction_plan(logs, noise, holdout, open_loop, validate, noise_std, window_s)
    spread, place = spread_over_devices(problem.segments)
    spread = dataclasses.replace(problem, segments=spread)
    if share_programs is not None:
        spread = shared_programs.lay_out(spread, share_programs)
    # The programs compile in the background while the initializer runs.
    with CompileAhead() as ahead:
        start_vars = jnp.zeros(spread.free.size)
        submit_fit_programs(
            ahead, spread, jacobian, start_vars, spread.segments.y0, [p[1] for p in predictions],
            window_s, initial,
        )  # fmt: skip
        start, start_warnings = starting_point(problem, logs, start_fields, window_s)
        timings["initializer"] = time.perf_counter() - begin
        ahead.wait("probe")

        def solve(problem_, theta):
            ahead.wait("blocks")
            if solver == "lm":
                count, admissible = substep_counter(problem_, logs, omega_dt)
                ahead.wait("cost")
                solution, normal = solvers.levenberg_marquardt(
                    problem_, gauss_newton.evaluator(problem_, spread, place, jacobian, count), theta,
                    max_iter=max_iter, ftol=ftol, callback=callback, admissible=admissible,
                    trial_cost=gauss_newton.cost_evaluator(problem_, spread, place, count),
                    max_step=solvers.MAX_LOG_STEP,
                )  # fmt: skip
                return solution, normal, count(solution.variables.log_params), admissible.refused
            blocks = gauss_newton.evaluator(problem_, spread, place, jacobian)
            solution = solvers.minimize_optax(
                problem_, theta, optimizer=optimizer, max_iter=max_iter, ftol=ftol, callback=callback
            )
            normal = blocks(solution.variables.log_params, solution.variables.states)
            return solution, normal, problem_.n_sub, False

        say(
            f"output error ({solver}): {problem.segments.count} segments of {problem.segments.length} samples"
        )
        theta = problem.variables(start.params, earlier_states(problem, init))
        refined = refine(problem, theta, logs, solve, omega_dt, say)
        timings["output_error"] = time.perf_counter() - begin - timings["initializer"]
        stats, n_residuals = estimate_uncertainty(refined)
        params = refined.problem.params(refined.solution.variables)
        fit_metrics, traces = fit_traces(refined.normal.r, problem.segments, logs, noise)
        clock = time.perf_counter()
        if predictions:
            say(f"{len(predictions)} open-loop prediction(s)")
        entries, predicted = predict(
            refined.problem.model, params, predictions, refined.problem.n_sub, initial, window_s, ahead
        )
        timings["predict"] = time.perf_counter() - clock
    timings["total"] = time.perf_counter() - begin
    solution = refined.solution
    warnings = gauss_newton.precision_warnings() + checks + start_warnings + refined.warnings + stats.warnings
    stop = train_stop(logs, holdout)
    warnings += visibility.unseen_warnings(problem.free, [log.q[:stop] for log in logs], noise)
    placeholders = placeholder_fields(logs, problem.free, fixed)
    for name in placeholders:
        warnings.append(
            f"{name} is neither free nor given (fixed, sidecar): held at the placeholder "
            f"{np.asarray(getattr(problem.base, name)).round(6).tolist()} {PLACEHOLDER_UNITS[name]}"
        )
    if not solution.converged:
        warnings.append(f"output error did not converge: {solution.message}")
    if stats.residual_variance > CHI2_WARNING:
        causes = [f"fields at placeholder values ({', '.join(placeholders)})"] if placeholders else []
        causes += ["a model mismatch (unmodelled dynamics, another damping law)", "noise_std set too small"]
        causes += [] if solution.converged else ["too few iterations (not converged)"]
        warnings.append(
            f"chi^2/dof = {stats.residual_variance:.3g}: the fit is far worse than the noise level; "
            f"likely causes: {'; '.join(causes)}"
        )
    metrics = {
        "cost": solution.cost,
        "n_residuals": n_residuals,
        "chi2_per_dof": stats.residual_variance,
        "iterations": refined.iterations,
        "solver": solver,
        "damping": None if damping is None else selection.label(selection.parse_candidate(damping)),
        "n_sub": refined.problem.n_sub,
        "omega_max_rad_s": refined.omega,
        "segment_length": problem.segments.length,
        "n_segments": problem.segments.count,
        "noise_std": [sigma.tolist() for sigma in noise],
        "equation_error": None if start.rank is None else start.summary(),
        "fit": fit_metrics,
        "predictions": entries,
    }  # fmt: skip
    split = problem.free.split
    return FitResult(
        model=problem.model,
        params=params,
        init=start.params,
        free=problem.free,
        labels=problem.free.labels(),
        std_error=split(stats.std_error),
        ci95_low=split(stats.ci95_low),
        ci95_high=split(stats.ci95_high),
        covariance_log=stats.covariance_log,
        correlation=stats.correlation,
        history=refined.history,
        converged=solution.converged,
        message=solution.message,
        iterations=refined.iterations,
        metrics=metrics,
        warnings=warnings,
        timings=timings,
        n_sub=refined.problem.n_sub,
        segment_length=problem.segments.length,
        traces=traces + predicted,
        problem=refined.problem,
        variables=solution.variables,
    )


def _given_rest_length(fixed, init):
    """Rest lengths given in `fixed` or `init` (for the plausibility check), else None."""
    for source in (init, fixed):
        value = (
            getattr(source, "rest_length", None)
            if isinstance(source, Params)
            else (source or {}).get("rest_length")
        )
        if value is not None:
            return np.asarray(value, float)
    return None


def estimated_fields(result):
    """`{field: value}`: what an earlier `FitResult` estimated (its free fields)."""
    return {name: getattr(result.params, name) for name in result.free.names}


def given_start(problem, init):
    """`{field: value}`: the free fields of `problem` that `init` gives a start for: all of a
    `Params`, a dict's keys (scalars broadcast), an earlier `FitResult`'s estimate of the fields
    it freed too (none for None); raises for unknown names or another arm's shapes."""
    if init is None:
        return {}
    if isinstance(init, FitResult):
        given, whose = estimated_fields(init), "the earlier fit's"
    elif isinstance(init, Params):
        given, whose = {name: getattr(init, name) for name in _FIELDS}, "the given"
    else:
        params = as_params(init, problem.base)  # a dict: its names checked, scalars broadcast
        given, whose = {name: getattr(params, name) for name in init}, "the given"
    carried = {name: given[name] for name in problem.free.names if name in given}
    for name, value in carried.items():
        if np.shape(value) != np.shape(getattr(problem.base, name)):
            raise ValueError(
                f"init: {whose} {name} has shape {np.shape(value)}, this arm's "
                f"{np.shape(getattr(problem.base, name))}: start from values for the same arm"
            )
    return carried


def starting_point(problem, logs, init, window_s):
    """`(InitialEstimate, warnings)`: the free fields `init` gives (`given_start`), and the
    equation-error estimate of the others with those held at their given values, all clipped
    into the bounds; without the equation error (`init` gives every free field) the estimate's
    diagnostics are None."""
    carried = given_start(problem, init)
    base = problem.base.replace(**carried)
    missing = tuple(name for name in problem.free.names if name not in carried)
    if missing:
        free = FreeSet(missing, problem.free.n_sections)
        start = equation_error.initialize(problem.model, logs, free, base, window_s)
    else:
        start = equation_error.InitialEstimate(base, None, None, None, None, [])
    theta = np.clip(problem.free.pack(start.params), np.asarray(problem.lower), np.asarray(problem.upper))
    start = dataclasses.replace(start, params=problem.free.unpack(theta, problem.base))
    return start, list(start.warnings)


def earlier_states(problem, init):
    """Segment initial states `(S, 4N)` to start from: with free states and an earlier
    `FitResult` as `init` that fitted them, its state for each segment that starts at the
    same sample of the same log (the same measured sample there); else, and for the other
    segments, the smoothed data's (`problem.segments.y0`)."""
    states = np.array(problem.segments.y0)
    fitted = isinstance(init, FitResult) and init.problem is not None and init.variables is not None
    if not (fitted and problem.free_states and init.problem.free_states):
        return states
    earlier, fitted_states = init.problem.segments, np.asarray(init.variables.states)
    where = {key: i for i, key in enumerate(zip(earlier.log_index, earlier.start))}
    for j, key in enumerate(zip(problem.segments.log_index, problem.segments.start)):
        i = where.get(key)
        if i is not None and np.array_equal(earlier.q[i, 0], problem.segments.q[j, 0]):
            states[j] = fitted_states[i]
    return states


def substep_counter(problem, logs, omega_dt):
    """`(count, admissible)` for Levenberg-Marquardt: `count(log_params)`, the RK4 sub-steps
    per sample the point needs (`output_error.substeps`, remembered per point), so that each
    point is evaluated with its own count (a Kelvin-Voigt rate or a stiffness that grows
    during the fit raises it: no trial leaves RK4's stable region); `admissible(log_params,
    trial)`, whether the trial needs at most `MAX_SUBSTEP_GROWTH` times `problem.n_sub`, the
    pass's starting count: a parameter the data do not determine (the loss times of a
    static sag) cannot wander where every rollout costs ever more sub-steps, and a wild trial
    of a light, heavily damped joint (a hundred times the count) is not evaluated. A trial
    refused from a point that needs more than half the limit ends the pass there
    (`solvers.EndSolve`): the limit binds, and `refine` passes again with a higher one,
    where the solve would only creep along the limit in ever shorter steps (the sag log's
    rayleigh+material fit: 12 iterations of steps 1e-4 to 1e-5, 2026-12-21)."""
    known = {}

    def count(log_params):
        key = np.asarray(log_params, float).tobytes()
        if key not in known:
            params = problem.params(np.asarray(log_params, float))
            known[key] = output_error.substeps(problem.model, params, logs, omega_dt)[0]
        return known[key]

    limit = substep_limit(problem.n_sub)

    def admissible(log_params, trial):
        try:
            with np.errstate(over="ignore"):  # a wild trial's exp(log-parameter) may overflow
                within = count(trial) <= limit
        except ValueError:  # above the cap, or no finite mode: a step too far
            within = False
        admissible.refused |= not within
        if not within and near_the_limit(count(log_params), problem.n_sub):
            raise solvers.EndSolve(
                f"a trial step needs more than {limit} RK4 sub-steps per sample, the pass's limit, from an "
                f"estimate that needs {count(log_params)} (the limit binds there)"
            )
        return within

    admissible.refused = False  # whether a trial was refused: `refine` then passes again
    return count, admissible


def substep_limit(start):
    """The most RK4 sub-steps per sample a trial may need in a pass that started with `start`."""
    return MAX_SUBSTEP_GROWTH * start


def near_the_limit(count, start):
    """Whether a point that needs `count` sub-steps is within a factor 2 of its pass's limit
    (`substep_limit(start)`): there a refused trial means the limit binds."""
    return 2 * count > substep_limit(start)


def refine(problem, theta, logs, solve, omega_dt, say=lambda message: None):
    """Output error in up to `MAX_PASSES` passes: each starts with the sub-steps the
    current estimate needs (`output_error.substeps`), and passes again when the estimate
    needs more than the solve used at it, or the solve refused a trial for its count while
    the estimate's count came within a factor 2 of the limit.
    `solve(problem, theta) -> (Solution, NormalEquations, n_sub used at the solution,
    refused)` (Levenberg-Marquardt evaluates each point with the count it needs, up to
    `MAX_SUBSTEP_GROWTH` times the pass's start, `substep_counter`). **Returns:** a
    `Refinement`."""
    history, iterations, warnings = [], 0, []
    for attempt in range(1, MAX_PASSES + 1):
        n_sub, omega = output_error.substeps(problem.model, problem.params(theta), logs, omega_dt)
        problem = problem.with_substeps(n_sub)
        say(f"pass {attempt}: {n_sub} RK4 sub-step(s) per sample (fastest mode {omega:.3g} rad/s)")
        solution, normal, used, refused = solve(problem, theta)
        problem = problem.with_substeps(used)
        theta = solution.variables
        history += solution.history
        iterations += solution.iterations
        needed, omega = output_error.substeps(problem.model, problem.params(theta), logs, omega_dt)
        if used != n_sub:
            say(f"the estimate is evaluated with {used} RK4 sub-steps per sample")
        # A refusal matters once the estimate's count nears the pass's limit: a wild trial far
        # from it (a light joint's damping flung up) was only a rejected step.
        refused = refused and near_the_limit(used, n_sub)
        if needed <= used and not refused:
            break
        last = attempt == MAX_PASSES
        if refused:
            warnings.append(
                f"pass {attempt} refused trial steps that need more than {substep_limit(n_sub)} RK4 "
                "sub-steps per sample "
                + (
                    f"in the last of {MAX_PASSES} passes: the estimate may sit where that limit held it "
                    "(give bounds on ke and the dissipation)"
                    if last
                    else f"({MAX_SUBSTEP_GROWTH} times its start): refitting from its estimate"
                )
            )
        elif last:
            warnings.append(
                f"the fitted arm needs {needed} RK4 sub-steps per sample, more than the {used} of the last "
                f"of {MAX_PASSES} passes: not refitted again, so the estimate may carry integration error "
                "(give bounds on ke or a smaller omega_dt)"
            )
        else:
            warnings.append(
                f"the fitted arm is stiffer than the start: refitting with {needed} RK4 sub-steps per sample"
            )
    return Refinement(solution, normal, problem, omega, history, iterations, warnings)


def estimate_uncertainty(refined):
    """`(Uncertainty, n_residuals)` at the solution, from its Gauss-Newton matrix; entries
    the solver left at a bound are held there (`uncertainty.summarize_within_bounds`)."""
    problem = refined.problem
    theta = np.asarray(refined.solution.variables.log_params)
    H, _, cost = solvers.assemble(problem, refined.normal, theta)
    n_residuals = int(np.asarray(refined.normal.r).size)
    stats = uncertainty.summarize_within_bounds(
        theta, H, cost, n_residuals, problem.free.labels(), problem.lower, problem.upper
    )
    return stats, n_residuals


def prediction_plan(logs, noise, holdout, open_loop, validate, noise_std, window_s):
    """`(kind, log, noise std)` of each open-loop prediction: the fitted logs (noise
    `noise`), their held-out ends, and the validation logs (loaded now, so a bad one
    fails before the fit)."""
    stop = train_stop(logs, holdout)
    out = []
    for i, log in enumerate(logs):
        if open_loop:
            out.append(("open_loop", log, noise[i]))
        if holdout > 0:
            out.append(("holdout", _slice(log, stop, log.t.shape[0]), noise[i]))
    validate = as_logs(validate) if validate else []
    out += [
        ("validation", log, sigma)
        for log, sigma in zip(validate, noise_levels(validate, noise_std, window_s))
    ]
    return out


def predict(model, params, predictions, n_sub, initial, window_s, ahead):
    """Open-loop predictions of `(kind, log, noise std)` from `initial` states (see
    `jaxsoft.identify.predict`): their metrics and `Trace`s."""
    entries, traces = [], []
    ahead.wait("fit_state")
    ahead.wait("open_loop")
    for kind, log, sigma in predictions:
        prediction = predict_one(model, params, log, sigma, n_sub, initial, kind, window_s)
        traces.append(prediction.trace)
        entries.append(prediction.entry)
    return entries, traces


def _slice(log, start, stop):
    qd = None if log.qd is None else log.qd[start:stop]
    return Log(
        t=log.t[start:stop],
        q=log.q[start:stop],
        tau=log.tau[start:stop],
        qd=qd,
        meta=log.meta,
        source=log.source,
    )
