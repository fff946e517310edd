"""A fit in observation space by multiple shooting: `Params` fields, channel gains,
offsets and lags, and the tracker calibration, from markers or poses and raw inputs.

    fit = fit_experiment("data/tendon_arm.csv", start={"kb": ..., "ke": ..., "damping": ...},
                         free=("kb", "ke", "rest_length", "damping", "gain", "lag"))

The raw inputs go through the channels (gain, offset, lag: `jaxsoft.actuation`) over the
whole log first, so the lag's state carries across segments; then the log is cut into
segments of `segment_s` seconds of input samples. Each segment is rolled out from its own
initial state (a free unknown, started from the per-frame kinematic inversion, smoothed)
and observed at the frames that fall in it (`observation_error.observed_through`).
Levenberg-Marquardt (`solvers.levenberg_marquardt`) on the bordered block-diagonal
Gauss-Newton system (Jacobians by forward differences of vmapped rollouts, or forward
mode), the segments spread over the CPU cores; 95 % intervals from the Schur complement
(`uncertainty.summarize`, scaled by chi^2/dof as the joint-space fit). The start: the
equation error on the inverted joints estimates the `Params` fields and the gains (the lag
from a grid), `observation_segments.joint_log`.

The unknowns `theta`: the logarithms of the free `Params` fields, gains and lags (positive
by construction, relative steps), and the channel offsets, tracker base (m), angle (rad)
and delay (s) as they are (either sign).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.actuation import effective_inputs
from jaxsoft.experiment import actuators_from_meta, invert_experiment, load_experiment
from jaxsoft.identify.compile_ahead import CompileAhead
from jaxsoft.identify.equation_error import initialize as equation_error
from jaxsoft.identify.gauss_newton import _value_and_jacobian, blocks_of, check_jacobian, precision_warnings
from jaxsoft.identify.observation_error import ObservedRun, observed_program, observed_through
from jaxsoft.identify.observation_segments import ObservedSegments, cut_segments, initial_states, joint_log
from jaxsoft.identify.observation_unknowns import LINEAR_FIELDS, ObservationFree
from jaxsoft.identify.output_error import _probe, substeps_at
from jaxsoft.identify.parameterization import FITTABLE, FreeSet
from jaxsoft.identify.problem import Variables
from jaxsoft.identify.segments import segment_placer
from jaxsoft.identify.solvers import MAX_LOG_STEP, assemble, levenberg_marquardt
from jaxsoft.identify.uncertainty import Z95, summarize_within_bounds
from jaxsoft.identify.visibility import unseen_warnings
from jaxsoft.integrate import OK
from jaxsoft.inversion import joint_noise_std
from jaxsoft.models.pcc import PCC
from jaxsoft.observe import Calibration
from jaxsoft.params import Params

DEFAULT_FREE = ("kb", "ke", "rest_length", "damping", "gain", "lag")
# Start of a free lag whose given (or sidecar) value is 0, s.
LAG_START_S = 0.01
# Log-fitted entries stay within this factor of their start unless bounds are given.
DEFAULT_RANGE = 1e4
# Damping ratio of the start of a damping entry the equation error cannot determine.
FALLBACK_DAMPING_RATIO = 0.05
# Factors on the start lag tried by the equation-error start (the one that fits best is kept).
LAG_GRID = tuple(np.geomspace(0.1, 10.0, 9))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ObservationProblem:
    """What the solver needs: the data (`run`, `segments`), the fixed values (`params`,
    `channels`, `calibration`), bounds on `theta` and (no) priors; static `model`, `free`
    (`ObservationFree`), `free_states`."""

    run: ObservedRun
    segments: ObservedSegments
    params: Params
    channels: object
    calibration: object
    lower: jax.Array
    upper: jax.Array
    prior_mean: jax.Array
    prior_std: jax.Array
    model: object = dataclasses.field(metadata={"static": True})
    free: ObservationFree = dataclasses.field(metadata={"static": True})
    free_states: bool = dataclasses.field(default=True, metadata={"static": True})


@functools.partial(jax.jit, static_argnums=(1,))
def normal_equations(problem, method, theta, states, n_sub):
    """`NormalEquations` at `theta` `(P,)`, `states` `(S, 4N)` with `n_sub` RK4 sub-steps
    per input sample. The effective inputs and their tangents in `theta` are computed once
    over the whole log (the lag is a recursion over it); each segment's Jacobian in
    `[theta, its state]` is one vmapped batch of rollouts (`method` `"fd"`: forward
    differences, compiles several times faster; `"jvp"`: forward mode), its input slice
    linear in `theta` with those tangents (exact at `theta`)."""
    free, run, seg = problem.free, problem.run, problem.segments
    P, L = theta.shape[0], seg.length

    def inputs(x):
        _, channels, _ = free.unpack(x, problem.params, problem.channels, problem.calibration)
        return effective_inputs(run.u, run.dt_u, channels)

    basis = jnp.eye(P, dtype=theta.dtype)
    u, du = jax.vmap(lambda v: jax.jvp(inputs, (theta,), (v,)), out_axes=(None, 0))(basis)

    def one(y0, start, t, y, weight):
        u0 = jax.lax.dynamic_slice_in_dim(u, start, L, axis=0)
        du0 = jax.lax.dynamic_slice_in_dim(du, start, L, axis=1)

        def f(x):
            params, _, calibration = free.unpack(x[:P], problem.params, problem.channels, problem.calibration)
            u_seg = u0 + jnp.tensordot(x[:P] - theta, du0, axes=1)
            y0_ = x[P:] if problem.free_states else y0
            h, status = observed_through(
                problem.model, params, calibration, y0_, u_seg, run.dt_u, t, run, n_sub, batched=True
            )
            r = ((h - y) * weight).reshape(-1)
            return jnp.where(status.code == OK, r, jnp.inf)

        x = jnp.concatenate([theta, y0]) if problem.free_states else theta
        return _value_and_jacobian(f, x, method)

    r, jac = jax.vmap(one)(states, seg.start, seg.t, seg.y, seg.weight)
    return blocks_of(r, jac, P, problem.free_states)


@dataclasses.dataclass(frozen=True)
class ObservationFit:
    """The outcome of `fit_experiment` / `fit_observations`.

    `params`, `channels`, `calibration` at the optimum; `values`, `std_errors`
    `{name: (n,)}` in SI; `labels` per entry of `theta`; `cost` (sum of squared weighted
    residuals), `chi2_dof`; `iterations`, `converged`, `message`, `seconds`; `states`
    `(S, 4N)` the segment start states; `warnings` (identifiability, bounds); `n_sub`;
    `linear` the names fitted as they are; `start` the `Params` the solver started from;
    `at_bound` `{name: (n,) bool}` entries left on a bound (held there: no interval).
    """

    params: object
    channels: object
    calibration: object
    values: dict
    std_errors: dict
    labels: list
    cost: float
    chi2_dof: float
    iterations: int
    converged: bool
    message: str
    seconds: float
    states: np.ndarray
    warnings: list
    n_sub: int
    linear: tuple = ()
    start: object = None
    at_bound: dict = dataclasses.field(default_factory=dict)

    def interval95(self, name):
        """`(low, high)` of the 95 % interval of `name`: `value +- 1.96 sd` for the fields
        fitted as they are (offset, base, angle, delay), else log-normal
        (`exp(log value +- 1.96 sd_log)`)."""
        value, sd = self.values[name], self.std_errors[name]
        if name in self.linear:
            return value - Z95 * sd, value + Z95 * sd
        with np.errstate(over="ignore", invalid="ignore"):
            factor = np.exp(Z95 * sd / value)
        return value / factor, value * factor

    def summary(self):
        """One line per free entry: value, 95 % interval."""
        lines = []
        for name in self.values:
            low, high = self.interval95(name)
            held = self.at_bound.get(name, np.zeros(low.size, bool))
            for i, (v, lo, hi, h) in enumerate(zip(self.values[name], low, high, held)):
                label = name if self.values[name].size == 1 else f"{name}[{i + 1}]"
                interval = "at a bound: held there, no interval" if h else f"95 %: {lo:.6g} to {hi:.6g}"
                lines.append(f"{label:>14} = {v:.6g}  ({interval})")
        return "\n".join(lines)


def solve(problem, theta, states, *, n_sub, max_iter=40, ftol=1e-9, jacobian="fd", callback=None):
    """Levenberg-Marquardt on `problem` from `(theta, states)`, the segments spread over
    the local devices (`spread_segments`); **returns** `ObservationFit`."""
    n_sub_ = jnp.int32(n_sub)
    spread, place = spread_segments(problem)

    def blocks(log_params, states_):
        out = normal_equations(spread, jacobian, jnp.asarray(log_params), place(states_), n_sub_)
        return out.first(problem.segments.count)

    try:
        solution, at = levenberg_marquardt(
            problem,
            blocks,
            Variables(theta, states),
            max_iter=max_iter,
            ftol=ftol,
            xtol=1e-10,
            max_step=np.where(problem.free.linear(), np.inf, MAX_LOG_STEP),
            callback=callback,
        )
    except ValueError as error:  # the start's rollouts fail
        raise ValueError(f"fit_experiment: {error} (or raise n_sub)") from None
    theta = np.asarray(solution.variables.log_params)
    H, _, cost = assemble(problem, at, theta)
    free = problem.free
    seen = int(np.count_nonzero(np.asarray(problem.segments.weight)))
    linear = free.linear()
    stats = summarize_within_bounds(theta, H, cost, seen, free.labels(), problem.lower, problem.upper, linear)
    at_bound = stats.at_bound
    # `summarize` reads theta as logarithms; the linear entries are their values.
    sd_theta = np.sqrt(np.maximum(np.diag(stats.covariance_log), 0.0))
    sd_theta = np.where(
        np.isnan(stats.std_error), np.nan, np.where(np.isinf(stats.std_error), np.inf, sd_theta)
    )
    value = np.where(linear, theta, np.exp(np.where(linear, 0.0, theta)))
    with np.errstate(invalid="ignore"):  # an entry at 0 with an unbounded interval
        std = np.where(linear, sd_theta, value * sd_theta)
    params, channels, calibration = free.unpack(
        jnp.asarray(theta), problem.params, problem.channels, problem.calibration
    )
    return ObservationFit(
        params=params, channels=channels, calibration=calibration,
        values={name: value[part] for name, part in free.slices().items()},
        std_errors={name: std[part] for name, part in free.slices().items()},
        labels=free.labels(), cost=float(cost), chi2_dof=float(stats.residual_variance),
        iterations=solution.iterations, converged=solution.converged, message=solution.message,
        seconds=solution.seconds, states=np.asarray(solution.variables.states), warnings=stats.warnings,
        n_sub=int(n_sub), linear=tuple(name for name in free.names if name in LINEAR_FIELDS),
        at_bound={name: at_bound[part] for name, part in free.slices().items()},
    )  # fmt: skip


def refit_if_stiffer(fit, problem, model, dt, solve_from):
    """`fit` (`ObservationFit`), or, when its estimate needs more RK4 sub-steps per input
    sample than it was solved with (`substeps_at` its segment states: a stiffness or a loss
    time grew), `solve_from(theta, states, n_sub)` once more from the estimate with that
    count, iterations added up and a warning saying so; a warning too when even that
    estimate needs more, or when no count can be had there."""

    def needed(at):
        """`(count, [])`, or `(None, [why not])`."""
        try:
            return substeps_at(model, at.params, at.states[:, : 2 * model.n_sections], dt)[0], []
        except ValueError as error:
            return None, [f"the fitted arm's RK4 sub-steps could not be checked: {error}"]

    count, unchecked = needed(fit)
    if count is None or count <= fit.n_sub:
        return dataclasses.replace(fit, warnings=fit.warnings + unchecked) if unchecked else fit
    refitted = (
        f"the fitted arm needs {count} RK4 sub-steps per input sample, more than the {fit.n_sub} of "
        "the start: refitted from the estimate with that count"
    )
    again = solve_from(problem.free.pack(fit.params, fit.channels, fit.calibration), fit.states, count)
    after, unchecked = needed(again)
    if after is not None and after > again.n_sub:
        unchecked = [
            f"the refitted arm still needs {after} RK4 sub-steps per input sample, more than "
            + f"its {again.n_sub}: the estimate may carry integration error (give n_sub)"
        ]
    return dataclasses.replace(
        again,
        iterations=fit.iterations + again.iterations,
        seconds=fit.seconds + again.seconds,
        warnings=[refitted] + again.warnings + unchecked,
    )


def spread_segments(problem):
    """`(problem, place)`: the problem with its segments padded to a multiple of the local
    device count (copies of the last one, zero weight) and sharded along the segment axis,
    so each device rolls out its share (one per CPU core under `jaxsoft identify`);
    `place(states)` does the same to segment states `(S, 4N)`. On one device: unchanged."""
    seg = problem.segments
    place = segment_placer(seg.count)
    if place is None:
        return problem, jnp.asarray
    padded = dataclasses.replace(
        seg, start=place(seg.start), t=place(seg.t), y=place(seg.y), weight=place(seg.weight, 0)
    )
    return dataclasses.replace(problem, segments=padded), place


def make_observation_problem(model, params, channels, calibration, run, segments, free, free_states=True,
                             bounds=None):  # fmt: skip
    """The `ObservationProblem`; `bounds` `{name: (low, high)}` in SI (either may be None).
    Log-fitted entries without bounds stay within `DEFAULT_RANGE` of their start either way:
    an entry the data push toward 0 (a damping they do not see) stops at the bound, reported
    "at a bound", instead of creeping toward 0 for ever."""
    free = ObservationFree(tuple(free), model.n_sections, int(run.u.shape[1]))
    linear = free.linear()
    start = free.pack(params, channels, calibration)
    reach = np.where(linear, np.inf, np.log(DEFAULT_RANGE))
    lower, upper = start - reach, start + reach
    for name, (lo, hi) in (bounds or {}).items():
        if name not in free.names:
            raise ValueError(f"fit_experiment: bounds given for {name!r}, which is not free ({free.names})")
        part = free.slices()[name]
        to_theta = (lambda v: v) if linear[part][0] else (lambda v: np.log(np.maximum(v, 1e-300)))
        lower[part] = -np.inf if lo is None else to_theta(float(lo))
        upper[part] = np.inf if hi is None else to_theta(float(hi))
    nan = jnp.full(free.size, jnp.nan)
    return ObservationProblem(
        run, segments, params, channels, calibration, jnp.asarray(lower), jnp.asarray(upper), nan, nan,
        model, free, bool(free_states),
    )  # fmt: skip


def fit_observations(model, params, channels, calibration, y0, run, *, free=("kb", "gain", "lag"), n_sub=1,
                     iterations=30, tolerance=1e-10):  # fmt: skip
    """Single shooting: one rollout of the whole `run` (`ObservedRun`) from the known
    state `y0` `(4N,)` (e.g. at rest), the `free` fields fitted from their values in
    `params`, `channels`, `calibration`. **Returns:** `ObservationFit`."""
    calibration = Calibration.identity(run.u.dtype) if calibration is None else calibration
    segments = cut_segments(run, float(run.dt_u) * (run.u.shape[0] - 1), float(calibration.delay))
    problem = make_observation_problem(model, params, channels, calibration, run, segments, free, False)
    theta = problem.free.pack(params, channels, calibration)
    return solve(problem, theta, np.asarray(y0)[None, :], n_sub=n_sub, max_iter=iterations, ftol=tolerance)


# Start fields `fit_experiment` cannot take from a sidecar: the user gives them.
NEEDS_START = ("kb", "ke", "damping")


def start_params(log, start):
    """`Params` to start from: `start` (a `Params`, or a dict of fields over the sidecar's
    `section_mass_kg`, `gravity_m_s2` and `section_lengths_m` as rest lengths).
    `ValueError` naming what is missing."""
    if isinstance(start, Params):
        return start
    start = dict(start or {})
    meta = log.meta
    fields = {"mass": meta.get("section_mass_kg"), "rest_length": meta.get("section_lengths_m"),
              "gravity": meta.get("gravity_m_s2", 9.81)}  # fmt: skip
    fields = {name: value for name, value in fields.items() if value is not None} | start
    missing = [name for name in ("mass", "rest_length", *NEEDS_START) if name not in fields]
    if missing:
        raise ValueError(
            f"fit_experiment: give start values for {missing} (start={{...}}; mass and rest lengths may "
            "come from the sidecar's section_mass_kg and section_lengths_m)"
        )
    return Params(**fields)


def damping_fallback(model, params, undetermined, ratio=FALLBACK_DAMPING_RATIO):
    """`params` with the `undetermined` `(2N,)` damping entries (the equation error gave
    them <= 0) at `ratio` of critical for their joint alone, `2 ratio sqrt(K_ii M_ii)`
    (strain stiffness and mass-matrix diagonal at the rest lengths, straight): a start of
    the right order of magnitude, where the given one may be far off."""
    if not np.any(undetermined):
        return params
    n = model.n_sections
    q = jnp.concatenate([params.rest_length, jnp.zeros(n)])
    critical = 2.0 * jnp.sqrt(model.strain_stiffness(params, q) * jnp.diagonal(model.mass_matrix(params, q)))
    return params.replace(damping=jnp.where(jnp.asarray(undetermined), ratio * critical, params.damping))


def fit_experiment(log, *, model=None, start=None, free=DEFAULT_FREE, channels=None, calibration=None,
                   segment_s=0.5, n_sub=None, max_iter=40, ftol=1e-6, noise_std=None, bounds=None,
                   initialize=True, window_s=0.05, jacobian="fd", callback=None):  # fmt: skip
    """Fit an experiment log by multiple shooting in observation space (module docstring).

    **Arguments:** `log`: an `ExperimentLog` or its path (markers or a pose and raw
    inputs); `start`: `Params` or a dict of start fields (`start_params`); `free`: names
    of `Params` fields, `CHANNEL_FIELDS` and `CALIBRATION_FIELDS`; `channels` a `Channels`
    or dict `{gain, offset, lag}` `(K,)` (default: the sidecar's; a free lag of 0 starts at
    `LAG_START_S`); `calibration` a `Calibration` (default: identity); `segment_s` s of
    inputs per shooting segment; `n_sub` RK4 sub-steps per input sample (default: from the
    fastest mode at the start, and once more from the estimate's, `refit_if_stiffer`);
    `bounds` `{name: (low, high)}` SI; `noise_std` `(K,)`
    (default: the sidecar's); `initialize`: refine the free `Params` fields' start by the
    equation error on the inverted joints (`joint_log`, at the start's channels);
    `jacobian` `"fd"` (forward differences) or `"jvp"` (forward mode);
    `callback(iteration, cost, lam, step)`. The Gauss-Newton blocks and the fastest-mode
    probe compile in background threads while the markers are inverted and the start is
    estimated.

    **Returns:** `ObservationFit`; its warnings name the free stiffness and dashpot entries
    whose inverted coordinate shows no signal above its noise (`unseen_in_markers`).
    **Raises:** `ValueError` (a `LogError` for the log) with what to change.
    """
    log = load_experiment(log) if not hasattr(log, "sensors") else log
    where = log.meta.get("_sidecar", log.source)
    if log.u is None:
        raise ValueError(f"{where}: the experiment has no inputs (u1..uK) to drive the arm")
    model = PCC(log.n_sections) if model is None else model
    actuators, sidecar_channels = actuators_from_meta(log.meta, log.n_sections, where)
    if isinstance(channels, dict):
        channels = sidecar_channels.updated(channels)
    channels = sidecar_channels if channels is None else channels
    if "lag" in free:
        channels = dataclasses.replace(channels, lag=jnp.where(channels.lag > 0, channels.lag, LAG_START_S))
    calibration = Calibration.identity() if calibration is None else calibration
    check_jacobian(jacobian)
    params = start_params(log, start)
    run = ObservedRun.of(log, actuators, noise_std)
    segments = cut_segments(run, segment_s, float(calibration.delay))
    with CompileAhead() as ahead:
        # The start's problem has the shapes of the one solved: its programs compile meanwhile.
        provisional = make_observation_problem(
            model, params, channels, calibration, run, segments, free, True, bounds
        )
        compile_ahead(ahead, provisional, jacobian, probe=n_sub is None)
        inversion, _ = invert_experiment(log, model)
        params, channels, warnings, states = _start(
            log, inversion, model, run, segments, params, channels, free, initialize, window_s
        )
        automatic = n_sub is None
        if automatic:
            ahead.wait("probe")
            n_sub, _ = substeps_at(model, params, states[:, : 2 * model.n_sections], float(run.dt_u))
        problem = make_observation_problem(
            model, params, channels, calibration, run, segments, free, True, bounds
        )
        theta = problem.free.pack(params, channels, calibration)
        ahead.wait("blocks")

        def solve_from(theta_, states_, n_sub_):
            return solve(
                problem, theta_, states_, n_sub=n_sub_, max_iter=max_iter, ftol=ftol, jacobian=jacobian,
                callback=callback,
            )  # fmt: skip

        fit = solve_from(theta, states, n_sub)
        if automatic:
            fit = refit_if_stiffer(fit, problem, model, float(run.dt_u), solve_from)
    noise_given = noise_std is not None or log.noise_std is not None
    warnings = precision_warnings() + warnings + fit.warnings
    warnings += unseen_in_markers(fit, problem.free, model, inversion, run, noise_given)
    return dataclasses.replace(fit, warnings=warnings, start=params)


def unseen_in_markers(fit, free, model, inversion, run, noise_given=True):
    """`visibility.unseen_warnings` of a marker fit: its coordinates are the joints inverted
    from the frames the markers determine (`inversion`), their noise the observation noise
    through the inversion (`joint_noise_std`, RMS over those frames), scaled by the fit's
    `sqrt(chi^2/dof)` when no noise level was given (the fit's weights then assume 1)."""
    q = inversion.determined_q()
    keep = np.all(np.isfinite(q), axis=1)
    if not keep.any():
        return []
    std = np.asarray(joint_noise_std(model, run.sensors, q[keep], np.asarray(run.weight)[keep]))
    sigma = np.sqrt(np.mean(std**2, axis=0)) * (1.0 if noise_given else np.sqrt(fit.chi2_dof))
    return unseen_warnings(free, [q[keep]], [sigma])


def compile_ahead(ahead, problem, jacobian, probe=True):
    """Submit to `ahead` (`CompileAhead`) the compilations `solve` and `substeps_at` will
    need for `problem`'s shapes: the Gauss-Newton blocks (`"blocks"`) and, if `probe`, the
    fastest-mode probe (`"probe"`)."""
    spread, place = spread_segments(problem)
    theta = jax.ShapeDtypeStruct((problem.free.size,), jnp.result_type(float))
    states = place(np.zeros((problem.segments.count, 4 * problem.model.n_sections)))
    ahead.submit("blocks", normal_equations, spread, jacobian, theta, states, np.int32(1))
    if probe:
        params = jax.eval_shape(lambda p: p, problem.params)
        q = jax.ShapeDtypeStruct((2 * problem.model.n_sections,), jnp.result_type(float))
        ahead.submit("probe", _probe, problem.model, params, q)


def _start(log, inversion, model, run, segments, params, channels, free, initialize, window_s):
    """`(params, channels, warnings, states)`: the start of `fit_experiment` from the
    inverted markers (`inversion`: the equation error at `LAG_GRID`, the damping fallback)
    and the segments' start states `(S, 4N)`."""
    warnings = []
    fields = tuple(name for name in free if name in FITTABLE)
    if initialize and fields:
        with_gains = "gain" in free
        start_damping = params.damping
        lags = LAG_GRID if "lag" in free else (1.0,)
        candidates = []
        for factor in lags:  # the lag is not linear: the equation error at a few lags, the best kept
            trial = dataclasses.replace(channels, lag=channels.lag * factor)
            joints, per_channel = joint_log(log, inversion, run, trial)
            if not with_gains:  # the inputs at the given gains are known forces
                joints = dataclasses.replace(
                    joints, tau=joints.tau + np.asarray(per_channel) @ np.asarray(trial.gain)
                )
            estimate = equation_error(
                model, [joints], FreeSet(fields, model.n_sections), params, window_s,
                inputs=[per_channel] if with_gains else None, gains=trial.gain,
            )  # fmt: skip
            candidates.append((estimate.misfit, factor, estimate))
        _, factor, estimate = min(candidates, key=lambda c: c[0])
        channels = dataclasses.replace(channels, lag=channels.lag * factor)
        params, warnings = estimate.params, list(estimate.warnings)
        undetermined = np.asarray(estimate.params.damping) == np.asarray(start_damping)
        if "damping" in fields and undetermined.any():
            params = damping_fallback(model, params, undetermined)
            entries = [int(i) + 1 for i in np.flatnonzero(undetermined)]
            values = np.round(np.asarray(params.damping)[undetermined], 4).tolist()
            ratio = FALLBACK_DAMPING_RATIO
            note = f"equation error: damping{entries} undetermined: starting from {ratio:g} of critical, {values}"
            warnings = [w for w in warnings if not w.startswith("equation error: damping")] + [note]
        if with_gains:
            channels = dataclasses.replace(channels, gain=jnp.asarray(estimate.gains))
    at = np.asarray(segments.start) * float(run.dt_u)
    states = initial_states(inversion.determined_q(), run.t_obs, at, window_s)
    return params, channels, warnings, states


def open_loop_observations(fit, log, model=None, noise_std=None):
    """The open-loop prediction of the whole experiment `log` by `fit`: one rollout from the
    first segment's fitted state through all of the log's inputs. **Returns:** `(observed
    (F, K), status, noise std (K,))` (noise: `noise_std`, else the sidecar's, else 1)."""

    model = PCC(log.n_sections) if model is None else model
    actuators, _ = actuators_from_meta(log.meta, log.n_sections, log.source)
    run = ObservedRun.of(log, actuators, noise_std)
    y, status = observed_program(
        model, fit.params, fit.channels, fit.calibration, jnp.asarray(fit.states[0]), run, np.int32(fit.n_sub)
    )
    return np.asarray(y), status, run.noise_std()
