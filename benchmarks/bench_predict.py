"""What an open-loop prediction costs on the bundled Cosserat log: the open loop in pieces
of one compiled program (`output_error.open_loop`, what `fit` and `jaxsoft predict` run)
against the same rollout compiled for the whole log (`simulated_joints` under jit), and the
fit of the prediction's initial state (`predict.fit_state`, `--initial fit`).

The log `data/cosserat_rod_chirp.csv` (3 sections, 2001 samples) at the equation-error
estimate of the bundled job, with the sub-steps its first pass takes. Each case is run on
the whole log, its last 600 samples (the job's hold-out) and its first 300 samples, so the
table also shows how many programs each compiles for the three lengths. Compile excluded
from the times (a warm-up call each); cases timed in turn, `--repeats` times, medians
compared. Prints a table and writes benchmarks/results/predict.json.

    python benchmarks/bench_predict.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import _record
import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

from jaxsoft.identify import output_error, predict
from jaxsoft.identify.fit import starting_point
from jaxsoft.identify.problem import make_problem, noise_levels
from jaxsoft.io import load_log
from jaxsoft.models import PCC

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed calls of each, in turn")
    parser.add_argument("--out", default=str(ROOT / "benchmarks/results/predict.json"))
    args = parser.parse_args(argv)
    log = load_log(ROOT / "data/cosserat_rod_chirp.csv")
    model = PCC(3)
    problem = make_problem([log], model=model, free=("kb", "ke", "rest_length", "damping"), n_sub=1)
    params = starting_point(problem, [log], None, 0.05)[0].params
    n_sub, _ = output_error.substeps(model, params, [log])
    cuts = {"whole (2001)": slice(None), "last 600": slice(-600, None), "first 300": slice(0, 300)}
    logs = {
        name: dataclasses.replace(
            log,
            t=log.t[cut] - log.t[cut][0],
            q=log.q[cut],
            tau=log.tau[cut],
            qd=None if log.qd is None else log.qd[cut],
        )
        for name, cut in cuts.items()
    }
    sigma = noise_levels([log], None, 0.05)[0]
    one_piece = jax.jit(output_error.simulated_joints, static_argnums=(0, 6))

    def in_pieces(piece):
        y0, tau, dt, k = output_error.open_loop_arguments(piece, n_sub)
        return lambda: output_error.open_loop(model, params, y0, tau, dt, k)[0]

    def whole(piece):
        y0, tau, dt, k = output_error.open_loop_arguments(piece, n_sub)
        return lambda: np.asarray(one_piece(model, params, y0, tau, dt, k, False)[0])

    def start(piece):
        arguments = predict.fit_state_arguments(piece, sigma, n_sub)
        return lambda: np.asarray(predict.fit_state(model, params, *arguments))

    cases = {"open_loop (pieces)": in_pieces, "one program per length": whole, "fit_state": start}
    programs = {"open_loop (pieces)": output_error.open_loop_chunk, "one program per length": one_piece,
                "fit_state": predict.fit_state}  # fmt: skip
    calls, compiled = {}, {}
    for case, make in cases.items():
        before = programs[case]._cache_size()
        for name, piece in logs.items():
            calls[case, name] = make(piece)
            calls[case, name]()  # compile
        compiled[case] = programs[case]._cache_size() - before
    times = _record.in_turn(calls, args.repeats)
    rows = [
        {"case": case, "log": name, "median_s": float(np.median(t)), "min_s": float(np.min(t)),
         "programs_for_3_lengths": compiled[case]}
        for (case, name), t in times.items()
    ]  # fmt: skip
    reference = {row["log"]: row["median_s"] for row in rows if row["case"] == "one program per length"}
    print(
        f"open-loop prediction of the bundled Cosserat log: {n_sub} RK4 sub-steps, pieces of "
        f"{output_error.OPEN_LOOP_CHUNK} samples, jax {jax.__version__}"
    )
    print(f"{'case':24s} {'log':14s} {'median s':>9s} {'min s':>8s} {'/ one':>6s} {'programs':>9s}")
    for row in rows:
        if row["case"] != "fit_state":  # the open loops' ratio to one program per length
            row["ratio_to_one_program"] = row["median_s"] / reference[row["log"]]
        ratio = f"{row['ratio_to_one_program']:6.2f}" if "ratio_to_one_program" in row else f"{'':6s}"
        print(
            f"{row['case']:24s} {row['log']:14s} {row['median_s']:9.3f} {row['min_s']:8.3f} "
            f"{ratio} {row['programs_for_3_lengths']:9d}"
        )
    record = _record.header("predict", jax) | {
        "setup": {"log": "data/cosserat_rod_chirp.csv", "n_sub": n_sub, "repeats": args.repeats,
                  "chunk": output_error.OPEN_LOOP_CHUNK},
        "results": rows,
    }  # fmt: skip
    _record.write(args.out, record)


if __name__ == "__main__":
    main()
