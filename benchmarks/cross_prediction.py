"""Cross-prediction over the Cosserat-rod logs: fit each log with the bundled Cosserat job's
settings, predict every log open loop with the fitted parameters (issue 11's targets).

    python benchmarks/cross_prediction.py [--damping viscous] [--logs LOG...] [--fit LOG...]
                                          [--job JOB.toml]

Logs (default): `data/cosserat_rod_*.csv` and `data/generated/cosserat_rod_*.csv`
(`python data/make_cosserat.py`; not its `_pcc6` and `_markers` logs); `--fit`: the rows
(default: every log). Each fit runs in a fresh process (cold cache, one CPU
device per core as `jaxsoft identify`); its row predicts every log with
`jaxsoft.identify.predict.predict` (initial state fitted to the first 0.2 s). A cell is
the largest NRMSE over the moving channels (std above 2 noise stds) of each group, lengths
`d` and curvatures `kappa`; the diagonal predicts the fitted log itself (fitted on the
job's first 70 %). Per row: the fit's wall time, convergence and `kb` against `E I` from
the sidecar's `expected_pcc_stiffness_from_rod_theory`.

`--damping` is passed through as the job's `[fit] damping` (`viscous`, the current model,
is the default and passes nothing; `rayleigh`, `material`, sums such as
`rayleigh+material` and `auto` once the dissipation models exist). Results are merged per
damping model and number of PCC sections (the logs', e.g. 6 for `make_cosserat.py --split
2`'s `_pcc6` logs) into `benchmarks/results/cross_prediction.json` and rendered to
`cross_prediction.md`, one section each.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
JOB = ROOT / "identify" / "cosserat_rod_chirp.toml"
# Targets of issue 11 with the chosen dissipation model.
TARGET_NRMSE, TARGET_KB, TARGET_FIT_S = 0.15, 0.05, 60.0


def default_logs():
    """The bundled and the generated joint-space logs of the rod's 3 sections, bundled first
    (a generated copy of a bundled log, a `_pcc6` split or a `_markers` log is left out:
    pass those with `--logs`)."""
    bundled = sorted((ROOT / "data").glob("cosserat_rod_*.csv"))
    generated = sorted((ROOT / "data" / "generated").glob("cosserat_rod_*.csv"))
    names = {path.name for path in bundled}
    return bundled + [
        path
        for path in generated
        if path.name not in names and "_pcc" not in path.stem and "_markers" not in path.stem
    ]


def log_name(path):
    """`chirp` for `.../cosserat_rod_chirp.csv`."""
    return Path(path).stem.removeprefix("cosserat_rod_")


def job_settings(job_path, damping):
    """The job's model, free fields, bounds, priors and `[fit]` keywords, with `damping`
    (comma-separated candidates) as `[fit] damping` unless it is `viscous`."""
    from jaxsoft.commands.identify import SCHEMA, load_job

    job = load_job(job_path)
    if damping != "viscous":
        spec = SCHEMA.keys["fit"].keys["damping"]
        names = [name.strip() for name in damping.split(",")]
        job["fit"]["damping"] = spec.check(names, "--damping", {})
        job["raw"].setdefault("fit", {})["damping"] = names
    return job


def run_row(fit_path, log_paths, job_path, damping):
    """Fit `fit_path`, predict `log_paths`: the row as a JSON-ready dict."""
    from jaxsoft.xla_flags import use_one_cpu_device_per_core

    use_one_cpu_device_per_core()
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxsoft.commands.identify import check_job_shapes
    from jaxsoft.identify.predict import predict
    from jaxsoft.identify.selection import fit_or_select
    from jaxsoft.io import load_log, load_logs
    from jaxsoft.models import PCC, Paper2007

    job = job_settings(job_path, damping)
    begin, cpu = time.perf_counter(), time.process_time()
    fitted = load_log(fit_path)
    job = check_job_shapes(job, [fitted], str(job_path))
    model = {"PCC": PCC, "Paper2007": Paper2007}[job["model"]](fitted.n_sections)
    options = dict(job["fit"])
    candidates = options.pop("damping", None)
    settings = {"model": model, "free": job["free"], "fixed": job["fixed"] or None, "init": job["init"] or None,
                "bounds": job["bounds"] or None, "priors": job["priors"] or None} | options  # fmt: skip
    result, selection = fit_or_select([fitted], candidates, **settings)
    fit_s, fit_cpu_s = time.perf_counter() - begin, time.process_time() - cpu
    logs = load_logs(log_paths)
    begin = time.perf_counter()
    predictions = predict(result.params, logs, model=model)
    predict_s = time.perf_counter() - begin
    expected = fitted.meta.get("expected_pcc_stiffness_from_rod_theory", {}).get("kb_Nm2 (=E I)")
    kb = np.asarray(result.params.kb, float)
    return {
        "fit": log_name(fit_path),
        "log": str(Path(fit_path).relative_to(ROOT))
        if Path(fit_path).is_relative_to(ROOT)
        else str(fit_path),
        "damping": damping,
        "fit_wall_s": fit_s,
        "fit_cpu_s": fit_cpu_s,
        "fit_timings_s": result.timings,
        "predict_wall_s": predict_s,
        "converged": bool(result.converged),
        "message": result.message,
        "iterations": int(result.iterations),
        "chi2_per_dof": result.metrics.get("chi2_per_dof"),
        "chosen_damping": damping if selection is None else selection.chosen,
        "selection": None
        if selection is None
        else {"reason": selection.reason, "candidates": selection.rows},
        "params": {
            name: np.asarray(getattr(result.params, name)).tolist()
            for name in ("kb", "ke", "damping", "rayleigh", "loss_time")
            if hasattr(result.params, name)
        },
        "kb_relative_error": None if expected is None else (kb / np.asarray(expected) - 1).tolist(),
        "warnings": list(result.warnings),
        "predictions": {log_name(p.entry["log"]): cell(p.entry, logs[0].n_sections) for p in predictions},
    }


def groups(n):
    """The channel groups of `n` sections: `(name, slice)` for the lengths d and curvatures kappa."""
    return (("d", slice(0, n)), ("kappa", slice(n, 2 * n)))


def cell(entry, n):
    """Largest NRMSE over the moving channels of each group (d: lengths, kappa: curvatures)."""
    out = {"ok": entry["ok"], "rmse_over_noise": entry.get("rmse_over_noise"), "nrmse": entry.get("nrmse")}
    if not entry["ok"]:
        return out | {"d": None, "kappa": None, "failure": entry.get("failure")}
    for group, channels in groups(n):
        scored = [v for v in entry["nrmse"][channels] if v is not None]
        out[group] = max(scored) if scored else None  # None: nothing moves above the noise
    return out


def group_scores(c, n):
    """`{"d": ..., "kappa": ...}`: the largest noise-corrected NRMSE
    (`metrics.noise_corrected_ratio`, the error against the noise-free signal) over the moving
    channels of each group of the stored cell `c`, from its per-channel NRMSE and RMSE / noise
    (so older runs are scored alike); None where no channel of the group moves."""
    from jaxsoft.identify.metrics import noise_corrected_ratio

    out = {}
    for group, channels in groups(n):
        pairs = [
            (e, e / v) for v, e in zip(c["nrmse"][channels], c["rmse_over_noise"][channels]) if v is not None
        ]
        out[group] = max(noise_corrected_ratio(*np.array(pairs).T)) if pairs else None
    return out


def markdown(results):
    """The matrices (fit on the row, predict the column) of every damping model run."""
    lines = ["# Cross-prediction over the Cosserat-rod logs", "",
             ("Written by `python benchmarks/cross_prediction.py`; fit on the row (the bundled Cosserat job's "
             "settings), predict the column open loop. Cell: max NRMSE over the moving channels, lengths d / "
             "curvatures kappa (`-`: no channel of the group moves above 2 noise stds), noise-corrected: the "
             "error against the noise-free signal, `sqrt((rmse^2 - sigma^2) / (std^2 - sigma^2))` "
             "(`nrmse_signal` of `jaxsoft predict`). The plain NRMSE (RMSE / std) of a perfect prediction is "
             "sigma / std, 0.14-0.5 on these logs' lengths, so it cannot score the model there; the summary "
             "under each table counts both. kb error: kb / (E I) - 1 "
             f"per section. Targets: NRMSE <= {TARGET_NRMSE}, kb within {TARGET_KB:.0%}, fit <= {TARGET_FIT_S:g} s."),
             ""]  # fmt: skip
    for run in results["runs"].values():
        rows, damping = run["rows"], run["damping"]
        names = list(rows[0]["predictions"])  # every predicted log, also while rows are missing
        lines += [f"## `--damping {damping}`, {run['n_sections']} PCC sections", "",
                  f"{run['machine']}, {run['date']}, `{run['command']}` (job `{run['job']}`)", "",
                  (f"Load average at the start: {run['load_average']}; "
                  "fit wall times, the CPU seconds of all threads beside them."), ""]  # fmt: skip
        lines.append(
            "| fit \\ predict | " + " | ".join(names) + " | kb error | fit s (CPU s) | converged | damping |"
        )
        lines.append("|---" * (len(names) + 5) + "|")
        n = run["n_sections"]
        for row in rows:
            cells = []
            for name in names:
                c = row["predictions"].get(name)
                if c is None or not c["ok"]:
                    cells.append("failed")
                    continue
                score = group_scores(c, n)
                cells.append(
                    " / ".join("-" if score[g] is None else f"{score[g]:.2f}" for g in ("d", "kappa"))
                )
            kb = row["kb_relative_error"]
            kb_text = "n/a" if kb is None else ", ".join(f"{100 * v:+.0f} %" for v in kb)
            lines.append(
                f"| {row['fit']} | " + " | ".join(cells)
                + f" | {kb_text} | {row['fit_wall_s']:.0f} ({row['fit_cpu_s']:.0f}) | {'yes' if row['converged'] else 'no'} | {row.get('chosen_damping', damping)} |"
            )  # fmt: skip
        off_diagonal = [
            c for row in rows for name, c in row["predictions"].items() if name != row["fit"] and c["ok"]
        ]
        worst = [v for c in off_diagonal for v in group_scores(c, n).values() if v is not None]
        plain = [c[g] for c in off_diagonal for g in ("d", "kappa") if c[g] is not None]
        failed = sum(not c["ok"] for row in rows for c in row["predictions"].values())
        kb_worst = max(
            (abs(v) for row in rows for v in (row["kb_relative_error"] or [])), default=float("nan")
        )
        lines += [
            "",
            (
                f"Off-diagonal cells at or below {TARGET_NRMSE}: {sum(v <= TARGET_NRMSE for v in worst)} of "
                f"{len(worst)} noise-corrected (worst {max(worst, default=float('nan')):.2f}), "
                f"{sum(v <= TARGET_NRMSE for v in plain)} of {len(plain)} plain; {failed} failed predictions; "
                f"largest kb error {100 * kb_worst:.0f} %; slowest fit {max(r['fit_wall_s'] for r in rows):.0f} s."
            ),
            "",
        ]
    return "\n".join(lines)


def fit_row(path, logs, args):
    """One row in a fresh process (cold cache); prints its summary."""
    begin, load = time.perf_counter(), load_average()
    command = [
        sys.executable,
        __file__,
        "--row",
        path,
        "--damping",
        args.damping,
        "--job",
        args.job,
        "--logs",
    ]
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    done = subprocess.run(command + logs, check=False, capture_output=True, text=True, env=env)
    if done.returncode:
        raise SystemExit(f"fitting {path} failed:\n{done.stderr[-4000:]}")
    row = json.loads(done.stdout.strip().splitlines()[-1])
    row["process_wall_s"], row["load_average"] = time.perf_counter() - begin, load
    kb = " ".join(f"{100 * v:+5.1f}%" for v in row["kb_relative_error"] or [])
    cells = "  ".join(
        f"{name} {'-' if c.get('kappa') is None else format(c['kappa'], '.2f')}"
        for name, c in row["predictions"].items()
    )
    print(
        f"{row['fit']:>10}: fit {row['fit_wall_s']:5.1f} s, kb error {kb} | kappa NRMSE {cells}", flush=True
    )
    return row


def run_key(damping, n_sections):
    """A run's key in `cross_prediction.json`: one run per damping model and section count."""
    return f"{damping}, {n_sections} PCC sections"


