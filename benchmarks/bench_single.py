"""Single-trajectory speed under XLA CPU options (issue 14): the 3-section PCC arm, float64 RK4.

Each option runs in its own worker process (XLA reads its flags once, when the backend
starts): the rollout engine (`jaxsoft.integrate.rollout`, what `simulate` runs) over
`--steps` steps at dt = 1 ms with a sinusoidal input, saving every 10th step, compiled
once per worker (compile time reported); then the workers are timed
interleaved, round by round, so that the machine's load hits all alike. Figures: median
RK4 steps/s and that of the fastest (least disturbed) round, their ratios to the default
configuration of the same run, CPU seconds per wall second and CPU microseconds per (rollout-)
step (on a machine shared with other jobs, the figure that tracks the work done), the compile time, and the largest
difference of the final state from the default's. `default`: as `import jaxsoft` sets up (one
thread in XLA's CPU pool since issue 14); every other option runs with XLA's own pool of one
thread per core (`PJRT_NPROC`) unless it names another; `pinned`: the worker restricted to one
core (`sched_setaffinity`).

    python benchmarks/bench_single.py                      # every option, 5 rounds
    python benchmarks/bench_single.py --options default,pinned --rounds 3
    python benchmarks/bench_single.py --batch 1024 --steps 1000 --options default,one_pool_thread,two_devices,two_devices_one_pool_thread
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

import _record

SMALL_LOOPS = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"
# name -> (XLA_FLAGS, environment, pinned to one core, `rollout` keyword arguments)
OPTIONS = {
    "default": ("", {}, False, {}),  # jaxsoft's default (since issue 14: one pool thread)
    "pool_per_core": ("", {"PJRT_NPROC": str(os.cpu_count())}, False, {}),  # XLA's default pool
    "pinned": ("", {}, True, {}),
    "no_concurrency_scheduler": ("--xla_cpu_enable_concurrency_optimized_scheduler=false", {}, False, {}),
    "no_eigen_threads": ("--xla_cpu_multi_thread_eigen=false", {}, False, {}),
    "sync_dispatch": ("", {"JAX_CPU_ENABLE_ASYNC_DISPATCH": "false"}, False, {}),
    "one_pool_thread": ("", {"PJRT_NPROC": "1"}, False, {}),
    "one_pool_thread_sync": ("", {"PJRT_NPROC": "1", "JAX_CPU_ENABLE_ASYNC_DISPATCH": "false"}, False, {}),
    "small_loop_kernels": (SMALL_LOOPS, {}, False, {}),
    "small_loop_kernels_pinned": (SMALL_LOOPS, {}, True, {}),
    "scan_stages": ("", {}, False, {"scan_stages": True}),
    "scan_stages_small_loop_kernels": (SMALL_LOOPS, {}, False, {"scan_stages": True}),
    "scalar_program": ("", {}, False, {"batched": True}),
    # for --batch: one CPU device per core, as `jaxsoft montecarlo` runs
    "two_devices": ("--xla_force_host_platform_device_count=2", {}, False, {}),
    "two_devices_one_pool_thread": (
        "--xla_force_host_platform_device_count=2",
        {"PJRT_NPROC": "1"},
        False,
        {},
    ),
}

WORKER = r"""
import json, os, sys, time
if {pinned}:
    os.sched_setaffinity(0, {{min(os.sched_getaffinity(0))}})
import jax
batch = {batch}
jax.config.update("jax_enable_x64", not batch)
import jax.numpy as jnp
import numpy as np
from jaxsoft import PCC, Params
from jaxsoft.control import sinusoid, stack
from jaxsoft.integrate import rollout

model, params = PCC(3), Params.soft_arm(3)
inputs = stack([None] * 3 + [sinusoid(0.05, p, 1.1 * i) for i, p in enumerate((2.0, 1.25, 0.77))])
q0 = jnp.asarray([0.35, 0.35, 0.40, 0.5, 1.0, 1.5])
steps = {steps}

def forward(q0):
    ys, status = rollout(model, params, jnp.concatenate([q0, jnp.zeros(6)]), inputs, dt=1e-3, n_saves=steps // 10,
                         save_every=10, **{kwargs})
    return ys[:, :6], status.code

