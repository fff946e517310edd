"""Monte-Carlo throughput and memory: 3-section PCC (soft arm, 20 % log-normal kb), RK4 at
dt = 1 ms, float32, batch and chunk sizes chosen automatically.

Each sample count runs in its own subprocess, which reports
- `rollout_steps_per_s`: rollouts x RK4 steps per second over the chunks after the first
  (the first chunk includes compilation and the pilot samples: excluded), the figure brax calls
  "batch steps/sec";
- `peak_rss_mib`: the subprocess's peak resident memory, which should not grow with the
  number of samples (statistics are streamed).

    python benchmarks/bench_montecarlo.py            # 10 s horizon, 1e3, 1e4, 1e5 samples
    python benchmarks/bench_montecarlo.py --quick    # 0.02 s horizon, same sample counts
    python benchmarks/bench_montecarlo.py --samples 1000000 --horizon 1   # e.g. on a GPU
    python benchmarks/bench_montecarlo.py --horizon 1 --samples 12288 --baseline DIR --repeat 2

`--baseline DIR` (a checkout of another jaxsoft, e.g. `git archive COMMIT | tar -x -C DIR`)
runs every sample count in that tree and in this one, alternately, `--repeat` times each,
and reports the ratio of their median rollout-steps/s (same machine, same run).

Writes benchmarks/results/montecarlo.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

TARGET = 1_000_000  # rollout-steps/s on the 2-core CPU (issue 4)


def child(n_samples, horizon, dt, one_device=False):
    if not one_device:  # as `jaxsoft montecarlo` does: one CPU device per core
        from jaxsoft.xla_flags import use_one_cpu_device_per_core

        use_one_cpu_device_per_core()
    import jax

    import jaxsoft as js
    from jaxsoft import mc

    model = js.PCC(3)
    params = js.Params.soft_arm()
    q0 = [0.35, 0.35, 0.40, 1.0, 1.0, 1.0]
    stamps = []

    def chunk_done(info):  # chunk ends only: not the reports after each call or while one runs
        if info.chunks_done > (stamps[-1][1].chunks_done if stamps else 0):
            stamps.append((time.perf_counter(), info))

    start = time.perf_counter()
    result = js.montecarlo(
        model, params, n_samples=n_samples, dt=dt, t1=horizon, save_every=10, dtype="float32", q0=q0,
        param_dists={"kb": mc.LogNormal(0.2)}, progress=chunk_done,
    )  # fmt: skip
    wall = time.perf_counter() - start
    n_steps = round(horizon / dt)
    # The pilot (histogram edges from the first 256 samples) computes its calls before the
    # first chunk ends, together with the compilation: time only the calls made after it.
    per_call = result.settings["batch_size"] * result.settings["n_devices"]
    pilot = -(-max(result.settings["batch_size"], 256) // per_call) * per_call
    timed = None
    if len(stamps) >= 2:
        (t_first, first), (t_last, last) = stamps[0], stamps[-1]
        fresh = last.samples_done - max(first.samples_done, min(pilot, n_samples))
        timed = fresh * n_steps / (t_last - t_first) if fresh > 0 else None
    return {
        "n_samples": n_samples,
        "horizon_s": horizon,
        "n_steps": n_steps,
        "wall_s": wall,
        "first_chunk_s": stamps[0][0] - start,
        "rollout_steps_per_s": timed,
        "rollout_steps_per_s_with_compile": n_samples * n_steps / wall,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "n_ok": result.n_ok,
        "settings": result.settings,
        "device": str(jax.devices()[0].device_kind),
        "jaxsoft": js.__file__,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="0.02 s horizon (20 steps)")
    parser.add_argument("--samples", type=int, nargs="+", help="sample counts (default 1e3 1e4 1e5)")
    parser.add_argument("--horizon", type=float, help="rollout duration, s (default 10)")
    parser.add_argument("--dt", type=float, default=1e-3)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "montecarlo.json"))
    parser.add_argument("--one-device", action="store_true", help="one CPU device (default: one per core)")
    parser.add_argument("--baseline", help="another jaxsoft tree to compare against, in the same run")
    parser.add_argument("--repeat", type=int, default=1, help="runs per sample count and tree (median)")
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    horizon = args.horizon or (0.02 if args.quick else 10.0)
    if args.child:
        print(json.dumps(child(args.child, horizon, args.dt, args.one_device)))
        return
    samples = args.samples or [1000, 10000, 100000]
    load_before = os.getloadavg()[0]  # other work on the machine slows every figure
    trees = {"this": str(Path(__file__).resolve().parents[1])}
    if args.baseline:
        trees["baseline"] = str(Path(args.baseline).resolve())
    rows, comparison = [], []
    for n in samples:
        command = [
            sys.executable,
            __file__,
            "--child",
            str(n),
            "--horizon",
            str(horizon),
            "--dt",
            str(args.dt),
        ]
        command += ["--one-device"] if args.one_device else []
        runs = {name: [] for name in trees}
        for _ in range(args.repeat):
            for name, tree in trees.items():  # alternately, so that load changes hit both
                env = dict(os.environ, PYTHONPATH=tree)
                done = subprocess.run(command, check=False, capture_output=True, text=True, env=env)
                if done.returncode:
                    sys.exit(f"child for {n} samples ({name}) failed:\n{done.stderr[-3000:]}")
                row = json.loads(done.stdout.strip().splitlines()[-1]) | {"tree": name}
                runs[name].append(row)
                print(
                    f"{name:>8} {n:>9} samples x {row['n_steps']} steps: {row['rollout_steps_per_s'] or float('nan'):12.0f} "
                    f"rollout-steps/s (with compile {row['rollout_steps_per_s_with_compile']:10.0f}), wall "
                    f"{row['wall_s']:7.1f} s, peak RSS {row['peak_rss_mib']:7.1f} MiB, batch "
                    f"{row['settings']['batch_size']}, chunk {row['settings']['chunk_size']}",
                    flush=True,
                )
        rows += runs["this"]
        if args.baseline:
            median = {
                k: float(np.median([r["rollout_steps_per_s"] or np.nan for r in v])) for k, v in runs.items()
            }
            ratio = median["this"] / median["baseline"]
            comparison.append(
                {
                    "n_samples": n,
                    "median_rollout_steps_per_s": median,
                    "ratio_this_to_baseline": ratio,
                    "runs": runs,
                }
            )
            print(f"{n:>9} samples: this / baseline = {ratio:.3f} (medians of {args.repeat})", flush=True)
    import jax

    best = max((r["rollout_steps_per_s"] or 0) for r in rows)
    rss = [r["peak_rss_mib"] for r in rows]
    report = {
        "benchmark": "montecarlo",
        "model": "PCC(3), Params.soft_arm, kb log-normal sigma 0.2",
        "dtype": "float32",
        "dt": args.dt,
        "horizon_s": horizon,
        "jax": jax.__version__,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}",
        "device": rows[0]["device"],
        "n_devices": rows[0]["settings"]["n_devices"],
        "date": time.strftime("%Y-%m-%d"),
        "command": "python benchmarks/bench_montecarlo.py " + " ".join(sys.argv[1:]),
        "load_average_1min": [load_before, os.getloadavg()[0]],
        "rows": rows,
        "best_rollout_steps_per_s": best,
        "target_rollout_steps_per_s": TARGET,
        "ratio_to_target": best / TARGET,
        "peak_rss_growth": rss[-1] / rss[0],
    }
    if args.baseline:
        report |= {"baseline": trees["baseline"], "repeat": args.repeat, "comparison": comparison}
    print(
        f"best {best:.0f} rollout-steps/s = {best / TARGET:.3f} x target; peak RSS {rss[0]:.0f} -> {rss[-1]:.0f} MiB"
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