def machine():
    return f"{platform.machine()}, {os.cpu_count()} CPU cores, Python {platform.python_version()}"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--damping", default="viscous", help="dissipation model ([fit] damping), default viscous"
    )
    parser.add_argument("--logs", nargs="+", help="Cosserat logs (default: bundled and data/generated)")
    parser.add_argument("--fit", nargs="+", help="the logs to fit, one row each (default: every log)")
    parser.add_argument("--job", default=str(JOB), help="job file whose settings each fit uses")
    parser.add_argument("--out", default=str(RESULTS), help="results folder")
    parser.add_argument(
        "--jobs", type=int, default=1, help="rows fitted at once (default 1: fit times comparable)"
    )
    parser.add_argument("--row", help=argparse.SUPPRESS)  # internal: one row in this process, JSON to stdout
    args = parser.parse_args(argv)
    logs = [str(Path(p).resolve()) for p in (args.logs or default_logs())]
    if args.row:
        print(json.dumps(run_row(args.row, logs, args.job, args.damping), default=float))
        return
    if not logs:
        raise SystemExit("no Cosserat logs found (run python data/make_cosserat.py)")
    job_settings(args.job, args.damping)  # a bad --damping fails before any fit
    run = {
        "damping": args.damping,
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": machine(),
        "load_average": load_average(),
        "rows_at_once": args.jobs,
        "command": " ".join(["python benchmarks/cross_prediction.py", *(argv or sys.argv[1:])]),
        "job": str(Path(args.job).resolve().relative_to(ROOT)),
        "rows": [],
    }
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        rows = [str(Path(p).resolve()) for p in args.fit] if args.fit else logs
        for row in pool.map(lambda path: fit_row(path, logs, args), rows):
            run["rows"].append(row)
            save(run, Path(args.out))  # row by row: a run stopped early keeps its finished rows


def load_average():
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def save(run, out):
    """Merge `run` into `out/cross_prediction.json` (keyed by `run_key`) and render the markdown."""
    from jaxsoft.io import write_json

    out.mkdir(parents=True, exist_ok=True)
    path = out / "cross_prediction.json"
    results = json.loads(path.read_text()) if path.exists() else {"runs": {}}
    run["n_sections"] = len(run["rows"][0]["params"]["kb"])
    results["runs"][run_key(run["damping"], run["n_sections"])] = run
    write_json(path, results, force=True)
    (out / "cross_prediction.md").write_text(markdown(results) + "\n")
    print(f"wrote {path} and {out / 'cross_prediction.md'} ({len(run['rows'])} rows)", flush=True)


if __name__ == "__main__":
    main()
