"""`fit`: equation-error start, multiple-shooting output-error refinement, uncertainty."""

from __future__ import annotations

import dataclasses
import time

import jax.numpy as jnp
import numpy as np

from jaxsoft.identify import equation_error, output_error, solvers, uncertainty
from jaxsoft.identify.compile_ahead import CompileAhead
from jaxsoft.identify.parameterization import FITTABLE, FreeSet, as_params
from jaxsoft.io import Log, load_logs
from jaxsoft.params import Params

DEFAULT_FREE = ("kb", "ke", "rest_length", "damping")


@dataclasses.dataclass
class FitResult:
    """Outcome of `fit`.

    `params`: the estimate (`Params`); `init`: the starting point; `labels` `(P,)` of the
    free entries (e.g. `kb[2]`); `std_error`, `ci95_low`, `ci95_high`: dicts field ->
    array over the free fields (physical units); `covariance_log`, `correlation`
    `(P, P)` (log-space, i.e. relative); `history`: cost per iteration; `metrics`: dict
    (NRMSE per channel of the fit and of open-loop predictions, residual RMS, chi^2/dof);
    `warnings`: identifiability and other notes; `timings` (s); `traces`: dicts `kind`
    (`fit`, `open_loop`, `holdout`, `validation`), `log`, `t`, `measured`, `simulated`
    (NaN where a fit segment does not reach) and `noise_std`, for plots.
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

    def params_dict(self):
        """The estimate as JSON-ready dict: `Params` fields at the top level (readable by
        `jaxsoft simulate`), plus `model`, `n_sections`, `uncertainty` per free field, and
        `free`, `estimate_log`, `covariance_log` (read by `jaxsoft montecarlo`'s posterior)."""
        out = {name: np.asarray(getattr(self.params, name)).tolist() for name in FITTABLE + ("gravity",)}
        out["model"] = type(self.model).__name__
        out["n_sections"] = self.model.n_sections
        out["free"] = list(self.labels)
        out["estimate_log"] = np.log(
            np.concatenate([np.asarray(getattr(self.params, n)) for n in self.free.names])
        ).tolist()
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
            value = np.asarray(getattr(self.params, name))
            for i in range(value.size):
                lines.append(
                    f"{name}[{i + 1}]".ljust(16)
                    + f"{value[i]:14.6g}{self.std_error[name][i]:12.3g}"
                    + f"   [{self.ci95_low[name][i]:.6g}, {self.ci95_high[name][i]:.6g}]".rjust(30)
                )
        return "\n".join(lines)


def _as_logs(logs):
    if isinstance(logs, Log):
        return [logs]
    logs = list(logs)
    if logs and not isinstance(logs[0], Log):
        return load_logs(logs)
    if not logs:
        raise ValueError("fit: no logs given")
    return logs


def _template(logs, model, fixed):
    """Starting `Params`: fixed values, else the sidecar's mass and gravity, else placeholders."""
    n = model.n_sections
    d_mean = np.mean(np.concatenate([log.q[:, :n] for log in logs]), axis=0)
    mass = logs[0].mass
    gravity = logs[0].gravity
    placeholder = Params(
        mass=mass if mass is not None else np.ones(n),
        kb=1.0,
        ke=1000.0,
        rest_length=d_mean,
        damping=0.1,
        gravity=9.81 if gravity is None else gravity,
    )
    if isinstance(fixed, Params):
        return fixed, True
    template = as_params(fixed, placeholder)
    return template, mass is not None or (isinstance(fixed, dict) and "mass" in fixed)


def _bound_arrays(free, bounds):
    lower, upper = np.full(free.size, -np.inf), np.full(free.size, np.inf)
    for name, (lo, hi) in (bounds or {}).items():
        if name not in free.names:
            raise ValueError(f"bounds given for {name!r}, which is not free ({free.names})")
        part = free.slices()[name]
        lower[part] = np.log(
            np.maximum(np.broadcast_to(np.asarray(lo, float), (part.stop - part.start,)), 1e-300)
        )
        upper[part] = np.log(np.broadcast_to(np.asarray(hi, float), (part.stop - part.start,)))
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


def nrmse(measured, simulated):
    """Root-mean-square error per channel divided by the channel's standard deviation."""
    err = np.sqrt(np.mean((simulated - measured) ** 2, axis=0))
    return err / np.maximum(np.std(measured, axis=0), 1e-300)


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
    callback=None,
):
    """Fit model parameters to logs: equation error, then multiple-shooting output error.

    **Arguments:**
    - `logs`: a `Log`, a list of them, or paths (fitted jointly, one parameter set).
    - `model`: `PCC(N)` by default, N from the logs.
    - `free`: names of fitted `Params` fields (`kb`, `ke`, `rest_length`, `damping`,
      `mass`); all entries of each field are fitted, in log-space (positive).
    - `fixed`: `Params` or dict of the known values (default: sidecar mass and gravity).
    - `init`: `Params` or dict: start here instead of the equation-error estimate.
    - `bounds`: `{name: (low, high)}`; `priors`: `{name: (mean, std)}` (Gaussian, physical units).
    - `noise_std`: `(2N,)` measurement noise used as channel weights; default: the sidecar's
      `measurement_noise`, else estimated from the data.
    - `segment_s`: multiple-shooting segment duration, s; `free_states`: fit each
      segment's initial state (else take it from the smoothed data).
    - `holdout`: fraction at the end of each log left out of the fit and predicted open
      loop; `validate`: further logs predicted open loop; `open_loop`: also predict each
      fitted log open loop from its first sample.
    - `jacobian`: `"fd"` (vmapped forward differences of the rollout, default) or `"jvp"`
      (`jax.jacfwd` through the rollout, exact; in `benchmarks/bench_identify.py` its fit
      takes about 7x as long).
    - `omega_dt`: RK4 sub-steps are chosen so that `omega_max h <= omega_dt` (and the
      damped rate times h <= 2, `output_error.substeps`).
    - `max_iter`, `ftol`: Levenberg-Marquardt stops after `max_iter` iterations or when
      an accepted step lowers the cost by less than `ftol` (relative).
    - `callback(iteration, cost, lam, step)`: progress.

    **Returns:** a `FitResult`.
    """
    clock = {"start": time.perf_counter()}
    logs = _as_logs(logs)
    n = logs[0].n_sections
    if model is None:
        from jaxsoft.models import PCC

        model = PCC(n)
    if model.n_sections != n:
        raise ValueError(f"{type(model).__name__} has {model.n_sections} sections, the logs {n}")
    free = FreeSet(tuple(free), n)
    template, mass_known = _template(logs, model, fixed)
    if not mass_known and "mass" not in free.names:
        raise ValueError(
            "section masses are unknown: give them in the sidecar (section_mass_kg), in fixed, or free them"
        )
    lower, upper = _bound_arrays(free, bounds)
    prior_mean, prior_std = _prior_arrays(free, priors)
    noise = _noise_levels(logs, noise_std, window_s)
    T = min(log.t.shape[0] for log in logs)
    train_stop = round(T * (1.0 - holdout))
    length = max(4, min(round(segment_s / logs[0].dt) + 1, train_stop))
    seg = output_error.make_segments(logs, length, noise, window_s, None if holdout == 0 else (0, train_stop))
    validate = _as_logs(validate) if validate else []
    predictions = _predictions(logs, noise, holdout, train_stop, open_loop, validate, noise_std, window_s)
    spread, place = output_error.spread_over_devices(seg)
    problem_at = _problem(
        model, free, free_states, jacobian, spread, place, seg, template, prior_mean, prior_std, lower, upper
    )
    # The programs compile in the background while the initializer runs.
    with CompileAhead() as ahead:
        output_error.compile_ahead(
            ahead, model, free, free_states, jacobian, jnp.zeros(free.size), spread.y0, spread, template,
            [log for _, log, _ in predictions], window_s,
        )  # fmt: skip
        warnings = []
        if init is None:
            start, info = equation_error.initialize(model, logs, free, template, window_s)
            warnings += info["warnings"]
        else:
            start = as_params(init, template)
            info = None
            start = template.replace(**{name: getattr(start, name) for name in free.names})
        theta = np.clip(free.pack(start), lower, upper)
        clock["initializer"] = time.perf_counter() - clock["start"]
        y0, solution = np.asarray(seg.y0), None
        ahead.wait("probe")
        for _attempt in range(3):
            n_sub, omega = output_error.substeps(
                model, free.unpack(jnp.asarray(theta), template), logs, omega_dt
            )
            ahead.wait("blocks")
            solution = solvers.levenberg_marquardt(
                problem_at(n_sub), theta, y0, max_iter=max_iter, ftol=ftol, callback=callback
            )
            theta, y0 = solution["theta"], solution["y0"]
            n_sub_final, _ = output_error.substeps(
                model, free.unpack(jnp.asarray(theta), template), logs, omega_dt
            )
            if n_sub_final <= n_sub:
                break
            warnings.append(
                f"the fitted arm is stiffer than the start: refitting with {n_sub_final} RK4 sub-steps per sample"
            )
        clock["output_error"] = time.perf_counter() - clock["start"] - clock["initializer"]
        params = free.unpack(jnp.asarray(theta), template)
        H, _, cost = solvers.assemble(problem_at(n_sub), solution["blocks"], theta)
        n_res = int(np.asarray(solution["blocks"]["r"]).size)
        stats = uncertainty.summarize(theta, H, cost, n_res, free.labels())
        warnings += stats["warnings"]
        if not solution["converged"]:
            warnings.append(f"output error did not converge: {solution['message']}")
        parts = free.slices()
        metrics = {
            "cost": cost,
            "n_residuals": n_res,
            "chi2_per_dof": stats["residual_variance"],
            "iterations": solution["iterations"],
            "n_sub": n_sub,
            "omega_max_rad_s": omega,
            "segment_length": seg.length,
            "n_segments": int(seg.q.shape[0]),
            "noise_std": [np.asarray(x).tolist() for x in noise],
            "equation_error": None if info is None else {k: v for k, v in info.items() if k != "warnings"},
        }
        fit_metrics, traces = _fit_metrics(np.asarray(solution["blocks"]["r"]), seg, logs, noise)
        metrics["fit"] = fit_metrics
        clock["predict"] = time.perf_counter()
        metrics["predictions"], predicted = _predict(model, params, predictions, n_sub, window_s, ahead)
        traces += predicted
        clock["predict"] = time.perf_counter() - clock["predict"]
        clock["total"] = time.perf_counter() - clock["start"]
        del clock["start"]
        return FitResult(
            model=model,
            params=params,
            init=start,
            free=free,
            labels=free.labels(),
            std_error={name: stats["std_error"][parts[name]] for name in free.names},
            ci95_low={name: stats["ci95_low"][parts[name]] for name in free.names},
            ci95_high={name: stats["ci95_high"][parts[name]] for name in free.names},
            covariance_log=stats["covariance_log"],
            correlation=stats["correlation"],
            history=solution["history"],
            converged=solution["converged"],
            message=solution["message"],
            iterations=solution["iterations"],
            metrics=metrics,
            warnings=warnings,
            timings=clock,
            n_sub=n_sub,
            segment_length=seg.length,
            traces=traces,
        )


