"""`jaxsoft montecarlo CONFIG.toml`: a Monte-Carlo run from a run file, with progress,
a summary, statistics and plots."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from jaxsoft.commands._common import common_arguments
from jaxsoft.mc.config import SCHEMA
from jaxsoft.outputs import check_output_folder

OUTPUTS = ("summary.json", "statistics.npz", "envelopes.png", "tip_path.png", "final_histograms.png")


def register(subparsers):
    parser = subparsers.add_parser(
        "montecarlo",
        help="many rollouts under sampled parameters, states and inputs",
        description="Monte-Carlo rollouts from a run file (see examples/montecarlo_*.toml); writes "
        "summary.json, statistics.npz and PNG plots to the output folder, with checkpoints for --resume.",
    )
    parser.add_argument("config", help="run file (TOML)")
    parser.add_argument("--samples", type=int, help="number of rollouts (overrides [run] n_samples)")
    parser.add_argument(
        "--out", help="output folder (default: <config stem>_montecarlo next to the run file)"
    )
    parser.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    parser.add_argument("--force", action="store_true", help="replace a previous run in --out")
    parser.add_argument("--distributed", action="store_true", help="call jax.distributed.initialize() first "
                        "(cluster auto-detection, or --coordinator/--num-processes/--process-id)")  # fmt: skip
    parser.add_argument("--coordinator", help="host:port of process 0, with --distributed")
    parser.add_argument("--num-processes", type=int)
    parser.add_argument("--process-id", type=int)
    common_arguments(parser, SCHEMA)
    parser.set_defaults(run=run, interrupted=interrupted)


def output_folder(args):
    """`--out`, or `<config stem>_montecarlo` next to the run file."""
    path = Path(args.config)
    return Path(args.out) if args.out else path.parent / f"{path.stem}_montecarlo"


def interrupted(args):
    """What an interrupt leaves: the finished chunks' checkpoint in the output folder."""
    out = output_folder(args)
    if not any(out.glob("state_p*of*.npz")):
        return f"no chunk finished, nothing kept in {out}: rerun the same command"
    return (
        f"the finished chunks are kept in {out} (state_p*.npz checkpoints); continue with "
        f"`jaxsoft montecarlo {args.config} --out {out} --resume`"
    )


class ProgressBar:
    """One self-overwriting line on stderr: chunks done, rollouts/s, ETA."""

    def __init__(self, stream=None, width=30):
        self.stream, self.width = stream or sys.stderr, width

    def __call__(self, info):
        filled = int(self.width * info.chunks_done / max(info.n_chunks, 1))
        eta = f"{info.eta_s:6.0f} s" if info.eta_s == info.eta_s else "     ?"
        self.stream.write(
            f"\r[{'#' * filled}{'.' * (self.width - filled)}] {info.chunks_done}/{info.n_chunks} chunks, "
            f"{info.samples_done}/{info.n_samples} rollouts, {info.rollouts_per_s:9.1f} rollouts/s, ETA {eta}"
        )
        if info.chunks_done == info.n_chunks:
            self.stream.write("\n")
        self.stream.flush()


def run(args) -> int:
    import jax

    from jaxsoft.xla_flags import use_one_cpu_device_per_core

    if not args.distributed:  # under jax.distributed each process keeps its own devices
        use_one_cpu_device_per_core()
    if args.distributed:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(
            args.coordinator, num_processes=args.num_processes, process_id=args.process_id
        )

    from jaxsoft.io import write_json
    from jaxsoft.mc import config, montecarlo
    from jaxsoft.mc.plots import write_plots
    from jaxsoft.mc.storage import save_npz

    path = Path(args.config)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such run file")
    if args.resume and args.force:
        raise ValueError("--resume and --force exclude each other")
    model, base, kwargs, plots = config.load(path)
    if args.samples is not None:
        kwargs["n_samples"] = SCHEMA.keys["run"].keys["n_samples"].check(args.samples, "--samples", {})
    out = output_folder(args)
    try:
        check_output_folder(out, OUTPUTS, force=args.force or args.resume)
    except FileExistsError as error:
        raise FileExistsError(f"{error}; or --resume to continue") from None
    describe = {"config": path.read_text(), "samples": args.samples}
    if jax.process_index() == 0:
        args.progress(
            f"montecarlo: {kwargs['n_samples']} rollouts of {kwargs['t1']:g} s on {len(jax.local_devices())} "
            "device(s) (compiling first)"
        )
    start = time.perf_counter()
    result = montecarlo(
        model,
        base,
        out=out,
        resume=args.resume,
        overwrite=args.force,
        progress=ProgressBar() if jax.process_index() == 0 and not args.quiet else None,
        describe=describe,
        **kwargs,
    )
    if jax.process_index() != 0:
        return 0
    summary = result.summary() | {"config": str(path), "wall_s": time.perf_counter() - start}
    write_json(out / "summary.json", summary, force=True)
    save_npz(out / "statistics.npz", result.arrays())
    figures = write_plots(result, out, plots.get("histograms"), force=True)
    failed = sum(result.failures.values())
    print(
        f"{result.n_ok}/{result.n_samples} rollouts ok"
        + (f", {failed} failed: {result.failures}" if failed else "")
    )
    print(f"wrote {out / 'summary.json'}, {out / 'statistics.npz'}, " + ", ".join(str(f) for f in figures))
    return 0
