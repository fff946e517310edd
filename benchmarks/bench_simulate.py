"""Rollout speed of `jaxsoft.simulate` (issue 5): the 3-section PCC arm, 10 s at dt = 1 ms.

Measures, after jit (median of repeats, compile excluded and reported separately):
single-trajectory float64 RK4 steps/s; a vmapped float32 batch in rollout-steps/s;
jax.grad of a trajectory loss relative to the forward run; the same right-hand side under
diffrax (classical RK4 tableau, constant steps) and scipy `solve_ivp` (RK45, rtol 1e-8)
and a Python fixed-step RK4 loop over the jitted right-hand side, as peers; the peak RSS
of reverse mode through 100 000 steps (subprocess). Prints a table and writes
benchmarks/results/simulate.json.

    python benchmarks/bench_simulate.py            # full (several minutes on 2 cores)
    python benchmarks/bench_simulate.py --quick    # 1 s rollouts, batch 64, 20 000-step memory run
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import _record
import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np

from jaxsoft import PCC, Params, simulate
from jaxsoft.control import multisine, on_joint

TARGETS = {
    "single_steps_per_s": 1e5,
    "batch_rollout_steps_per_s": 1e6,
    "batch_rollout_steps_per_s_batched_layout": 1e6,
    "grad_over_forward": 5.0,
    "compile_s": 5.0,
}

MEMORY_SCRIPT = """
import resource, sys
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
from jaxsoft import PCC, Params, simulate
model, params = PCC(1), Params.soft_arm(1)
q0, qd0 = jnp.array([1.1, 0.5]), jnp.zeros(2)
n_steps = int(sys.argv[1])
def loss(kb):
    return jnp.sum(simulate(model, params.replace(kb=kb), q0, qd0, dt=1e-4, t1=n_steps * 1e-4, save_every=100).q ** 2)
start = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
grad = jax.jit(jax.grad(loss)).lower(params.kb).compile()
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
grad(params.kb).block_until_ready()
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(start, before, after, grad.memory_analysis().temp_size_in_bytes)
"""


def verdict(name, value):
    """'<target> met' / '<target> MISSED' for measures with a target, else ''."""
    target = TARGETS["compile_s"] if name.endswith("compile_s") else TARGETS.get(name)
    if target is None:
        return ""
    at_most = name.endswith("compile_s") or name == "grad_over_forward"
    return f"{target:g} " + ("met" if (value <= target if at_most else value >= target) else "MISSED")


def timed(fn, *args, repeats):
    """(compile seconds, median run seconds) of a jitted fn."""
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - start)
    return compile_s, statistics.median(runs)


def setup(dtype):
    model, params = PCC(3), Params.soft_arm(3).astype(dtype)
    q0 = jnp.asarray([0.35, 0.35, 0.40, 0.5, 1.0, 1.5], dtype)
    inputs = on_joint(multisine([0.05, 0.02], [1.0, 3.0]), 5, 6)
    return model, params, q0, jnp.zeros(6, dtype), inputs


def rhs(model, params, inputs):
    def f(t, y):
        q, qd = y[:6], y[6:]
        return jnp.concatenate([qd, model.acceleration(params, q, qd, inputs(t, q, qd))])

    return f


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="short runs (for a smoke check, not for the README)"
    )
    parser.add_argument("--batch", type=int, help="vmapped batch size (default 1024, quick 64)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "simulate.json"))
    args = parser.parse_args()
    dt = 1e-3
    t1 = 1.0 if args.quick else 10.0
    batch = args.batch or (64 if args.quick else 1024)
    repeats = 1 if args.quick else 3
    n_steps = round(t1 / dt)
    save_every = 10
    rows, results = [], {}

    def row(name, value, unit, note=""):
        rows.append((name, value, unit, note))
        results[name] = value

    # Single trajectory, float64.
    model, params, q0, qd0, inputs = setup(jnp.float64)

    def forward(q0):
        return simulate(model, params, q0, qd0, inputs, dt=dt, t1=t1, save_every=save_every).q

    compile_fwd, run_fwd = timed(forward, q0, repeats=repeats)
    single = n_steps / run_fwd
    row("single_steps_per_s", single, "steps/s", f"float64, {n_steps} steps")
    row("single_compile_s", compile_fwd, "s")

    # Gradient of a trajectory loss.
    def loss(kb):
        return jnp.sum(
            simulate(model, params.replace(kb=kb), q0, qd0, inputs, dt=dt, t1=t1, save_every=save_every).q
            ** 2
        )

    compile_grad, run_grad = timed(jax.grad(loss), params.kb, repeats=repeats)
    row("grad_over_forward", run_grad / run_fwd, "x", "jax.grad(loss) / forward")
    row("grad_compile_s", compile_grad, "s")

    # Peers on the same right-hand side (float64).
    import diffrax

    class RK4(diffrax.AbstractERK):
        tableau = diffrax.ButcherTableau(
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
            b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.zeros(4),
            c=np.array([0.5, 0.5, 1.0]),
        )
        interpolation_cls = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

        def order(self, terms):
            return 4

    f = rhs(model, params, inputs)
    ts = jnp.linspace(0.0, t1, n_steps // save_every + 1)

    def diffrax_forward(y0):
        return diffrax.diffeqsolve(
            diffrax.ODETerm(lambda t, y, a: f(t, y)), RK4(), 0.0, t1, dt, y0,
            stepsize_controller=diffrax.ConstantStepSize(), saveat=diffrax.SaveAt(ts=ts), max_steps=n_steps + 1,
        ).ys  # fmt: skip

    y0 = jnp.concatenate([q0, qd0])
    compile_dfx, run_dfx = timed(diffrax_forward, y0, repeats=repeats)
    row("diffrax_rk4_steps_per_s", n_steps / run_dfx, "steps/s", f"ours / diffrax = {run_dfx / run_fwd:.2f}")
    row("diffrax_compile_s", compile_dfx, "s")

    from scipy.integrate import solve_ivp

    f_jit = jax.jit(f)
    f_np = lambda t, y: np.asarray(f_jit(t, jnp.asarray(y)))
    f_np(0.0, np.asarray(y0))
    start = time.perf_counter()
    sol = solve_ivp(f_np, (0.0, t1), np.asarray(y0), method="RK45", rtol=1e-8, atol=1e-10)
    scipy_s = time.perf_counter() - start
    row("scipy_rk45_s", scipy_s, "s", f"{sol.nfev} RHS calls; ours is {scipy_s / run_fwd:.1f}x faster")

    fixed_steps = min(n_steps, 2000)
    y = np.asarray(y0)
    start = time.perf_counter()
    for k in range(fixed_steps):
        t = k * dt
        k1 = f_np(t, y)
        k2 = f_np(t + dt / 2, y + dt / 2 * k1)
        k3 = f_np(t + dt / 2, y + dt / 2 * k2)
        k4 = f_np(t + dt, y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    python_rate = fixed_steps / (time.perf_counter() - start)
    row(
        "python_loop_rk4_steps_per_s",
        python_rate,
        "steps/s",
        f"jitted RHS, numpy loop; ours / it = {single / python_rate:.1f}",
    )

    # Batch, float32.
    model32, params32, q032, qd032, inputs32 = setup(jnp.float32)
    q0_batch = jnp.tile(q032, (batch, 1)) * (1 + 0.01 * jax.random.normal(jax.random.PRNGKey(0), (batch, 6)))

    def batched(qs, layout=False):
        return jax.vmap(
            lambda q: simulate(
                model32, params32, q, qd032, inputs32, dt=dt, t1=t1, save_every=save_every, batched=layout
            ).q[-1]
        )(qs)

    q0_batch = q0_batch.astype(jnp.float32)
    for layout, suffix in ((False, ""), (True, "_batched_layout")):
        compile_batch, run_batch = timed(
            lambda qs, layout=layout: batched(qs, layout), q0_batch, repeats=max(1, repeats - 2)
        )
        row(
            f"batch_rollout_steps_per_s{suffix}", batch * n_steps / run_batch, "rollout-steps/s",
            f"float32, batch {batch}, simulate(..., batched={layout})",
        )  # fmt: skip
        row(f"batch{suffix}_compile_s", compile_batch, "s")
    assert batched(q0_batch).dtype == jnp.float32

    # Peak RSS of reverse mode through many steps (1-section arm, save_every 100).
    mem_steps = 20_000 if args.quick else 100_000
    out = subprocess.run(
        [sys.executable, "-c", MEMORY_SCRIPT, str(mem_steps)], capture_output=True, text=True, check=True
    ).stdout.split()
    import_kib, compiled_kib, run_kib, temp_bytes = (int(x) for x in out)
    row("grad_peak_rss_mib", run_kib / 1024, "MiB", f"{mem_steps} steps, 1-section arm, whole process")
    row(
        "grad_compile_rss_growth_mib",
        (compiled_kib - import_kib) / 1024,
        "MiB",
        "peak RSS growth while compiling",
    )
    row("grad_run_rss_growth_mib", (run_kib - compiled_kib) / 1024, "MiB", "peak RSS growth while running")
    row("grad_xla_temp_mib", temp_bytes / 2**20, "MiB", "XLA temporaries of the compiled gradient")

    print(f"jaxsoft simulate benchmark: 3-section PCC, {t1:g} s at dt = {dt * 1e3:g} ms, jax {jax.__version__}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs")  # fmt: skip
    print(f"{'measure':30s} {'value':>14s}  {'unit':16s} {'target':>10s}  note")
    for name, value, unit, note in rows:
        met = verdict(name, value)
        print(f"{name:30s} {value:14.4g}  {unit:16s} {met:>10s}  {note}")
    record = _record.header("simulate", jax) | {
        "setup": {
            "model": "PCC(3)",
            "params": "Params.soft_arm(3)",
            "dt": dt,
            "t1": t1,
            "batch": batch,
            "quick": args.quick,
        },
        "targets": TARGETS,
        "results": results,
        "notes": {name: note for name, _, _, note in rows if note},
    }
    _record.write(args.out, record)


if __name__ == "__main__":
    main()
