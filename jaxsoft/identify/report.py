"""Write a fit's outputs: `params.json`, `metrics.json` and PNG plots, atomically."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxsoft.identify import plots
from jaxsoft.io import write_atomic, write_json


def output_names(result):
    """File names `write_outputs` creates for `result`."""
    names = ["params.json", "metrics.json", "loss.png"]
    for i, trace in enumerate(result.traces):
        names.append(f"{trace.kind}_{i}.png")
        if trace.kind == "fit":
            names.append(f"residuals_{i}.png")
    return names


def metrics_dict(result):
    """Metrics, timings, warnings, correlation and the loss history (JSON-ready)."""
    return {
        "converged": result.converged,
        "message": result.message,
        "iterations": result.iterations,
        "history": [float(c) for c in result.history],
        "warnings": list(result.warnings),
        "timings_s": result.timings,
        "labels": list(result.labels),
        "correlation": np.asarray(result.correlation).tolist(),
        "initial_estimate": {
            name: np.asarray(getattr(result.init, name)).tolist() for name in result.free.names
        },
        **result.metrics,
    }


def write_outputs(result, out, force=False, plot=True):
    """Write `params.json`, `metrics.json` and (with `plot`) PNGs into folder `out`.

    Raises `FileExistsError` before writing anything if one exists and not `force`.
    **Returns:** the written paths.
    """
    out = Path(out)
    names = output_names(result) if plot else ["params.json", "metrics.json"]
    existing = [name for name in names if (out / name).exists()]
    if existing and not force:
        raise FileExistsError(f"{out} already holds {', '.join(existing)} (use --force to overwrite)")
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "params.json", result.params_dict(), force=force)
    write_json(out / "metrics.json", metrics_dict(result), force=force)
    written = [out / "params.json", out / "metrics.json"]
    if not plot:
        return written
    write_atomic(out / "loss.png", plots.loss_png(result.history), force=force)
    written.append(out / "loss.png")
    for i, trace in enumerate(result.traces):
        name = Path(trace.log).name
        title = {
            "fit": "multiple-shooting fit",
            "open_loop": "open-loop prediction",
            "holdout": "held-out prediction",
            "validation": "validation (open loop)",
        }[trace.kind]
        path = out / f"{trace.kind}_{i}.png"
        write_atomic(
            path,
            plots.trajectories_png(trace.t, trace.measured, trace.simulated, f"{title}: {name}"),
            force=force,
        )
        written.append(path)
        if trace.kind == "fit":
            path = out / f"residuals_{i}.png"
            residual = trace.measured - trace.simulated
            write_atomic(
                path,
                plots.residuals_png(trace.t, residual, trace.noise_std, f"residuals: {name}"),
                force=force,
            )
            written.append(path)
    return written


def load_params(path):
    """`(model, Params)` from a fit's `params.json` (or any JSON with the `Params` fields,
    `model` and `n_sections`)."""
    from jaxsoft.models import PCC, Paper2007
    from jaxsoft.params import _FIELDS, Params

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such parameter file")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: not valid JSON: {error}") from None
    missing = [name for name in ("mass", "kb", "ke", "rest_length") if name not in data]
    if missing:
        raise ValueError(f"{path}: missing Params fields {missing}")
    models = {"PCC": PCC, "Paper2007": Paper2007}
    name = data.get("model", "PCC")
    if name not in models:
        raise ValueError(f"{path}: unknown model {name!r} (expected one of {sorted(models)})")
    try:
        params = Params(**{field: data[field] for field in _FIELDS if field in data})
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    return models[name](int(data.get("n_sections", params.n_sections))), params


def write_predictions(predictions, out, force=False, plot=True):
    """Write `predictions.json` (the metrics of each `Prediction`) and, with `plot`,
    `prediction_<i>.png` into `out`; refuses before writing if one exists and not `force`.
    **Returns:** the written paths."""
    out = Path(out)
    names = ["predictions.json"] + ([f"prediction_{i}.png" for i in range(len(predictions))] if plot else [])
    existing = [name for name in names if (out / name).exists()]
    if existing and not force:
        raise FileExistsError(f"{out} already holds {', '.join(existing)} (use --force to overwrite)")
    out.mkdir(parents=True, exist_ok=True)
    entries = [p.entry | {"initial_state": p.initial_state.tolist()} for p in predictions]
    write_json(out / "predictions.json", {"predictions": entries}, force=force)
    written = [out / "predictions.json"]
    for i, prediction in enumerate(predictions if plot else []):
        trace = prediction.trace
        title = f"open-loop prediction: {Path(trace.log).name}"
        path = out / f"prediction_{i}.png"
        if trace.names is None:
            png = plots.trajectories_png(trace.t, trace.measured, trace.simulated, title)
        else:
            png = plots.observations_png(trace.t, trace.names, trace.measured, trace.simulated, title)
        write_atomic(path, png, force=force)
        written.append(path)
    return written
