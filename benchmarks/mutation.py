"""Mutation testing with cosmic-ray: the kill rate per module (issue 15), outside CI.

    nice -n 19 python benchmarks/mutation.py [--sample F] [--work DIR] [module ...]

For each module of `benchmarks/mutation.toml` (default: all, in its order), a scratch copy
of the work tree is mutated one change at a time and the module's tests run on each mutant
(in a fresh process, so no compiled function survives from one mutant to the next).
`--sample F` runs a random fraction F of the mutants, `--sample-size N` a random N of them
(both drawn with `--seed`, default 0), for an estimate with its 95 % (Wilson) interval.
An interrupted run resumes from the session in `--work`; `--rerun-survivors` runs that
session's survivors again (after new tests), `--rerun-timeouts` its timed-out mutants (after
raising the timeout: on a loaded machine a correct run can pass it), keeping the other results;
`--more N` adds N random ones of its sampled-out mutants (drawn with `--seed`) to a session.

Writes `benchmarks/results/mutation.json`: per module the counts (killed, survived, timed
out, incompetent, judged equivalent), the kill rate `killed / (run - incompetent -
equivalent)`, and every survivor with its diff. Needs `pip install cosmic-ray`.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import random
import shlex
import shutil
import sqlite3
import subprocess
import sys
import time
import tomllib
from importlib.metadata import version
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "benchmarks" / "mutation.toml"
RESULTS = ROOT / "benchmarks" / "results" / "mutation.json"
PYTEST = f"{sys.executable} -m pytest -x -q -n 0 -p no:cacheprovider"


def scratch_copy(work):
    """Copy the tracked and untracked-but-not-ignored files of the work tree to `work/tree`."""
    tree = work / "tree"
    listed = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True, capture_output=True
    ).stdout.decode()
    for name in filter(None, listed.split("\0")):
        source, target = ROOT / name, tree / name
        if source.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
    return tree


def cosmic_ray_config(path, module, tests, timeout, exclude):
    lines = [
        "[cosmic-ray]",
        f"module-path = {json.dumps(module)}",
        f"timeout = {float(timeout)}",
        "excluded-modules = []",
        f"test-command = {json.dumps(f'{PYTEST} {tests}')}",
        "[cosmic-ray.distributor]",
        'name = "local"',
        "[cosmic-ray.filters.operators-filter]",
        f"exclude-operators = {json.dumps(exclude)}",
    ]
    path.write_text("\n".join(lines) + "\n")


def run(args, cwd, env):
    subprocess.run(args, cwd=cwd, env=env, check=True, stdout=subprocess.DEVNULL)


def sample_out(session, fraction=1.0, seed=0, size=None):
    """Mark all but a random `fraction` (or a random `size`) of the pending mutants as skipped."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    rng = random.Random(seed)
    with use_db(session, WorkDB.Mode.open) as db:
        pending = sorted(db.pending_work_items, key=lambda item: item.job_id)
        if size is None:
            out = [item for item in pending if rng.random() >= fraction]
        else:
            kept = {item.job_id for item in rng.sample(pending, min(size, len(pending)))}
            out = [item for item in pending if item.job_id not in kept]
        for item in out:
            db.set_result(item.job_id, WorkResult(output="sampled out", worker_outcome=WorkerOutcome.SKIPPED))


def sample_more(session, size, seed):
    """Return `size` random ones (drawn with `seed`) of a session's sampled-out mutants to pending."""
    rng = random.Random(seed)
    with sqlite3.connect(session) as db:
        out = sorted(
            job for (job,) in db.execute("SELECT job_id FROM work_results WHERE output = 'sampled out'")
        )
        chosen = rng.sample(out, min(size, len(out)))
        db.executemany("DELETE FROM work_results WHERE job_id = ?", [(job,) for job in chosen])


def wilson_interval(killed, scored, z=1.96):
    """95 % Wilson score interval `[low, high]` of a kill rate `killed / scored` (a sample's
    estimate of the whole module's rate); None when nothing was scored."""
    if not scored:
        return None
    p, n = killed / scored, scored
    centre, half = p + z * z / (2 * n), z * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5
    return [round((centre - half) / (1 + z * z / n), 4), round((centre + half) / (1 + z * z / n), 4)]


def mutated_line(diff):
    """The changed source line of a one-line mutant, stripped."""
    added = [d[1:] for d in (diff or "").splitlines() if d.startswith("+") and not d.startswith("+++")]
    return added[0].strip() if added else ""


def summarize(dump_lines, equivalent, module):
    """Counts, kill rate and survivors from `cosmic-ray dump` output; a survivor whose
    mutated line is listed in `equivalent` for `module` counts as equivalent."""
    known = {e["mutant"].strip(): e["why"] for e in equivalent if e["module"] == module}
    counts = dict.fromkeys(
        ("mutants", "run", "killed", "timed_out", "survived", "incompetent", "equivalent"), 0
    )
    counts |= {"filtered": 0, "sampled_out": 0, "pending": 0}
    survivors = []
    for line in dump_lines:
        item, result = json.loads(line)
        counts["mutants"] += 1
        mutation = item["mutations"][0]
        if result is None:
            counts["pending"] += 1
            continue
        if result["worker_outcome"] == "skipped":
            counts["sampled_out" if result.get("output") == "sampled out" else "filtered"] += 1
            continue
        counts["run"] += 1
        outcome = result["test_outcome"]
        if result["worker_outcome"] != "normal" or outcome == "incompetent":
            counts["incompetent"] += 1
        elif outcome == "killed":
            counts["killed"] += 1
            counts["timed_out"] += result.get("output") == "timeout"
        else:
            mutant = mutated_line(result.get("diff"))
            why = known.get(mutant)
            counts["equivalent" if why else "survived"] += 1
            survivors.append(
                {
                    "operator": mutation["operator_name"],
                    "line": mutation["start_pos"][0],
                    "column": mutation["start_pos"][1],
                    "mutant": mutant,
                    "equivalent": why,
                }
            )
    scored = counts["killed"] + counts["survived"]
    counts["kill_rate"] = round(counts["killed"] / scored, 4) if scored else None
    counts["kill_rate_ci95"] = wilson_interval(counts["killed"], scored)
    return counts, sorted(survivors, key=lambda s: (s["line"], s["column"], s["operator"]))