def _predict(model, params, predictions, n_sub, window_s, ahead):
    """Open-loop predictions `(kind, log, noise std)`: their metrics and traces (lists)."""
    metrics, traces = [], []
    for kind, log, sigma in predictions:
        ahead.wait(f"open_loop{log.t.shape[0]}")
        sim = output_error.simulate_log(model, params, log, n_sub, window_s)
        ok = bool(np.all(np.isfinite(sim)))
        traces.append(
            {
                "kind": kind,
                "log": log.source,
                "t": log.t,
                "measured": log.q,
                "simulated": sim,
                "noise_std": sigma,
            }
        )
        metrics.append(
            {
                "kind": kind,
                "log": log.source,
                "start_s": float(log.t[0]),
                "duration_s": float(log.t[-1] - log.t[0]),
                "ok": ok,
                "nrmse": nrmse(log.q, sim).tolist() if ok else None,
            }
        )
    return metrics, traces


def _predictions(logs, noise, holdout, train_stop, open_loop, validate, noise_std, window_s):
    """`(kind, log, noise std)` of each open-loop prediction: the fitted logs, their
    held-out ends, and the validation logs."""
    out = []
    for i, log in enumerate(logs):
        if open_loop:
            out.append(("open_loop", log, noise[i]))
        if holdout > 0:
            out.append(("holdout", _slice(log, train_stop, log.t.shape[0]), noise[i]))
    out += [
        ("validation", log, sigma)
        for log, sigma in zip(validate, _noise_levels(validate, noise_std, window_s))
    ]
    return out


