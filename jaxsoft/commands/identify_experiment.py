"""`jaxsoft identify` on an experiment log (markers or a pose, raw actuator inputs): the
observation-space fit `jaxsoft.identify.fit_experiment`, its outputs and report.

Writes `params.json` (the `Params` fields at the top level, readable by `jaxsoft simulate`,
plus `channels`, `calibration` and the intervals of every free entry), `metrics.json`
(chi^2/dof, iterations, the open-loop prediction of the log from the fitted first state:
RMSE per coordinate in m and noise stds, NRMSE) and `open_loop_markers.png`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from jaxsoft.outputs import check_output_folder

OUTPUTS = ("params.json", "metrics.json")
PLOTS = ("open_loop_markers.png",)
# `[fit]` keys of the joint-space fit that an experiment fit takes too (the rest are refused).
FIT_KEYS = ("segment_s", "max_iter", "ftol", "window_s", "jacobian")


def is_experiment(path, sidecar=None):
    """Whether the log at `path` is an experiment log: its sidecar describes markers or a pose."""
    from jaxsoft.io import _read_sidecar

    meta = _read_sidecar(Path(path), sidecar)
    return "markers" in meta or "pose" in meta


def run_experiment(args, job, paths, sidecars, shaped):
    """Fit the one experiment log `paths[0]` with the checked `job` (`shaped(N)`: the job
    checked again with the arm's N, per-section values broadcast); print and write the outputs."""
    from jaxsoft.experiment import load_experiment
    from jaxsoft.identify.observation_fit import fit_experiment
    from jaxsoft.io import write_json

    progress = args.progress
    if len(paths) != 1 or job["validate"]:
        raise ValueError(
            f"experiment logs are fitted one at a time, without validate logs: got {len(paths)} log(s) "
            f"and {len(job['validate'])} validate log(s)"
        )
    refused = sorted(set(job["fit"]) - set(FIT_KEYS))
    if refused or job["priors"] or job["model"] != "PCC":
        raise ValueError(
            f"an experiment fit takes [fit] keys {list(FIT_KEYS)}, no priors, model PCC; got {refused or ''}"
            f"{' priors' if job['priors'] else ''}{' model ' + job['model'] if job['model'] != 'PCC' else ''}"
        )
    log = load_experiment(paths[0], sidecars[0])
    job = job | {key: shaped(log.n_sections)[key] for key in ("fixed", "init", "bounds")}
    out = Path(args.out) if args.out else Path(f"{Path(paths[0]).stem}_identify")
    check_output_folder(out, OUTPUTS, () if args.no_plots else PLOTS, force=args.force)
    progress(
        f"experiment {Path(paths[0]).name}: {log.t.size} frames of {len(log.names)} coordinates, "
        f"{0 if log.u is None else log.u.shape[0]} input samples; free {', '.join(job['free'])}"
    )

    def report(iteration, cost, lam, step):
        progress(f"iteration {iteration:3d}  loss {cost:14.6g}  lambda {lam:8.1e}  step {step:9.2e}")

    start = {**job["fixed"], **job["init"]}
    fit = fit_experiment(
        log, start=start, free=tuple(job["free"]), channels=job["channels"] or None,
        calibration=_calibration(job["calibration"]), bounds={k: tuple(v) for k, v in job["bounds"].items()},
        callback=report, **job["fit"],
    )  # fmt: skip
    print(fit.summary())
    print(
        f"chi^2/dof {fit.chi2_dof:.3f}; {fit.message}; {fit.iterations} iterations; RK4 sub-steps {fit.n_sub}"
    )
    metrics, predicted = metrics_of(fit, log)
    rmse = " ".join(f"{v * 1e3:.2f}" for v in metrics["open_loop"]["rmse"])
    print(f"open-loop prediction RMSE per coordinate (mm): {rmse}")
    for warning in fit.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    write_json(out / "params.json", params_dict(fit), force=args.force)
    write_json(out / "metrics.json", metrics, force=args.force)
    written = [out / "params.json", out / "metrics.json"]
    if not args.no_plots:
        written.append(_plot(log, predicted, out, args.force))
    progress(f"wrote {len(written)} files to {out}")
    return 0


def _calibration(values):
    from jaxsoft.observe import Calibration

    return Calibration.of(values) if values else None


def params_dict(fit):
    """JSON-ready: the `Params` fields at the top level (for `jaxsoft simulate`), `model`,
    `n_sections`, `channels`, `calibration`, and `uncertainty` per free name."""
    from jaxsoft.identify.parameterization import FITTABLE

    out = {name: np.asarray(getattr(fit.params, name)).tolist() for name in FITTABLE + ("gravity",)}
    out |= {"model": "PCC", "n_sections": fit.params.n_sections, "free": list(fit.labels)}
    out["channels"] = {
        name: np.asarray(getattr(fit.channels, name)).tolist() for name in ("gain", "offset", "lag")
    }
    out["calibration"] = {
        name: np.asarray(getattr(fit.calibration, name)).tolist() for name in ("base", "angle", "delay")
    }
    uncertainty = {}
    for name, value in fit.values.items():
        low, high = fit.interval95(name)
        uncertainty[name] = {
            "value": value,
            "std_error": fit.std_errors[name],
            "ci95_low": low,
            "ci95_high": high,
        }
    out["uncertainty"] = uncertainty
    return out


def metrics_of(fit, log):
    """`(metrics, predicted (F, K))`: the fit's statistics and the open-loop prediction of
    the whole log from the first segment's fitted state (`metrics.prediction_entry` per
    coordinate; NaN samples left out)."""
    from jaxsoft.identify.experiment_predict import observation_entry
    from jaxsoft.identify.observation_fit import open_loop_observations

    predicted, status, noise = open_loop_observations(fit, log)
    entry = observation_entry("open_loop", log, np.asarray(predicted), noise, status)
    metrics = {
        "coordinates": log.names, "chi2_per_dof": fit.chi2_dof, "cost": fit.cost,
        "iterations": fit.iterations,
        "converged": fit.converged, "message": fit.message, "seconds": fit.seconds, "n_sub": fit.n_sub,
        "warnings": fit.warnings, "open_loop": entry,
    }  # fmt: skip
    return metrics, predicted


def _plot(log, predicted, out, force):
    from jaxsoft.identify.plots import observations_png
    from jaxsoft.io import write_atomic

    title = "markers: measured (dots) and open-loop prediction of the fitted model (lines)"
    path = out / PLOTS[0]
    write_atomic(path, observations_png(log.t, log.names, log.y, np.asarray(predicted), title), force=force)
    return path
