"""What a Levenberg-Marquardt trial costs on the bundled Cosserat job: the screening cost
(`gauss_newton.data_cost`, forward rollouts only) against the Gauss-Newton blocks
(`gauss_newton.normal_equations`, forward differences) that a trial needs when it is kept.

The job's problem (`identify/cosserat_rod_chirp.toml`: free kb, ke, rest lengths, damping;
0.5 s segments, free states, 30 % hold-out) at its equation-error start, with the sub-steps
the fit's first pass takes; the segments spread over one CPU device per core, as
`jaxsoft identify` runs. Compile excluded (one warm-up call each); the two are timed in
turn, `--repeats` times, and the medians compared. Prints a table and writes
benchmarks/results/trial_cost.json.

    python benchmarks/bench_trial_cost.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from jaxsoft.xla_flags import use_one_cpu_device_per_core

use_one_cpu_device_per_core()

import _record
import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

from jaxsoft.identify import gauss_newton, output_error
from jaxsoft.identify.fit import starting_point
from jaxsoft.identify.problem import make_problem
from jaxsoft.identify.segments import spread_over_devices
from jaxsoft.io import load_log
from jaxsoft.models import PCC

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="timed calls of each, in turn")
    parser.add_argument("--out", default=str(ROOT / "benchmarks/results/trial_cost.json"))
    args = parser.parse_args(argv)
    log = load_log(ROOT / "data/cosserat_rod_chirp.csv")
    problem = make_problem(
        [log], model=PCC(3), free=("kb", "ke", "rest_length", "damping"), segment_s=0.5, free_states=True,
        holdout=0.3, bounds={"kb": (1e-3, 1e3), "ke": (10.0, 1e8), "damping": (1e-6, 1e4)}, n_sub=1,
    )  # fmt: skip
    start, _ = starting_point(problem, [log], None, 0.05)
    n_sub, _ = output_error.substeps(problem.model, start.params, [log])
    problem = problem.with_substeps(n_sub)
    spread, place = spread_over_devices(problem.segments)
    spread = dataclasses.replace(problem, segments=spread)
    theta, states = problem.free.pack(start.params), np.asarray(problem.segments.y0)
    blocks = gauss_newton.evaluator(problem, spread, place, "fd")
    cost = gauss_newton.cost_evaluator(problem, spread, place)
    calls = {
        "data_cost (screening)": lambda: cost(theta, states),
        "normal_equations (fd blocks)": lambda: float(blocks(theta, states).cost),
    }
    times = _record.in_turn(calls, args.repeats)
    rows = [
        {"case": name, "median_s": float(np.median(t)), "min_s": float(np.min(t))}
        for name, t in times.items()
    ]
    columns = problem.free.size + 4 * problem.model.n_sections + 1
    print(
        f"one LM trial on the bundled Cosserat job: {problem.segments.count} segments, {n_sub} RK4 sub-steps, "
        f"{columns} rollouts per segment for the blocks, {len(jax.devices())} device(s), jax {jax.__version__}"
    )
    print(f"{'case':32s} {'median s':>9s} {'min s':>8s} {'ratio':>6s}")
    for row in rows:
        print(
            f"{row['case']:32s} {row['median_s']:9.3f} {row['min_s']:8.3f} {row['median_s'] / rows[1]['median_s']:6.2f}"
        )
    record = _record.header("trial_cost", jax) | {
        "setup": {"log": "data/cosserat_rod_chirp.csv", "job": "identify/cosserat_rod_chirp.toml",
                  "n_sub": n_sub, "segments": problem.segments.count, "repeats": args.repeats},
        "results": rows,
        "ratio_median": rows[0]["median_s"] / rows[1]["median_s"],
    }  # fmt: skip
    _record.write(args.out, record)


if __name__ == "__main__":
    main()
