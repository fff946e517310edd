"""Cost of each input kind in the batched layout (issue 14): `jax.vmap(simulate(..., batched=True))`.

The 3-section PCC arm in float32, a batch of rollouts (each its own initial state and its own
input), RK4 at dt = 1 ms. One row per input kind, timed interleaved (round r runs every kind once)
so that the machine's load hits all alike; the figures are the median rollout-steps/s (and those of
the fastest round, the least disturbed on a shared machine), the process's CPU time per rollout-step
(what tracks the work done when other jobs share the cores), and their ratios to the unforced
rollout of the same run:

- `none`: no input (the reference);
- `callable`: sinusoids of `jaxsoft.control` (`stack` of `sinusoid`s), each rollout its own phase;
- `array`: an array of samples `(K, 2N)` per rollout (`SampledInputs`, linear in between);
- `table_linear`, `table_zoh`: an `InputTable` per rollout (searched times);
- `controller`: `ComputedTorque` tracking a per-rollout sinusoidal reference (a full second
  dynamics evaluation per stage: not expected to be free).

    python benchmarks/bench_inputs.py                    # batch 1024 x 1000 steps, 3 rounds
    python benchmarks/bench_inputs.py --quick            # batch 64 x 200 steps, 1 round
    python benchmarks/bench_inputs.py --unstored callable  # also the callable as before issue 14
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from unittest import mock

import _record
import jax
import jax.numpy as jnp

from jaxsoft import PCC, Params, integrate, simulate
from jaxsoft.control import ComputedTorque, sinusoid, stack
from jaxsoft.inputs import InputTable

DT = 1e-3
PERIODS = (2.0, 1.25, 0.77)  # s, on the curvature joints


def input_kinds(model, params, n_steps, dtype):
    """name -> (make(phase) -> inputs of one rollout): each rollout's input depends on its phase."""
    n = model.n_sections
    t_samples = jnp.arange(n_steps + 1, dtype=dtype) * DT

    def samples(phase):
        columns = [jnp.zeros_like(t_samples)] * n + [
            0.05 * jnp.sin(2 * jnp.pi * t_samples / p + phase) for p in PERIODS
        ]
        return jnp.stack(columns, axis=-1)

    def signals(phase):
        return stack([None] * n + [sinusoid(0.05, p, phase) for p in PERIODS])

    def controller(phase):
        rest = params.rest_length

        def desired(t):
            bend = 0.5 + 0.2 * jnp.sin(2 * jnp.pi * t / PERIODS[0] + phase)
            return jnp.concatenate([rest, jnp.full(n, 1.0, dtype) * bend])

        return ComputedTorque(model, params, desired, jnp.asarray(100.0, dtype), jnp.asarray(20.0, dtype))

    return {
        "none": lambda phase: None,
        "callable": signals,
        "array": samples,
        "table_linear": lambda phase: InputTable(t_samples, samples(phase)),
        "table_zoh": lambda phase: InputTable(t_samples, samples(phase), "zoh"),
        "controller": controller,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs (a smoke check)")
    parser.add_argument("--batch", type=int, help="rollouts (default 1024, quick 64)")
    parser.add_argument("--steps", type=int, help="RK4 steps per rollout (default 1000, quick 200)")
    parser.add_argument("--rounds", type=int, help="interleaved rounds (default 3, quick 1)")
    parser.add_argument("--kinds", help="comma-separated subset of the input kinds")
    parser.add_argument(
        "--unstored",
        help="comma-separated kinds to time also without `stored` on the input (as before issue 14)",
    )
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "inputs.json"))
    args = parser.parse_args()
    batch = args.batch or (64 if args.quick else 1024)
    n_steps = args.steps or (200 if args.quick else 1000)
    rounds = args.rounds or (1 if args.quick else 3)
    dtype = jnp.float32
    model, params = PCC(3), Params.soft_arm(3).astype(dtype)
    key = jax.random.PRNGKey(0)
    q_ref = jnp.asarray([0.35, 0.35, 0.40, 0.5, 1.0, 1.5], dtype)
    q0 = (q_ref * (1 + 0.01 * jax.random.normal(key, (batch, 6)))).astype(dtype)
    phase = jnp.linspace(0.0, 2 * jnp.pi, batch, dtype=dtype)
    kinds = input_kinds(model, params, n_steps, dtype)
    names = list(kinds) if not args.kinds else args.kinds.split(",")
    if "none" not in names:
        names.insert(0, "none")

    unstored = [] if not args.unstored else args.unstored.split(",")
    compiled, compile_s, final = {}, {}, {}
    for name in names + [f"{kind}_unstored" for kind in unstored]:
        make = kinds[name.removesuffix("_unstored")]

        def run(q0, phase, make=make):
            def one(q, p):
                traj = simulate(model, params, q, jnp.zeros(6, dtype), make(p), dt=DT, t1=n_steps * DT,
                                save_every=10, batched=True)  # fmt: skip
                return traj.q[-1], traj.status.code

            return jax.vmap(one)(q0, phase)

        start = time.perf_counter()
        with (
            mock.patch.object(integrate, "stored", lambda values, like: values)
            if name.endswith("_unstored")
            else contextlib.nullcontext()
        ):
            compiled[name] = jax.jit(run).lower(q0, phase).compile()
        compile_s[name] = time.perf_counter() - start
        q_end, code = jax.block_until_ready(compiled[name](q0, phase))
        if not bool(jnp.all(code == 0)):
            sys.exit(f"{name}: {int(jnp.sum(code != 0))} rollouts failed")
        final[name] = q_end
        print(f"compiled {name} in {compile_s[name]:.1f} s", flush=True)

    names += [f"{kind}_unstored" for kind in unstored]
    walls, cpus = {name: [] for name in names}, {name: [] for name in names}
    for _ in range(rounds):
        for name in names:
            start, cpu = time.perf_counter(), time.process_time()
            jax.block_until_ready(compiled[name](q0, phase))
            walls[name].append(time.perf_counter() - start)
            cpus[name].append(time.process_time() - cpu)
    rate = {name: batch * n_steps / statistics.median(w) for name, w in walls.items()}
    # CPU time of this process (all its threads) per rollout-step: on a shared machine, the work done.
    cpu_ns = {name: 1e9 * statistics.median(c) / (batch * n_steps) for name, c in cpus.items()}
    best = {name: batch * n_steps / min(w) for name, w in walls.items()}  # the least disturbed round
    # `stored` divides by exactly 1; XLA's fusion choices may still round differently.
    same = {kind: float(jnp.max(jnp.abs(final[kind] - final[f"{kind}_unstored"]))) for kind in unstored}

    print(f"jaxsoft input-kind benchmark: PCC(3) float32, batch {batch} x {n_steps} RK4 steps, batched layout, "
          f"jax {jax.__version__}, {platform.machine()}, {os.cpu_count()} CPUs, {jax.devices()[0]}")  # fmt: skip
    print(f"{'input':20s} {'rollout-steps/s':>16s} {'cost over none':>15s} {'best round':>11s} {'cost':>7s} "
          f"{'cpu ns':>7s} {'cost':>7s} {'compile s':>10s}")  # fmt: skip
    for name in names:
        print(f"{name:20s} {rate[name]:16.4g} {rate['none'] / rate[name] - 1:+14.1%} {best[name]:11.4g} "
              f"{best['none'] / best[name] - 1:+6.1%} {cpu_ns[name]:7.1f} {cpu_ns[name] / cpu_ns['none'] - 1:+6.1%} "
              f"{compile_s[name]:10.1f}")  # fmt: skip
    for kind, difference in same.items():
        print(f"{kind}: max |stored - unstored| of the final states = {difference:.3g}")
    record = _record.header("inputs", jax) | {
        "setup": {
            "model": "PCC(3)",
            "dtype": "float32",
            "batch": batch,
            "steps": n_steps,
            "dt": DT,
            "rounds": rounds,
        },
        "rollout_steps_per_s": rate,
        "cost_over_unforced": {name: rate["none"] / rate[name] - 1 for name in names},
        "best_round_rollout_steps_per_s": best,
        "best_round_cost_over_unforced": {name: best["none"] / best[name] - 1 for name in names},
        "cpu_ns_per_rollout_step": cpu_ns,
        "cpu_cost_over_unforced": {name: cpu_ns[name] / cpu_ns["none"] - 1 for name in names},
        "compile_s": compile_s,
        "max_abs_difference_stored_vs_unstored": same,
        "walls_s": walls,
        "cpu_s": cpus,
    }
    _record.write(args.out, record)


if __name__ == "__main__":
    main()
