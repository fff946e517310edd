"""`jaxsoft montecarlo CONFIG.toml`: a Monte-Carlo run from a run file, with progress,
a summary, statistics and plots.

Exit status: 0 when every rollout succeeded (or with `--allow-failures`), 1 when some
failed (the outputs are written all the same, over the successful rollouts; the first
failures, their causes and a step hint go to stderr), 2 for bad input."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from jaxsoft.commands._common import common_arguments
from jaxsoft.interrupts import stop_if_signalled
from jaxsoft.mc.config import SCHEMA
from jaxsoft.outputs import check_output_folder

OUTPUTS = ("summary.json", "statistics.npz", "envelopes.png", "tip_path.png", "final_histograms.png")


def register(subparsers):
    parser = subparsers.add_parser(
        "montecarlo",
        help="many rollouts under sampled parameters, states and inputs",
        description="Monte-Carlo rollouts from a run file (see examples/montecarlo_*.toml); writes "
        "summary.json (strict JSON: a statistic without a value, e.g. when every rollout failed, is null), "
        "statistics.npz and PNG plots to the output folder, with a checkpoint (state_p*of*.npz) for --resume. "
        "Exits 1 if any rollout failed, unless --allow-failures.",
    )
    parser.add_argument("config", help="run file (TOML)")
    parser.add_argument("--samples", type=int, help="number of rollouts (overrides [run] n_samples)")
    parser.add_argument(
        "--out", help="output folder (default: <config stem>_montecarlo next to the run file)"
    )
    parser.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    parser.add_argument("--force", action="store_true", help="replace a previous run in --out")
    parser.add_argument(
        "--allow-failures",
        action="store_true",
        help="exit 0 even if some rollouts failed (diverged or collapsed)",
    )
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


def chunk_reports(talk):
    """The run's progress callback: a `ProgressBar` when `talk`, else (`--quiet`, or not
    process 0) only `stop_if_signalled`, so a quiet run also stops at its next report on
    a signal that Python swallowed."""
    return ProgressBar() if talk else lambda _info: stop_if_signalled()


class ProgressBar:
    """One self-overwriting line on stderr: chunks and rollouts done, rollouts/s, ETA and
    elapsed time (updated at least every 2 s, also while a compiled call runs)."""

    def __init__(self, stream=None, width=30):
        self.stream, self.width, self.length = stream or sys.stderr, width, 0

    def __call__(self, info):
        stop_if_signalled()
        filled = int(self.width * info.samples_done / max(info.n_samples, 1))
        rate = f"{info.rollouts_per_s:9.1f}" if math.isfinite(info.rollouts_per_s) else "        ?"
        eta = f"{info.eta_s:6.0f} s" if math.isfinite(info.eta_s) else "     ?"
        line = (
            f"[{'#' * filled}{'.' * (self.width - filled)}] {info.chunks_done}/{info.n_chunks} chunks, "
            f"{info.samples_done}/{info.n_samples} rollouts, {rate} rollouts/s, ETA {eta}, {info.elapsed_s:.0f} s"
        )
        self.stream.write("\r" + line.ljust(self.length))
        self.length = len(line)
        if info.chunks_done == info.n_chunks:
            self.stream.write("\n")
        self.stream.flush()


def failure_report(result, hint):
    """Lines for stderr about `result`'s failed rollouts (its first failures, up to 3), with
    the step `hint` (see `hints.dt_hint`)."""
    counts = ", ".join(f"{count} {cause}" for cause, count in result.failures.items() if count)
    lines = [f"montecarlo: {result.n_failed}/{result.n_samples} rollouts failed ({counts}); first failures:"]
    lines += [f"  {failure.message()}" for failure in result.first_failures[:3]]
    if hint:
        lines.append(f"  {hint.removeprefix('; ')}")
    lines.append(
        f"  statistics are over the {result.n_ok} successful rollouts; summary.json lists the first "
        f"{len(result.first_failures)} failures (use --allow-failures to exit 0)"
    )
    return lines


def _nominal_hint(model, base, kwargs, result):
    import numpy as np

    from jaxsoft.commands.hints import dt_hint

    n = model.n_sections
    q0 = kwargs.get("q0")
    q0 = np.concatenate([np.asarray(base.rest_length), np.zeros(n)]) if q0 is None else np.asarray(q0)
    nonfinite = result.failures.get("nonfinite", 0) > 0
    return dt_hint(
        model,
        base,
        q0.astype(np.asarray(base.kb).dtype),
        kwargs["dt"],
        nonfinite,
        "at the nominal params and q0",
    )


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
    talk = jax.process_index() == 0 and not args.quiet
    state = out / f"state_p{jax.process_index()}of{jax.process_count()}.npz"
    if jax.process_index() == 0:
        args.progress(
            f"montecarlo: {kwargs['n_samples']} rollouts of {kwargs['t1']:g} s on {len(jax.local_devices())} "
            "device(s) (compiling first)"
        )
        args.progress(
            f"montecarlo: checkpoint {state} (the statistics of the finished chunks, rewritten after each): "
            "if the run stops, the same command with --resume continues it"
        )
    start = time.perf_counter()
    result = montecarlo(
        model,
        base,
        out=out,
        resume=args.resume,
        overwrite=args.force,
        progress=chunk_reports(talk),
        describe=describe,
        **kwargs,
    )
    if jax.process_index() != 0:
        return 0 if args.allow_failures or not result.n_failed else 1
    summary = result.summary() | {"config": str(path), "wall_s": time.perf_counter() - start}
    write_json(out / "summary.json", summary, force=True)
    save_npz(out / "statistics.npz", result.arrays())
    figures = write_plots(result, out, plots.get("histograms"), force=True)
    print(
        f"{result.n_ok}/{result.n_samples} rollouts ok"
        + (f", {result.n_failed} failed" if result.n_failed else "")
    )
    print(f"wrote {out / 'summary.json'}, {out / 'statistics.npz'}, " + ", ".join(str(f) for f in figures))
    print(f"kept {state}: this run's checkpoint (--resume reuses it, --force replaces the run)")
    if not result.n_failed:
        return 0
    print("\n".join(failure_report(result, _nominal_hint(model, base, kwargs, result))), file=sys.stderr)
    return 0 if args.allow_failures else 1