def run_module(module, tests, config, args, env):
    """Mutate `module` in the scratch tree and run `tests` on each mutant (resuming a session)."""
    tree = args.work / "tree"
    name = module.replace("/", ".").removesuffix(".py")
    cfg, session = args.work / f"{name}.toml", args.work / f"{name}.sqlite"
    cosmic_ray_config(cfg, module, tests, config["run"]["timeout"], config["run"]["exclude-operators"])
    scratch_copy(args.work)  # fresh for each module: new tests, and no mutant left behind by a kill
    baseline = subprocess.run(
        [*shlex.split(PYTEST), *shlex.split(tests)], check=False, cwd=tree, env=env, capture_output=True
    )
    if baseline.returncode != 0:
        output = (baseline.stdout + baseline.stderr).decode()[-3000:]
        sys.exit(f"{module}: the tests fail on the unmutated code (exit {baseline.returncode}):\n{output}")
    if not session.exists():
        run(["cosmic-ray", "init", str(cfg), str(session)], tree, env)
        run(["cr-filter-operators", str(session), str(cfg)], tree, env)
        if args.sample < 1.0 or args.sample_size is not None:
            sample_out(session, args.sample, args.seed, args.sample_size)
    else:
        with sqlite3.connect(session) as db:
            if args.rerun_survivors:
                db.execute("DELETE FROM work_results WHERE test_outcome = 'SURVIVED'")
            if args.rerun_timeouts:
                db.execute("DELETE FROM work_results WHERE test_outcome = 'KILLED' AND output = 'timeout'")
        if args.more:
            sample_more(session, args.more, args.seed)
    print(f"{module}: running mutants ({tests})", flush=True)
    run(["cosmic-ray", "exec", str(cfg), str(session)], tree, env)
    return session


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("modules", nargs="*", help="module paths (default: all in mutation.toml)")
    parser.add_argument("--sample", type=float, default=1.0, help="fraction of the mutants to run")
    parser.add_argument("--sample-size", type=int, help="number of mutants to run (instead of --sample)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random sample")
    parser.add_argument("--work", type=Path, default=Path("/tmp/jaxsoft-mutation"), help="scratch folder")
    parser.add_argument("--fresh", action="store_true", help="start over instead of resuming")
    parser.add_argument("--rerun-survivors", action="store_true", help="run the session's survivors again")
    parser.add_argument("--rerun-timeouts", action="store_true", help="run the timed-out mutants again")
    parser.add_argument("--more", type=int, help="add this many sampled-out mutants to the session")
    parser.add_argument("--report", action="store_true", help="only summarize the sessions in --work")
    args = parser.parse_args()
    config = tomllib.loads(CONFIG.read_text())
    modules = args.modules or list(config["modules"])
    unknown = [m for m in modules if m not in config["modules"]]
    if unknown:
        parser.error(f"not in {CONFIG.name}: {unknown} (choose from {list(config['modules'])})")
    if args.fresh and args.work.exists():
        shutil.rmtree(args.work)
    args.work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(args.work / "tree"), JAX_PLATFORMS="cpu")
    for module in modules:
        tests = config["modules"][module]["tests"]
        start = time.perf_counter()
        if args.report:
            session = args.work / (module.replace("/", ".").removesuffix(".py") + ".sqlite")
        else:
            session = run_module(module, tests, config, args, env)
        dump = subprocess.run(
            ["cosmic-ray", "dump", str(session)], env=env, check=True, capture_output=True, text=True
        ).stdout.splitlines()
        counts, survivors = summarize(dump, config.get("equivalent", []), module)
        # Read again just before writing: runs of other modules may have finished meanwhile.
        results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {"modules": {}}
        entry = results["modules"].get(module, {}) if args.report else {}
        entry |= counts | {"tests": tests, "survivors": survivors}
        if not args.report:
            entry |= {
                "sample": args.sample,
                "sample_size": args.sample_size,
                "seed": args.seed,
                "more": args.more,
                "command": "nice -n 19 python benchmarks/mutation.py " + " ".join(sys.argv[1:]),
                "wall_s": round(time.perf_counter() - start, 1),
                "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            }
        results["modules"][module] = entry
        print(f"{module}: {json.dumps(counts)}", flush=True)
        results |= {
            "tool": f"cosmic-ray {version('cosmic-ray')}",
            "machine": f"{platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
            "exclude_operators": config["run"]["exclude-operators"],
        }
        RESULTS.write_text(json.dumps(results, indent=2) + "\n")  # after each module: partial runs count


if __name__ == "__main__":
    main()