if batch:  # float32, the batched layout, rollouts sharded over the CPU devices
    params = params.astype(jnp.float32)
    q0 = (q0 * (1 + 0.01 * jax.random.normal(jax.random.PRNGKey(0), (batch, 6)))).astype(jnp.float32)
    kw = dict({kwargs}, batched=True)
    def one(q):
        ys, status = rollout(model, params, jnp.concatenate([q, jnp.zeros(6, q.dtype)]), inputs, dt=1e-3,
                             n_saves=steps // 10, save_every=10, **kw)
        return ys[:, :6], status.code
    sharding = jax.sharding.NamedSharding(jax.sharding.Mesh(np.array(jax.devices()), ("b",)), jax.sharding.PartitionSpec("b"))
    q0 = jax.device_put(q0, sharding)
    forward = jax.vmap(one)

start = time.perf_counter()
compiled = jax.jit(forward).lower(q0).compile()
compile_s = time.perf_counter() - start
q, code = jax.block_until_ready(compiled(q0))
assert not bool(jnp.any(code))
q_end = q[0, -1] if batch else q[-1]
print(json.dumps({{"compile_s": compile_s, "q_end": [float(x) for x in q_end], "devices": len(jax.devices())}}), flush=True)
for line in sys.stdin:
    start, cpu = time.perf_counter(), time.process_time()
    jax.block_until_ready(compiled(q0))
    print(json.dumps({{"wall": time.perf_counter() - start, "cpu": time.process_time() - cpu}}), flush=True)
"""


def start_worker(name, steps, batch):
    flags, env, pinned, kwargs = OPTIONS[name]
    chosen = ("XLA_FLAGS", "JAXSOFT_XLA_FLAGS", "PJRT_NPROC", "NPROC", "_JAXSOFT_SET_PJRT_NPROC")
    environment = {k: v for k, v in os.environ.items() if k not in chosen}
    # Every option but `default` runs with XLA's own pool size unless it names one.
    pool = {} if name == "default" else {"PJRT_NPROC": str(os.cpu_count())}
    environment.update(pool, **env, JAX_PLATFORMS="cpu", **({"XLA_FLAGS": flags} if flags else {}))
    script = WORKER.format(pinned=pinned, steps=steps, kwargs=repr(kwargs), batch=batch)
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
    parser.add_argument(
        "--batch",
        type=int,
        default=0,
        help="time a float32 batch of this many rollouts (batched layout) instead",
    )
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
            workers[name] = start_worker(name, args.steps, args.batch)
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
    work = args.steps * max(args.batch, 1)  # RK4 steps, or rollout-steps of a batch
    rate = {name: work / statistics.median(w) for name, w in walls.items()}
    best = {name: work / min(w) for name, w in walls.items()}  # the least disturbed round
    cores = {name: statistics.median(cpus[name]) / statistics.median(walls[name]) for name in names}
    q_ref = setup["default"]["q_end"]
    difference = {name: max(abs(a - b) for a, b in zip(s["q_end"], q_ref)) for name, s in setup.items()}
    case = f"batch of {args.batch}, float32 (rollout-steps/s)" if args.batch else "single trajectory, float64"
    print(f"jaxsoft {case}: PCC(3), {args.steps} RK4 steps at 1 ms, "
          f"{platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")  # fmt: skip
    cpu_us = {
        name: 1e6 * statistics.median(c) / work for name, c in cpus.items()
    }  # CPU time per unit of work
    print(f"{'option':30s} {'median':>9s} {'/ default':>9s} {'best':>9s} {'/ default':>9s} {'cpu/wall':>8s} "
          f"{'cpu us':>7s} {'compile s':>9s} {'max |dq|':>9s}")  # fmt: skip
    for name in names:
        print(f"{name:30s} {rate[name]:9.4g} {rate[name] / rate['default']:9.2f} {best[name]:9.4g} "
              f"{best[name] / best['default']:9.2f} {cores[name]:8.2f} {cpu_us[name]:7.2f} "
              f"{setup[name]['compile_s']:9.1f} {difference[name]:9.2g}")  # fmt: skip
    record = _record.header("single") | {
        "options": {
            name: dict(zip(("xla_flags", "env", "pinned", "rollout_kwargs"), OPTIONS[name])) for name in names
        },
        "steps": args.steps,
        "batch": args.batch,
        "devices": {name: s["devices"] for name, s in setup.items()},
        "steps_per_s": rate,
        "over_default": {name: rate[name] / rate["default"] for name in names},
        "best_round_steps_per_s": best,
        "cpu_per_wall": cores,
        "cpu_us_per_step": cpu_us,
        "compile_s": {name: s["compile_s"] for name, s in setup.items()},
        "max_abs_q_difference_vs_default": difference,
        "walls_s": walls,
        "cpu_s": cpus,
    }
    _record.write(args.out, record)


if __name__ == "__main__":
    main()
