"""The identification problem as data, and its differentiable residuals and loss.

    problem = make_problem(logs, free=("kb", "ke"), fixed=...)   # a pytree
    theta = problem.variables(start_params)                     # a pytree: log-parameters, states
    loss(theta, problem)                                        # jit-, vmap-, grad-compatible

`theta.log_params` `(P,)` are the logarithms of the free `Params` entries (positive by
construction, relative steps), `theta.states` `(S, 4N)` the initial states of the
multiple-shooting segments (`problem.free_states` says whether the fit moves them).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.identify import output_error
from jaxsoft.identify.parameterization import FreeSet, as_params
from jaxsoft.identify.segments import Segments, make_segments
from jaxsoft.identify.smoothing import estimate_noise
from jaxsoft.io import Log, load_logs
from jaxsoft.params import Params

DEFAULT_FREE = ("kb", "ke", "rest_length", "damping")
ROBUST_LOSSES = ("huber", "cauchy")
# Rollout layout of `residuals` (scan_stages, batched), chosen for reverse mode: the array
# layout with RK4's stages as a scan compiles 3x faster than unrolled stages and runs 2x
# faster than the batched layout (1-section fit, value_and_grad of `loss`, 2026-12-15).
LAYOUT = (True, False)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Variables:
    """What a fit moves: `log_params` `(P,)` (log of the free entries, `FreeSet` order) and
    `states` `(S, 4N)` (segment initial states `[q, qd]`, SI units)."""

    log_params: jax.Array
    states: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Problem:
    """Everything the loss needs.

    - `segments`: the data (`Segments`); `base`: `Params` holding the fixed values;
    - `prior_mean`, `prior_std` `(P,)`: Gaussian priors on the physical values (NaN: none);
    - `lower`, `upper` `(P,)`: bounds on `log_params` (solvers keep to them);
    - static: `model`, `free` (`FreeSet`), `free_states`, `n_sub` (RK4 sub-steps per
      sample), `robust` (None, `"huber"` or `"cauchy"` on the weighted residuals) and
      `robust_scale` (where the robust loss departs from least squares, in noise stds);
    - `layout`: None, or (the device-side problem of a fit whose programs serve other free
      sets too) the `shared_programs.Layout` of `free`, a union of free sets.
    """

    segments: Segments
    base: Params
    prior_mean: jax.Array
    prior_std: jax.Array
    lower: jax.Array
    upper: jax.Array
    model: object = dataclasses.field(metadata={"static": True})
    free: FreeSet = dataclasses.field(metadata={"static": True})
    free_states: bool = dataclasses.field(default=True, metadata={"static": True})
    n_sub: int = dataclasses.field(default=1, metadata={"static": True})
    robust: str | None = dataclasses.field(default=None, metadata={"static": True})
    robust_scale: float = dataclasses.field(default=1.0, metadata={"static": True})
    layout: object = None

    def params(self, theta):
        """The `Params` of `theta` (a `Variables` or its `log_params`)."""
        log_params = theta.log_params if isinstance(theta, Variables) else theta
        return self.free.unpack(
            log_params if isinstance(log_params, jax.Array) else np.asarray(log_params), self.base,
            None if self.layout is None else self.layout.held,
        )  # fmt: skip

    def variables(self, params=None, states=None):
        """`Variables` at `params` (default: `base`) and `states` (default: from the smoothed data)."""
        params = self.base if params is None else params
        states = self.segments.y0 if states is None else states
        return Variables(jnp.asarray(self.free.pack(params)), jnp.asarray(states))

    def with_substeps(self, n_sub):
        return dataclasses.replace(self, n_sub=int(n_sub))


def make_problem(
    logs,
    *,
    model=None,
    free=DEFAULT_FREE,
    fixed=None,
    bounds=None,
    priors=None,
    noise_std=None,
    segment_s=0.5,
    free_states=True,
    holdout=0.0,
    window_s=0.05,
    robust=None,
    robust_scale=1.0,
    n_sub=None,
):
    """Build the `Problem` of `logs` (`Log`s or paths); arguments as for `jaxsoft.identify.fit`.
    `n_sub` default: from the fastest mode at the fixed values (`output_error.substeps`)."""
    logs = as_logs(logs)
    model = model_for(logs, model)
    free = FreeSet(tuple(free), model.n_sections)
    base = template(logs, free, fixed)
    if robust not in (None, *ROBUST_LOSSES):
        raise ValueError(f"robust must be None or one of {ROBUST_LOSSES}, got {robust!r}")
    if not (np.isfinite(robust_scale) and robust_scale > 0):
        raise ValueError(f"robust_scale must be a positive number of noise stds, got {robust_scale}")
    lower, upper = _bound_arrays(free, bounds)
    prior_mean, prior_std = _prior_arrays(free, priors)
    stop = train_stop(logs, holdout)
    length = max(4, min(round(segment_s / logs[0].dt) + 1, stop))
    span = None if holdout == 0 else (0, stop)
    segments = make_segments(logs, length, noise_levels(logs, noise_std, window_s), window_s, span)
    if n_sub is None:
        n_sub, _ = output_error.substeps(model, base, logs)
    return Problem(
        segments=segments,
        base=base,
        prior_mean=jnp.asarray(prior_mean),
        prior_std=jnp.asarray(prior_std),
        lower=jnp.asarray(lower),
        upper=jnp.asarray(upper),
        model=model,
        free=free,
        free_states=bool(free_states),
        n_sub=int(n_sub),
        robust=robust,
        robust_scale=float(robust_scale),
    )


def segment_residuals(problem, log_params, y0, tau, q, weight, n_sub, scan_stages=True, batched=True):
    """Weighted residuals `(L 2N,)` of one segment (inf if its rollout fails); `scan_stages`,
    `batched`: the rollout's layout (see `output_error.simulated_joints`)."""
    params = problem.params(log_params)
    return output_error.weighted_residuals(
        problem.model, params, y0, tau, q, weight, problem.segments.dt, n_sub, scan_stages, batched
    )


