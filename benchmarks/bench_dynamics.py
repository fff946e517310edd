"""Cost of one `acceleration` evaluation (issue 2), inside a jitted `lax.scan`.

For the 3-section PCC arm (and Paper2007 for reference): microseconds per evaluation,
single state and vmapped over 1024 states, float32 and float64, against two slower
formulations of the same dynamics measured in the same run: the generic node-autodiff
path (`jaxsoft.dynamics.node_acceleration`, forward-mode Jacobians of the node
positions) and the nested-autodiff Lagrangian (`jaxsoft.dynamics.acceleration_autodiff`,
the test oracle); and the closed form's `jax.grad` (one forward and one reverse pass,
what limits gradients through rollouts). The state changes every iteration, so XLA
cannot hoist the work out of the loop. Prints a table and writes benchmarks/results/dynamics.json.

    python benchmarks/bench_dynamics.py [--quick] [--only "node autodiff"]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxsoft  # noqa: F401  (sets XLA's small-loop option before JAX starts)
from jaxsoft import PCC, Paper2007, Params
from jaxsoft.dynamics import acceleration_autodiff, node_acceleration

TARGETS_US = {"single_float64": 2.5, "vmap1024_per_state": 0.5}


def _implementations(model):
    return {
        "closed form": model.acceleration,
        "closed form, scalar program (batched layout)": lambda p, q, qd, tau: jnp.stack(
            model.acceleration_parts(p, list(q), list(qd), list(tau))
        ),
        "node autodiff": lambda p, q, qd, tau: node_acceleration(model, p, q, qd, tau),
        # What limits gradients through rollouts: one forward plus one reverse pass.
        "closed form, jax.grad (forward + reverse)": lambda p, q, qd, tau: jax.grad(
            lambda q_: jnp.sum(qd * model.acceleration(p, q_, qd, tau))
        )(q),
        "Lagrangian autodiff": lambda p, q, qd, tau: acceleration_autodiff(model, p, q, qd, tau),
    }


def _loop(accel, params, batch, n_iter):
    def body(carry, _):
        q, qd = carry
        f = lambda q_, qd_: accel(params, q_, qd_, jnp.zeros_like(q_))
        a = jax.vmap(f)(q, qd) if batch else f(q, qd)
        return (q + 1e-9 * qd, qd + 1e-9 * a), None

    return jax.jit(lambda q, qd: jax.lax.scan(body, (q, qd), None, length=n_iter)[0])


def measure(model, accel, dtype, batch, n_iter, repeats):
    params = Params.soft_arm(model.n_sections).astype(dtype)
    q = jnp.asarray([0.35, 0.36, 0.41, 1.2, -2.0, 3.0], dtype)
    qd = jnp.asarray([0.01, -0.02, 0.01, 0.5, -0.3, 0.2], dtype)
    if batch:
        q, qd = jnp.tile(q, (batch, 1)), jnp.tile(qd, (batch, 1))
    f = _loop(accel, params, batch, n_iter)
    start = time.perf_counter()
    compiled = f.lower(q, qd).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(q, qd))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(q, qd))
        times.append(time.perf_counter() - start)
    per_eval = float(np.median(times)) / n_iter / max(batch, 1)
    return per_eval * 1e6, compile_s


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--quick", action="store_true", help="fewer iterations, skip the slowest peers in batch"
    )
    parser.add_argument(
        "--only", help="measure only implementations containing this text (and the closed form)"
    )
    parser.add_argument("--out", default="benchmarks/results/dynamics.json")
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    n_single, n_batch, repeats = (2000, 20, 3) if args.quick else (20000, 100, 5)
    rows = []
    # PCC(n_nodes=8) in float32: yesterday's node count, against float32's default of 6.
    for model in (PCC(), Paper2007(), PCC(n_nodes=8)):
        label = type(model).__name__ + ("" if model.n_nodes is None else f" ({model.n_nodes} nodes)")
        for name, accel in _implementations(model).items():
            if isinstance(model, Paper2007) and name != "closed form":
                continue
            if model.n_nodes is not None and not name.startswith("closed form"):
                continue
            if args.only and name != "closed form" and args.only not in name:
                continue
            for dtype in ("float64", "float32") if model.n_nodes is None else ("float32",):
                for batch in (0, 1024):
                    if batch and name == "Lagrangian autodiff" and args.quick:
                        continue
                    iters = (
                        n_batch if batch else (n_single // 10 if name == "Lagrangian autodiff" else n_single)
                    )
                    us, compile_s = measure(model, accel, dtype, batch, iters, repeats)
                    rows.append(
                        {
                            "model": label,
                            "implementation": name,
                            "dtype": dtype,
                            "batch": batch or 1,
                            "us_per_eval": us,
                            "compile_s": compile_s,
                        }
                    )
                    print(
                        f"{rows[-1]['model']:9s} {name:20s} {dtype} batch {batch or 1:5d}: "
                        f"{us:9.3f} us/eval per state, compile {compile_s:.2f} s",
                        flush=True,
                    )
    base = {
        (r["model"], r["dtype"], r["batch"]): r["us_per_eval"]
        for r in rows
        if r["implementation"] == "closed form"
    }
    for r in rows:
        r["ratio_to_closed_form"] = r["us_per_eval"] / base[(r["model"], r["dtype"], r["batch"])]
    print("\n| model | implementation | dtype | batch | us per state | x closed form | compile s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['model']} | {r['implementation']} | {r['dtype']} | {r['batch']} | {r['us_per_eval']:.3f} | "
            f"{r['ratio_to_closed_form']:.1f} | {r['compile_s']:.2f} |"
        )
    result = {
        "benchmark": "dynamics",
        "command": " ".join([sys.executable.split("/")[-1], *sys.argv]),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
            "load_average": os.getloadavg(),
        },
        "jax_version": jax.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "targets_us": TARGETS_US,
        "rows": rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