def _noise_levels(logs, noise_std, window_s):
    out = []
    for log in logs:
        if noise_std is not None:
            sigma = np.broadcast_to(np.asarray(noise_std, float), (2 * log.n_sections,))
        elif log.noise_std is not None:
            sigma = log.noise_std
        else:
            sigma = equation_error.estimate_noise(log.q, log.dt, window_s)
        if not np.all(np.isfinite(sigma) & (sigma > 0)):
            raise ValueError(f"{log.source}: measurement noise levels must be positive, got {sigma}")
        out.append(np.array(sigma, dtype=float))
    return out


def _problem(
    model, free, free_states, jacobian, spread, place, seg, base, prior_mean, prior_std, lower, upper
):
    """`at(n_sub)`: the `solvers.Problem` of the segments `seg` with `n_sub` RK4 sub-steps
    per sample, evaluated on `spread` (`output_error.spread_over_devices`)."""
    if jacobian not in ("fd", "jvp"):
        raise ValueError(f"jacobian must be 'fd' or 'jvp', got {jacobian!r}")

    def at(n_sub):
        def blocks(theta, y0):
            out = output_error.normal_equations(
                model, free, free_states, jacobian, jnp.asarray(theta), place(y0), spread, base, np.int32(n_sub)
            )  # fmt: skip
            return output_error.unpadded(out, seg.q.shape[0])

        return solvers.Problem(blocks, free_states, prior_mean, prior_std, lower, upper)

    return at


