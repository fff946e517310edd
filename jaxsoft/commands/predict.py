"""`jaxsoft predict --params params.json LOG... --out DIR`: open-loop prediction of logs
from fitted parameters, with metrics per channel and plots."""

from __future__ import annotations

import sys
from pathlib import Path

from jaxsoft.commands._common import (
    nothing_written,
    output_arguments,
    quiet_argument,
    sidecar_argument,
    sidecars_for,
)


def register(subparsers):
    parser = subparsers.add_parser(
        "predict",
        help="predict logs open loop from a fitted params.json",
        description="Simulate each log open loop through its inputs with the parameters of a fit "
        "(params.json from `jaxsoft identify`) and compare with what it measured: joints, or for an "
        "experiment log (markers or a pose, raw inputs) the observations, driven through the fit's "
        "channels and calibration when params.json holds them. RMSE (SI units), RMSE / noise and NRMSE "
        "per channel. Writes predictions.json and prediction_<i>.png.",
    )
    parser.add_argument(
        "logs",
        nargs="+",
        metavar="LOG",
        help="log files (CSV or NPZ with a sidecar): joint-space or experiment",
    )
    parser.add_argument("--params", required=True, help="parameter file (params.json of a fit)")
    sidecar_argument(parser)
    parser.add_argument(
        "--initial",
        choices=("fit", "log", "rest"),
        default="fit",
        help="initial state: fitted to the first 0.2 s (default), smoothed log at the first sample, "
        "or the first measured q at rest (for an experiment log: the inverted markers)",
    )
    output_arguments(parser, "<first log stem>_predict")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    quiet_argument(parser)
    parser.set_defaults(run=run, interrupted=nothing_written)


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxsoft.commands.identify_experiment import is_experiment
    from jaxsoft.identify.report import load_params, write_predictions

    model, params = load_params(args.params)
    sidecars = sidecars_for(args.logs, args.sidecar)
    experiment = [is_experiment(path, sidecar) for path, sidecar in zip(args.logs, sidecars)]
    out = Path(args.out) if args.out else Path(f"{Path(args.logs[0]).stem}_predict")
    if (out / "predictions.json").exists() and not args.force:
        raise FileExistsError(f"{out}/predictions.json exists (use --force to overwrite)")
    predictions = [None] * len(args.logs)
    joint = [i for i, flag in enumerate(experiment) if not flag]
    for i, prediction in zip(joint, _predict_joint_logs(args, model, params, joint, sidecars)):
        predictions[i] = prediction
    for i in (i for i, flag in enumerate(experiment) if flag):
        predictions[i] = _predict_experiment(args, model, params, args.logs[i], sidecars[i])
    for p in predictions:
        entry = p.entry
        if not entry["ok"]:
            print(f"{Path(entry['log']).name}: {entry['failure']}")
            continue
        nrmse = " ".join("below-noise" if v is None else f"{v:.3f}" for v in entry["nrmse"])
        names = f" ({' '.join(entry['coordinates'])})" if "coordinates" in entry else ""
        print(
            f"{Path(entry['log']).name}: NRMSE{names} {nrmse}; RMSE/noise "
            + " ".join(f"{v:.2g}" for v in entry["rmse_over_noise"])
        )
    written = write_predictions(predictions, out, force=args.force, plot=not args.no_plots)
    print(f"wrote {len(written)} files to {out}", file=sys.stderr)
    return 0 if all(p.entry["ok"] for p in predictions) else 1


def _predict_joint_logs(args, model, params, which, sidecars):
    """The `Prediction`s of the joint-space logs `args.logs[i]` for `i` in `which`."""
    from jaxsoft.identify.predict import predict
    from jaxsoft.io import load_logs

    if not which:
        return []
    paths = [args.logs[i] for i in which]
    logs = load_logs(paths, sidecars=[sidecars[i] for i in which])
    if logs[0].n_sections != model.n_sections:
        raise ValueError(
            f"{args.params} is for {model.n_sections} sections, {paths[0]} has {logs[0].n_sections}"
        )
    return predict(params, logs, model=model, initial=args.initial)


def _predict_experiment(args, model, params, path, sidecar):
    """The `Prediction` of the experiment log at `path`, with the rig (channels and
    calibration) of the fit that wrote `args.params` where it holds them."""
    from jaxsoft.experiment import load_experiment
    from jaxsoft.identify.experiment_predict import predict_experiment, rig_of

    log = load_experiment(path, sidecar)
    if log.n_sections != model.n_sections:
        raise ValueError(
            f"{args.params} is for {model.n_sections} sections, {path} has {log.n_sections} (its sidecar "
            f"{log.meta.get('_sidecar', '')}: give --sidecar for another section count)"
        )
    channels, calibration = rig_of(args.params)
    return predict_experiment(
        params, log, model=model, channels=channels, calibration=calibration, initial=args.initial
    )
