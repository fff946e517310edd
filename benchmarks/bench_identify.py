"""Benchmark `jaxsoft identify`: a 10 s, 1 kHz log of the 3-section synthetic arm with 9 free
parameters (kb, ke, rest_length), wall time including compilation (target <= 20 s on
2 CPU cores), plus the equation-error initializer, each Jacobian method alone, and the
forward-difference Jacobian program (compile, one evaluation) on one CPU device and on
one device per core.

    python benchmarks/bench_identify.py [--solvers fd,jvp]

Prints a table and writes benchmarks/results/identify.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "data"))

from make_synthetic import TRUE, make

from jaxsoft.identify import fit
from jaxsoft.identify.equation_error import initialize
from jaxsoft.identify.parameterization import FreeSet
from jaxsoft.io import load_log, write_log
from jaxsoft.models import PCC

FREE = ("kb", "ke", "rest_length")


def jacobian_program(per_core):
    """Compile time and median evaluation time of the forward-difference Jacobian program
    (`normal_equations`, 19 segments of 500 steps), on one CPU device or, with `per_core`,
    on one device per core as `jaxsoft identify` runs it. Called in a fresh process."""
    from jaxsoft.identify import gauss_newton
    from jaxsoft.identify.problem import Problem
    from jaxsoft.identify.segments import make_segments, spread_over_devices

    t, q, tau, sigma, _ = make(seed=0, duration=10.0, save_every=1)
    log = type("Log", (), {"t": t, "q": q, "tau": tau, "dt": t[1] - t[0]})()
    seg = make_segments([log], 501, [sigma])
    spread, _ = spread_over_devices(seg)
    free = FreeSet(FREE, 3)
    nan, inf = np.full(free.size, np.nan), np.full(free.size, np.inf)
    problem = Problem(spread, TRUE, nan, nan, -inf, inf, model=PCC(3), free=free)
    theta = jax.numpy.log(jax.numpy.concatenate([TRUE.kb, TRUE.ke, TRUE.rest_length]))
    args = (problem, "fd", theta, spread.y0, np.int32(1))
    start = time.perf_counter()
    compiled = gauss_newton.normal_equations.lower(*args).compile()
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(4):
        start = time.perf_counter()
        jax.block_until_ready(compiled(problem, theta, spread.y0, np.int32(1)))
        times.append(time.perf_counter() - start)
    return {"devices": len(jax.devices()), "compile_s": compile_s, "evaluation_s": float(np.median(times[1:]))}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solvers", default="fd,jvp", help="Jacobian methods timed in-process")
    parser.add_argument("--jacobian-child", choices=("one", "per_core"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.jacobian_child:
        print(json.dumps(jacobian_program(args.jacobian_child == "per_core")))
        return
    results = {
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "jax": jax.__version__,
        "date": time.strftime("%Y-%m-%d"),
        "command": "python benchmarks/bench_identify.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "dtype": "float64",
        "log": "10 s at 1 kHz, 3 sections, 1 % noise",
        "free": list(FREE),
        "n_free": 9,
        "target_s": 20.0,
    }
    with tempfile.TemporaryDirectory() as tmp:
        t, q, tau, sigma, _ = make(seed=0, duration=10.0, save_every=1)
        path = Path(tmp) / "bench_1khz.csv"
        meta = {
            "section_mass_kg": np.asarray(TRUE.mass).tolist(),
            "gravity_m_s2": 9.81,
            "noise_std": sigma.tolist(),
        }
        write_log(path, t, q, tau, metadata=meta)
        fixed = {"damping": np.asarray(TRUE.damping).tolist()}
        job = Path(tmp) / "job.toml"
        job.write_text(f"free = {json.dumps(list(FREE))}\n[fixed]\ndamping = {fixed['damping']}\n")
        # Twice, with a fresh persistent compilation cache: cold (compiles everything),
        # then warm (what a repeated `jaxsoft identify` costs).
        env = dict(os.environ, JAXSOFT_CACHE_DIR=str(Path(tmp) / "xla_cache"))
        for label in ("cli_wall_s", "cli_wall_warm_cache_s"):
            start = time.perf_counter()
            cli = subprocess.run(
                [sys.executable, "-m", "jaxsoft.cli", "identify", str(path), "--config", str(job),
                 "--out", str(Path(tmp) / label), "--no-plots"],
                capture_output=True, text=True, check=False, env=env,
            )  # fmt: skip
            results[label] = time.perf_counter() - start
            if cli.returncode != 0:
                raise SystemExit(f"jaxsoft identify failed:\n{cli.stderr}")
        cli_metrics = json.loads((Path(tmp) / "cli_wall_s" / "metrics.json").read_text())
        results["cli_iterations"] = cli_metrics["iterations"]
        results["cli_timings_s"] = cli_metrics["timings_s"]
        log = load_log(path)
        model = PCC(3)
        base = TRUE.replace(kb=1.0, ke=1000.0, rest_length=0.3)
        for label in ("initializer_first_s", "initializer_s"):  # first call compiles
            start = time.perf_counter()
            initialize(model, [log], FreeSet(FREE, 3), base)
            results[label] = time.perf_counter() - start
        results["jacobian_program"] = {}
        for layout in ("one", "per_core"):
            child_env = dict(os.environ)
            if layout == "per_core":  # as `jaxsoft identify` sets up
                child_env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={os.cpu_count()}"
            child = subprocess.run(
                [sys.executable, __file__, "--jacobian-child", layout],
                capture_output=True, text=True, check=False, env=child_env,
            )  # fmt: skip
            if child.returncode != 0:
                raise SystemExit(f"Jacobian program child failed:\n{child.stderr}")
            results["jacobian_program"][layout] = json.loads(child.stdout.strip().splitlines()[-1])
        results["solvers"] = {}
        for method in args.solvers.split(","):
            start = time.perf_counter()
            result = fit(log, model=model, free=FREE, fixed=TRUE, jacobian=method, open_loop=False)
            wall = time.perf_counter() - start
            error = {
                name: float(
                    np.max(
                        np.abs(np.asarray(getattr(result.params, name)) / np.asarray(getattr(TRUE, name)) - 1)
                    )
                )
                for name in FREE
            }
            results["solvers"][f"levenberg_marquardt_{method}"] = {
                "wall_s": wall,
                "iterations": result.iterations,
                "timings_s": result.timings,
                "max_rel_error": error,
            }
    print(f"{'what':<36}{'seconds':>10}")
    print(
        f"{'jaxsoft identify (CLI, incl. compile)':<36}{results['cli_wall_s']:10.1f}   target {results['target_s']:.0f}"
    )
    print(f"{'same, warm compilation cache':<36}{results['cli_wall_warm_cache_s']:10.1f}")
    print(f"{'equation error (first call)':<36}{results['initializer_first_s']:10.2f}")
    print(f"{'equation error (compiled)':<36}{results['initializer_s']:10.2f}")
    for layout, entry in results["jacobian_program"].items():
        print(
            f"{'Jacobian program, ' + str(entry['devices']) + ' device(s)':<36}{entry['evaluation_s']:10.2f}"
            f"   per evaluation; compile {entry['compile_s']:.1f} s"
        )
    for name, entry in results["solvers"].items():
        print(
            f"{name:<36}{entry['wall_s']:10.1f}   {entry['iterations']} iterations, max rel. error "
            f"{max(entry['max_rel_error'].values()):.1e}"
        )
    out = ROOT / "benchmarks" / "results" / "identify.json"
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