def residuals(theta, problem):
    """Weighted residuals of all segments `(S, L 2N)` (inf for a failed rollout) and the
    prior residuals `(P,)` (zero where no prior): `(data, prior)`. Differentiable in
    `theta` (a `Variables`) in forward and reverse mode; `problem.n_sub` sub-steps."""
    seg = problem.segments

    def one(y0, tau, q, weight):
        return segment_residuals(problem, theta.log_params, y0, tau, q, weight, problem.n_sub, *LAYOUT)

    data = jax.vmap(one)(theta.states, seg.tau, seg.q, seg.weight)
    return data, prior_residuals(theta.log_params, problem.prior_mean, problem.prior_std)


def loss(theta, problem):
    """`sum rho(r^2)` over the weighted data residuals (`rho(s) = s`, or the robust
    `problem.robust`) plus the squared prior residuals: the cost the solvers minimise
    (inf if a rollout fails). jit-, vmap- and grad-compatible in `theta`."""
    data, prior = residuals(theta, problem)
    return jnp.sum(robust_cost(data**2, problem.robust, problem.robust_scale)) + jnp.sum(prior**2)


def robust_cost(s, kind, scale):
    """`rho(s)` of squared residuals `s`: `s` (least squares), Huber (`s` up to `scale^2`,
    then linear in `sqrt(s)`) or Cauchy (`scale^2 log(1 + s / scale^2)`)."""
    if kind is None:
        return s
    c2 = scale**2
    if kind == "huber":
        root = jnp.sqrt(jnp.maximum(s, c2))
        return jnp.where(s <= c2, s, 2.0 * scale * root - c2)
    return c2 * jnp.log1p(s / c2)


def robust_weight(s, kind, scale):
    """`rho'(s)`: the weight of each squared residual in the Gauss-Newton (IRLS) blocks."""
    if kind is None:
        return jnp.ones_like(s)
    c2 = scale**2
    if kind == "huber":
        return jnp.where(s <= c2, 1.0, scale / jnp.sqrt(jnp.maximum(s, c2)))
    return 1.0 / (1.0 + s / c2)


def prior_residuals(log_params, mean, std):
    """`(exp(theta) - mean) / std` where a prior is given (finite `std`), else 0; numpy in,
    numpy out (the solvers' host side compiles nothing)."""
    xp = np if isinstance(log_params, np.ndarray) else jnp
    has = xp.isfinite(std)
    value = xp.exp(xp.where(has, log_params, 0.0))  # only where a prior is: a far trial must not overflow
    return xp.where(has, (value - xp.where(has, mean, 0.0)) / xp.where(has, std, 1.0), 0.0)


def as_logs(logs):
    """A list of `Log`s from a `Log`, `Log`s or paths."""
    if isinstance(logs, Log):
        return [logs]
    logs = list(logs)
    if not logs:
        raise ValueError("fit: no logs given")
    return logs if isinstance(logs[0], Log) else load_logs(logs)


def model_for(logs, model):
    """`model`, or `PCC(N)` with N from the logs; checked against the logs."""
    n = logs[0].n_sections
    if model is None:
        from jaxsoft.models import PCC

        model = PCC(n)
    if model.n_sections != n:
        raise ValueError(f"{type(model).__name__} has {model.n_sections} sections, the logs {n}")
    return model


