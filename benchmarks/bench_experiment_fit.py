"""Wall time of the observation-space fit on the bundled tendon experiment (issue 12's
"fit <= 30 s for a 10 s log"), as `jaxsoft identify --config identify/tendon_arm.toml`
runs it: kinematic inversion, equation-error start, multiple-shooting Levenberg-Marquardt.

    python benchmarks/bench_experiment_fit.py [--devices 1|2] [--cold] [--out F]

Each run is a fresh process (so compile time counts); `--cold` points JAX's compile
cache at an empty folder. Prints the stages' times and writes a JSON record.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def one_fit(devices):
    """Run in the child process: the fit, timed; prints one JSON line."""
    from jaxsoft.xla_flags import use_one_cpu_device_per_core

    if devices > 1:
        use_one_cpu_device_per_core()
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxsoft.cli import use_compilation_cache
    from jaxsoft.commands.identify import load_job
    from jaxsoft.identify.observation_fit import fit_experiment

    use_compilation_cache()
    begin = time.perf_counter()
    job = load_job(str(ROOT / "identify" / "tendon_arm.toml"))
    first = []
    fit = fit_experiment(
        job["logs"][0], start=job["init"], free=tuple(job["free"]), channels=job["channels"], **job["fit"],
        callback=lambda i, *_: first.append(time.perf_counter() - begin) if i == 1 else None,
    )  # fmt: skip
    total = time.perf_counter() - begin
    truth = json.loads((ROOT / "data" / "tendon_arm_true_params.json").read_text())
    truth["lag"] = truth.pop("lag_s")
    inside = {}
    for name, value in truth.items():
        if name in fit.values:
            low, high = fit.interval95(name)
            inside[name] = [bool(lo <= v <= hi) for v, lo, hi in zip(value, low, high)]
    print(json.dumps({
        "devices": len(jax.devices()), "wall_s": total, "to_first_iteration_s": first[0] if first else None,
        "solver_s": fit.seconds, "iterations": fit.iterations, "converged": fit.converged,
        "chi2_dof": fit.chi2_dof, "n_sub": fit.n_sub, "truth_inside_95": inside,
    }))  # fmt: skip


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", type=int, default=2, help="CPU devices (2: as jaxsoft identify runs)")
    parser.add_argument("--cold", action="store_true", help="an empty compile cache")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "experiment_fit.json"))
    args = parser.parse_args()
    if args.child:
        return one_fit(args.devices)
    from _record import header, write

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as cache:
        if args.cold:
            env["JAXSOFT_CACHE_DIR"] = cache
        begin = time.perf_counter()
        done = subprocess.run([sys.executable, __file__, "--child", "--devices", str(args.devices)], env=env,
                              capture_output=True, text=True, check=True)  # fmt: skip
        process_s = time.perf_counter() - begin
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result |= {"process_s": process_s, "cold_cache": args.cold}
    print(json.dumps(result, indent=2))
    write(args.out, header("experiment_fit") | {"result": result})


if __name__ == "__main__":
    main()
