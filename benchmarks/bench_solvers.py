"""Levenberg-Marquardt against optax (L-BFGS, Adam) on the bundled synthetic job's log
(`data/synthetic_pcc.csv`, 3 sections, 10 s at 100 Hz): iterations, wall time (compile
included) and the largest relative error of the free parameters against the truth.

    python benchmarks/bench_solvers.py [--free kb,ke] [--max-iter 200] [--free-states]

Prints a table and writes benchmarks/results/solvers.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

from jaxsoft import Params
from jaxsoft.identify import fit

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--free", default="kb,ke", help="fitted fields (the others fixed at the truth)")
    parser.add_argument("--max-iter", type=int, default=200, help="optax steps (LM: at most 40)")
    parser.add_argument("--free-states", action="store_true", help="also fit the segment states")
    parser.add_argument("--solvers", default="lm,lbfgs,adam")
    args = parser.parse_args(argv)
    truth = json.loads((ROOT / "data/synthetic_pcc_true_params.json").read_text())
    true = Params(**{k: truth[k] for k in ("mass", "kb", "ke", "rest_length", "damping", "gravity")})
    free = tuple(args.free.split(","))
    start = true.replace(**{name: 1.5 * np.asarray(getattr(true, name)) for name in free})
    rows = []
    out = {
        "command": "python benchmarks/bench_solvers.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": platform.platform(), "cpus": os.cpu_count(), "jax": jax.__version__,
        "date": time.strftime("%Y-%m-%d %H:%M"), "load_average": os.getloadavg(),
        "free": free, "free_states": args.free_states, "rows": rows,
    }  # fmt: skip
    path = ROOT / "benchmarks/results/solvers.json"
    for name in args.solvers.split(","):
        solver = {"solver": "lm"} if name == "lm" else {"solver": "optax", "optimizer": name}
        begin = time.perf_counter()
        result = fit(
            [ROOT / "data/synthetic_pcc.csv"], free=free, fixed=true, init=start, open_loop=False,
            free_states=args.free_states, max_iter=40 if name == "lm" else args.max_iter, **solver,
        )  # fmt: skip
        seconds = time.perf_counter() - begin
        error = max(
            float(np.max(np.abs(np.asarray(getattr(result.params, f)) / np.asarray(getattr(true, f)) - 1)))
            for f in free
        )
        inside = all(
            bool(np.all((result.ci95_low[f] <= np.asarray(getattr(true, f))) & (np.asarray(getattr(true, f)) <= result.ci95_high[f])))
            for f in free
        )  # fmt: skip
        rows.append({"solver": name, "iterations": result.iterations, "seconds": seconds,
                     "max_relative_error": error, "truth_in_ci95": inside, "cost": float(result.history[-1]),
                     "converged": bool(result.converged)})  # fmt: skip
        print(f"{name:<8}{result.iterations:>6} it {seconds:8.1f} s  max rel. error {error:9.2e}  "
              f"truth in 95 % CI: {inside}  cost {result.history[-1]:.6g}", flush=True)  # fmt: skip
        path.write_text(json.dumps(out | {"load_average_end": os.getloadavg()}, indent=2))  # after each row
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
