"""Single-trajectory speed under XLA CPU options (issue 14): the 3-section PCC arm, float64 RK4.

Each option runs in its own worker process (XLA reads its flags once, when the backend
starts): `simulate` over `--steps` steps at dt = 1 ms with a sinusoidal input, saving every
10th step, compiled once per worker (compile time reported); then the workers are timed
interleaved, round by round, so that the machine's load hits all alike. Figures: median
RK4 steps/s and that of the fastest (least disturbed) round, their ratios to the default
configuration of the same run, CPU seconds per wall second, the compile time, and the largest
difference of the final state from the default's. `pinned`: the worker restricted to one core
(`sched_setaffinity`); `PJRT_NPROC`: the size of XLA's CPU thread pool.

    python benchmarks/bench_single.py                      # every option, 5 rounds
    python benchmarks/bench_single.py --options default,pinned --rounds 3
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

SMALL_LOOPS = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"
# name -> (XLA_FLAGS, environment, pinned to one core, simulate keyword arguments)
OPTIONS = {
    "default": ("", {}, False, {}),
    "pinned": ("", {}, True, {}),
    "no_concurrency_scheduler": ("--xla_cpu_enable_concurrency_optimized_scheduler=false", {}, False, {}),
    "no_eigen_threads": ("--xla_cpu_multi_thread_eigen=false", {}, False, {}),
    "sync_dispatch": ("", {"JAX_CPU_ENABLE_ASYNC_DISPATCH": "false"}, False, {}),
    "one_pool_thread": ("", {"PJRT_NPROC": "1"}, False, {}),
    "one_pool_thread_sync": ("", {"PJRT_NPROC": "1", "JAX_CPU_ENABLE_ASYNC_DISPATCH": "false"}, False, {}),
    "small_loop_kernels": (SMALL_LOOPS, {}, False, {}),
    "small_loop_kernels_pinned": (SMALL_LOOPS, {}, True, {}),
}

WORKER = r"""
import json, os, sys, time
if {pinned}:
    os.sched_setaffinity(0, {{min(os.sched_getaffinity(0))}})
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from jaxsoft import PCC, Params, simulate
from jaxsoft.control import sinusoid, stack

model, params = PCC(3), Params.soft_arm(3)
inputs = stack([None] * 3 + [sinusoid(0.05, p, 1.1 * i) for i, p in enumerate((2.0, 1.25, 0.77))])
q0 = jnp.asarray([0.35, 0.35, 0.40, 0.5, 1.0, 1.5])
steps = {steps}

def forward(q0):
    traj = simulate(model, params, q0, jnp.zeros(6), inputs, dt=1e-3, t1=steps * 1e-3, save_every=10, **{kwargs})
    return traj.q, traj.status.code

start = time.perf_counter()
compiled = jax.jit(forward).lower(q0).compile()
compile_s = time.perf_counter() - start
q, code = jax.block_until_ready(compiled(q0))
assert int(code) == 0
print(json.dumps({{"compile_s": compile_s, "q_end": [float(x) for x in q[-1]]}}), flush=True)
for line in sys.stdin:
    start, cpu = time.perf_counter(), time.process_time()
    jax.block_until_ready(compiled(q0))
    print(json.dumps({{"wall": time.perf_counter() - start, "cpu": time.process_time() - cpu}}), flush=True)
"""


def start_worker(name, steps):
    flags, env, pinned, kwargs = OPTIONS[name]
    environment = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXSOFT_XLA_FLAGS")}
    environment.update(env, JAX_PLATFORMS="cpu", XLA_FLAGS=flags)
    script = WORKER.format(pinned=pinned, steps=steps, kwargs=repr(kwargs))
    return subprocess.Popen(
        [sys.executable, "-c", script],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=environment,
    )


def ask(worker, line="\n"):
    if line:
        worker.stdin.write(line)
        worker.stdin.flush()
    reply = worker.stdout.readline()
    if not reply:
        sys.exit(f"a worker died (exit {worker.wait()})")
    return json.loads(reply)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--options", default=",".join(OPTIONS), help=f"comma-separated, of {', '.join(OPTIONS)}"
    )
    parser.add_argument("--steps", type=int, default=10_000, help="RK4 steps per rollout")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved timings per option (median)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "single.json"))
    args = parser.parse_args()
    names = args.options.split(",")
    unknown = sorted(set(names) - set(OPTIONS))
    if unknown:
        sys.exit(f"unknown options {unknown}; known: {', '.join(OPTIONS)}")
    if "default" not in names:
        names.insert(0, "default")
    workers, setup = {}, {}
    try:
        for name in names:  # one at a time: compile times not inflated by each other
            workers[name] = start_worker(name, args.steps)
            setup[name] = ask(workers[name], line=None)
            print(f"{name}: compiled in {setup[name]['compile_s']:.1f} s", flush=True)
        walls, cpus = {name: [] for name in names}, {name: [] for name in names}
        for _ in range(args.rounds):
            for name in names:
                reply = ask(workers[name])
                walls[name].append(reply["wall"])
                cpus[name].append(reply["cpu"])
    finally:
        for worker in workers.values():
            worker.stdin.close()
            worker.wait()
    rate = {name: args.steps / statistics.median(w) for name, w in walls.items()}
    best = {name: args.steps / min(w) for name, w in walls.items()}  # the least disturbed round
    cores = {name: statistics.median(cpus[name]) / statistics.median(walls[name]) for name in names}
    q_ref = setup["default"]["q_end"]
    difference = {name: max(abs(a - b) for a, b in zip(s["q_end"], q_ref)) for name, s in setup.items()}
    print(f"jaxsoft single trajectory: PCC(3) float64, {args.steps} RK4 steps at 1 ms, "
          f"{platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")  # fmt: skip
    print(
        f"{'option':28s} {'steps/s':>10s} {'/ default':>10s} {'compile s':>10s} {'max |dq| vs default':>20s}"
    )
    for name in names:
        print(f"{name:28s} {rate[name]:10.4g} {rate[name] / rate['default']:10.2f} "
              f"{setup[name]['compile_s']:10.1f} {difference[name]:20.3g}")  # fmt: skip
    record = {
        "benchmark": "single",
        "command": " ".join([Path(sys.executable).name] + sys.argv),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_1min": os.getloadavg()[0]},
        "options": {
            name: dict(zip(("xla_flags", "env", "pinned", "simulate_kwargs"), OPTIONS[name]))
            for name in names
        },
        "steps": args.steps,
        "steps_per_s": rate,
        "over_default": {name: rate[name] / rate["default"] for name in names},
        "best_round_steps_per_s": best,
        "cpu_per_wall": cores,
        "compile_s": {name: s["compile_s"] for name, s in setup.items()},
        "max_abs_q_difference_vs_default": difference,
        "walls_s": walls,
        "cpu_s": cpus,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
