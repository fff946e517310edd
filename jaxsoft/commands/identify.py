"""`jaxsoft identify LOG... [--config JOB.toml]`: fit parameters to logs, with intervals,
metrics and plots."""

from __future__ import annotations

import sys
import time
import tomllib
from pathlib import Path

FIT_KEYS = (
    "segment_s",
    "free_states",
    "holdout",
    "open_loop",
    "window_s",
    "omega_dt",
    "max_iter",
    "ftol",
    "jacobian",
)


def register(subparsers):
    parser = subparsers.add_parser(
        "identify",
        help="fit stiffness, rest lengths and damping to recorded logs",
        description="Fit model parameters to one or more logs (CSV or NPZ with a JSON/TOML sidecar; jointly, "
        "one parameter set): equation-error start, multiple-shooting Levenberg-Marquardt, Gauss-Newton "
        "intervals. Writes params.json (readable by `jaxsoft simulate`), metrics.json and PNG plots.",
    )
    parser.add_argument("logs", nargs="*", metavar="LOG", help="log files (added to the job file's logs)")
    parser.add_argument("--config", help="job file (TOML, see identify/README.md)")
    parser.add_argument("--free", help="comma-separated fitted fields, e.g. kb,ke,rest_length,damping")
    parser.add_argument("--model", choices=("PCC", "Paper2007"), help="model (default PCC)")
    parser.add_argument("--holdout", type=float, help="fraction at the end of each log predicted, not fitted")
    parser.add_argument("--jacobian", choices=("fd", "jvp"), help="Jacobian of the rollout (default fd)")
    parser.add_argument("--out", help="output folder (default: <first log stem>_identify)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs in --out")
    parser.set_defaults(run=run)


def load_job(path):
    """Read a job file: `{logs, model, free, fixed, init, bounds, priors, validate, fit kwargs}`,
    with log paths resolved relative to the job file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such job file")
    try:
        job = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{path}: not valid TOML: {error}") from None
    known = {"logs", "model", "free", "fixed", "init", "bounds", "priors", "validate", "fit", "description"}
    unknown = set(job) - known
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)} (expected {sorted(known)})")
    unknown = set(job.get("fit", {})) - set(FIT_KEYS)
    if unknown:
        raise ValueError(f"{path}: unknown [fit] keys {sorted(unknown)} (expected {list(FIT_KEYS)})")
    for key in ("logs", "validate"):
        job[key] = [
            str((path.parent / p).resolve()) if not Path(p).is_absolute() else p for p in job.get(key, [])
        ]
    return job


def run(args) -> int:
    import jax

    from jaxsoft.xla_flags import use_one_cpu_device_per_core

    use_one_cpu_device_per_core()  # the fit's rollouts are spread over the devices
    jax.config.update("jax_enable_x64", True)
    from jaxsoft.identify import fit
    from jaxsoft.identify.report import write_outputs
    from jaxsoft.io import load_logs
    from jaxsoft.models import PCC, Paper2007

    job = load_job(args.config) if args.config else {"logs": [], "validate": []}
    paths = list(args.logs) + job["logs"]
    if not paths:
        raise ValueError("no log given (pass LOG files or a --config job file with logs = [...])")
    logs = load_logs(paths)
    name = args.model or job.get("model", "PCC")
    models = {"PCC": PCC, "Paper2007": Paper2007}
    if name not in models:
        raise ValueError(f"unknown model {name!r}: expected one of {sorted(models)}")
    model = models[name](logs[0].n_sections)
    kwargs = dict(job.get("fit", {}))
    for key in ("holdout", "jacobian"):
        if getattr(args, key) is not None:
            kwargs[key] = getattr(args, key)
    free = args.free.split(",") if args.free else job.get("free", ["kb", "ke", "rest_length", "damping"])
    out = Path(args.out) if args.out else Path(f"{Path(paths[0]).stem}_identify")
    if (out / "params.json").exists() and not args.force:
        raise FileExistsError(f"{out}/params.json exists (use --force to overwrite)")
    start = time.perf_counter()
    print(
        f"jaxsoft identify: {len(logs)} log(s), {sum(l.t.size for l in logs)} samples, model {name}, "
        f"free {', '.join(free)}",
        file=sys.stderr,
    )

    def progress(iteration, cost, lam, step):
        print(
            f"  iteration {iteration:3d}  loss {cost:14.6g}  lambda {lam:8.1e}  step {step:9.2e}  "
            f"({time.perf_counter() - start:6.1f} s)",
            file=sys.stderr,
            flush=True,
        )

    result = fit(
        logs,
        model=model,
        free=free,
        fixed=job.get("fixed"),
        init=job.get("init"),
        bounds=job.get("bounds"),
        priors=job.get("priors"),
        validate=job["validate"] or None,
        callback=progress,
        **kwargs,
    )
    print(result.summary())
    for entry in result.metrics["predictions"]:
        values = entry.get("failure", "failed") if entry["nrmse"] is None else " ".join(
            "below-noise" if v is None else f"{v:.3f}" for v in entry["nrmse"]
        )
        print(f"{entry['kind']} NRMSE per channel ({Path(entry['log']).name}): {values}")
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    written = write_outputs(result, out, force=args.force, plot=not args.no_plots)
    print(
        f"{result.message}; {result.iterations} iterations, {time.perf_counter() - start:.1f} s; "
        f"wrote {len(written)} files to {out}",
        file=sys.stderr,
    )
    return 0
