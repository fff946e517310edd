"""Kinematic inversion throughput (issue 12): frames per second of `invert_markers`.

A 3-section PCC arm, 4 markers with 1 cm normal offsets, a smooth curled motion (total
bends up to about 2 rad), float64. Rows, all measured in this run: runs of warm-started
frames side by side (the default, 64 runs; and 256), one sequential warm-started scan
(1 run), and every frame cold from the straight arm (`warm_start=False`). Compile
excluded (one warm-up call), median of `--repeats` calls; the maximum error against
the true q is printed beside each row. Prints a table and writes
benchmarks/results/kinematics.json.

    python benchmarks/bench_kinematics.py [--frames 10000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import _record
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np

import jaxsoft
from jaxsoft.inversion import invert_markers
from jaxsoft.observe import Markers, observe

TARGET_FRAMES_PER_S = 10_000  # batched, float64 (the target)
REST = np.array([0.35, 0.35, 0.4])


def motion(frames):
    """`(frames, 6)`: 10 s of smooth motion of a curled arm."""
    t = np.linspace(0.0, 10.0, frames)
    d = np.stack([0.35 + 0.02 * np.sin(t), 0.35 + 0.01 * np.cos(t), 0.4 + 0.015 * np.sin(2 * t)], 1)
    kappa = np.stack([2 * np.sin(t), 3 * np.cos(2 * t), -4 * np.sin(3 * t)], 1)
    return np.concatenate([d, kappa], axis=1)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "kinematics.json"))
    args = parser.parse_args()

    model = jaxsoft.PCC(n_sections=3)
    markers = Markers.at_arc([0.15, 0.35, 0.7, 1.1], REST, offset=[[0.0, 0.01]] * 4)
    q_true = motion(args.frames)
    y = jax.vmap(lambda q: observe(model, q, (markers,)))(jnp.asarray(q_true))
    q0 = jnp.asarray(np.concatenate([REST, np.zeros(3)]))
    cases = {
        "64 warm-started runs side by side (default)": {"chunks": 64},
        "256 warm-started runs side by side": {"chunks": 256},
        "1 warm-started run (sequential scan)": {"chunks": 1},
        "every frame cold from straight": {"warm_start": False},
    }
    rows = []
    for name, options in cases.items():
        invert_markers(model, y, (markers,), q0, **options).q.block_until_ready()  # compile
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            q = invert_markers(model, y, (markers,), q0, **options).q.block_until_ready()
            times.append(time.perf_counter() - start)
        seconds = float(np.median(times))
        rows.append(
            {
                "case": name,
                "options": options,
                "frames_per_s": args.frames / seconds,
                "median_s": seconds,
                "max_error": float(np.max(np.abs(np.asarray(q) - q_true))),
            }
        )

    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"
    print(
        f"jaxsoft kinematic inversion: PCC(3), 4 markers, {args.frames} frames, float64, jax {jax.__version__}, {machine}"
    )
    print(f"{'case':46s} {'frames/s':>10s} {'ratio':>6s} {'max |q err|':>12s}")
    for row in rows:
        ratio = row["frames_per_s"] / rows[0]["frames_per_s"]
        print(f"{row['case']:46s} {row['frames_per_s']:10.0f} {ratio:6.2f} {row['max_error']:12.2e}")
    met = rows[0]["frames_per_s"] >= TARGET_FRAMES_PER_S
    print(f"target >= {TARGET_FRAMES_PER_S} frames/s (default, batched): {'met' if met else 'NOT met'}")
    record = _record.header("kinematics", jax) | {
        "setup": {"model": "PCC(3)", "markers": 4, "frames": args.frames, "dtype": "float64"},
        "target_frames_per_s": TARGET_FRAMES_PER_S,
        "results": rows,
    }
    _record.write(args.out, record)


if __name__ == "__main__":
    main()