def _fit_metrics(r, seg, logs, noise):
    """NRMSE and residual RMS per channel of the multiple-shooting fit (weighted residuals
    `r` `(S, R)`), per log, and the fitted segments as full-length traces (NaN elsewhere)."""
    weight = np.asarray(seg.weight)
    q = np.asarray(seg.q)
    err = r.reshape(q.shape) / weight[:, None, :]
    out, traces = [], []
    for i, log in enumerate(logs):
        mine = np.asarray(seg.log_index) == i
        sim = np.full(log.q.shape, np.nan)
        for s in np.flatnonzero(mine):
            k = seg.start[s]
            sim[k : k + seg.length] = q[s] + err[s]
        traces.append(
            {
                "kind": "fit",
                "log": log.source,
                "t": log.t,
                "measured": log.q,
                "simulated": sim,
                "noise_std": noise[i],
            }
        )
        e = err[mine].reshape(-1, q.shape[-1])
        measured = q[mine].reshape(-1, q.shape[-1])
        out.append(
            {
                "log": log.source,
                "rms_error": np.sqrt(np.mean(e**2, axis=0)).tolist(),
                "nrmse": (
                    np.sqrt(np.mean(e**2, axis=0)) / np.maximum(np.std(measured, axis=0), 1e-300)
                ).tolist(),
            }
        )
    return out, traces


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