# Fallback starts of the free Rayleigh (1/s) and Kelvin-Voigt (s) fields; held at 0 when not free.
DISSIPATION_STARTS = {"rayleigh": 0.1, "loss_time": 1e-3}
# Lower bounds of those fields where free and no bound is given: below them a dashpot does
# nothing a log can show (a loss time of 1 us damps a 100 Hz mode with a damping ratio of
# 3e-4; 1e-6 1/s of Rayleigh damping decays in 11 days). Without them, a coefficient the
# data push towards zero runs off in log space (1e-47 s on the Cosserat steps log, reported
# as an interval of 0 to inf) instead of stopping "at bound".
DISSIPATION_FLOORS = {"rayleigh": 1e-6, "loss_time": 1e-6}


def template(logs, free, fixed):
    """Starting `Params`: fixed values, else the sidecar's mass and gravity, else placeholders."""
    n = free.n_sections
    d_mean = np.mean(np.concatenate([log.q[:, :n] for log in logs]), axis=0)
    mass, gravity = logs[0].mass, logs[0].gravity
    placeholder = Params(
        mass=mass if mass is not None else np.ones(n),
        kb=1.0,
        ke=1000.0,
        rest_length=d_mean,
        damping=0.1,
        gravity=9.81 if gravity is None else gravity,
        **{name: value for name, value in DISSIPATION_STARTS.items() if name in free.names},
    )
    if isinstance(fixed, Params):
        return fixed
    mass_known = mass is not None or (isinstance(fixed, dict) and "mass" in fixed)
    if not mass_known and "mass" not in free.names:
        raise ValueError(
            "section masses are unknown: give them in the sidecar (section_mass_kg), in fixed, or free them"
        )
    return as_params(fixed, placeholder)


# Fields `template` may fill with placeholders (gravity defaults to 9.81 m/s^2, as documented).
PLACEHOLDER_UNITS = {"mass": "kg", "kb": "N m^2", "ke": "N/m", "rest_length": "m", "damping": "SI units"}


def placeholder_fields(logs, free, fixed):
    """Fields `template` fills with placeholder values: neither free, nor in `fixed`, nor
    (mass) in the sidecar."""
    if isinstance(fixed, Params):
        return []
    given = set(free.names) | set(fixed or {}) | ({"mass"} if logs[0].mass is not None else set())
    return [name for name in PLACEHOLDER_UNITS if name not in given]


def train_stop(logs, holdout):
    """Samples of each log used by the fit (the rest is held out)."""
    return round(min(log.t.shape[0] for log in logs) * (1.0 - holdout))


def noise_levels(logs, noise_std, window_s):
    """Measurement noise std `(2N,)` per log: `noise_std`, else the sidecar's, else estimated."""
    out = []
    for log in logs:
        if noise_std is not None:
            sigma = np.broadcast_to(np.asarray(noise_std, float), (2 * log.n_sections,))
        elif log.noise_std is not None:
            sigma = log.noise_std
        else:
            sigma = estimate_noise(log.q, log.dt, window_s)
        if not np.all(np.isfinite(sigma) & (sigma > 0)):
            raise ValueError(f"{log.source}: measurement noise levels must be positive, got {sigma}")
        out.append(np.array(sigma, dtype=float))
    return out


def _bound_arrays(free, bounds):
    """`(lower, upper)` `(P,)` on theta from `{name: (low, high)}`, `DISSIPATION_FLOORS`
    where no bound is given."""
    lower, upper = np.full(free.size, -np.inf), np.full(free.size, np.inf)
    floors = {name: (low, np.inf) for name, low in DISSIPATION_FLOORS.items() if name in free.names}
    for name, (lo, hi) in {**floors, **(bounds or {})}.items():
        if name not in free.names:
            raise ValueError(f"bounds given for {name!r}, which is not free ({free.names})")
        part = free.slices()[name]
        size = part.stop - part.start
        lower[part] = np.log(np.maximum(np.broadcast_to(np.asarray(lo, float), (size,)), 1e-300))
        upper[part] = np.log(np.broadcast_to(np.asarray(hi, float), (size,)))
    return lower, upper


def _prior_arrays(free, priors):
    mean, std = np.full(free.size, np.nan), np.full(free.size, np.nan)
    for name, (mu, sigma) in (priors or {}).items():
        if name not in free.names:
            raise ValueError(f"prior given for {name!r}, which is not free ({free.names})")
        part = free.slices()[name]
        size = part.stop - part.start
        mean[part] = np.broadcast_to(np.asarray(mu, float), (size,))
        std[part] = np.broadcast_to(np.asarray(sigma, float), (size,))
        if np.any(std[part] <= 0):
            raise ValueError(f"prior std for {name} must be positive, got {sigma}")
    return mean, std
