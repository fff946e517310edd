"""`jaxsoft kinematics LOG --out DIR`: joint vectors per frame from a marker log."""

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
        "kinematics",
        help="invert markers or a pose to joint vectors per frame",
        description="Gauss-Newton on the backbone per frame (warm-started from the previous frame) for an "
        "experiment log with marker / pose columns (see jaxsoft.experiment). Writes joints.csv (t, d1..dN, "
        "kappa1..kappaN, cond; NaN joints where a frame is not determined) and kinematics.json "
        "(reprojection RMSE per marker, frames not determined).",
    )
    parser.add_argument("log", metavar="LOG", help="experiment log (CSV or NPZ with a sidecar)")
    sidecar_argument(parser)
    output_arguments(parser, "<log stem>_kinematics")
    quiet_argument(parser)
    parser.set_defaults(run=run, interrupted=nothing_written)


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from jaxsoft.experiment import invert_experiment, load_experiment
    from jaxsoft.inversion import MAX_CONDITION, MAX_MISFIT
    from jaxsoft.io import column_names, write_atomic, write_json

    log = load_experiment(args.log, sidecars_for([args.log], args.sidecar)[0])
    out = Path(args.out) if args.out else Path(f"{Path(args.log).stem}_kinematics")
    targets = [out / "joints.csv", out / "kinematics.json"]
    for target in targets:
        if target.exists() and not args.force:
            raise FileExistsError(f"{target} exists (use --force to overwrite)")
    result, rmse = invert_experiment(log)
    q, cond = result.determined_q(), np.asarray(result.cond)
    undetermined = np.flatnonzero(~result.determined())
    n = log.n_sections
    header = column_names(n)[: 2 * n + 1] + ["cond"]
    table = np.concatenate([log.t[:, None], q, cond[:, None]], axis=1)
    lines = [",".join(header)] + [",".join(repr(float(x)) for x in row) for row in table]
    write_atomic(targets[0], "\n".join(lines) + "\n", force=args.force)
    summary = {
        "log": str(args.log),
        "frames": int(q.shape[0]),
        "reprojection_rmse": rmse,
        "units": {"marker": "m", "theta": "rad"},
        "undetermined_frames": undetermined.tolist(),
        "max_condition": MAX_CONDITION,
        "max_misfit": MAX_MISFIT,
    }
    write_json(targets[1], summary, force=args.force)
    print("reprojection RMSE: " + ", ".join(f"{k} {v * 1e3:.3g} mm" if not k.endswith("theta") else
                                            f"{k} {v:.3g} rad" for k, v in rmse.items()))  # fmt: skip
    if undetermined.size:
        print(f"{undetermined.size} frame(s) not determined (too many markers occluded, or no solution near the markers), first: "
              f"{undetermined[:5].tolist()}", file=sys.stderr)  # fmt: skip
    print(f"wrote {len(targets)} files to {out}", file=sys.stderr)
    return 0
