"""Write a fit's outputs: `params.json`, `metrics.json` and PNG plots, atomically."""

from __future__ import annotations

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
