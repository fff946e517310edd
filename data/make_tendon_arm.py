"""Generate the bundled tendon-driven experiment (issue 12): markers only, no q.

    python data/make_tendon_arm.py [--force]

Runs the `[experiment]` of the simulate job `examples/tendon_arm_experiment.toml` (the
settings are there): a 3-section PCC arm (the parameters of `synthetic_pcc`), three tendons
at 3 cm from the backbone ending at sections 1, 2 and 3 (alternating sides), tensions at
500 Hz (20 N plus multisines of 8 N, phases of seed 0) through a channel gain of 0.85
(losses) and a 30 ms first-order lag; 4 markers at 0.2, 0.5, 0.8 and 1.1 m (the tip) with
1 cm normal offsets, recorded at 120 Hz with 1 mm noise, for 10 s. Writes
`data/tendon_arm.csv` (markers), `..._inputs.csv` (tensions), `.json` (sidecar) and
`tendon_arm_true_params.json`; `jaxsoft simulate` on the job writes the same files (and
the true trajectory).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from jaxsoft.commands.simulate import load_config
from jaxsoft.planning import simulate_plan, write_plan

HERE = Path(__file__).resolve().parent
JOB = HERE.parent / "examples" / "tendon_arm_experiment.toml"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--force", action="store_true", help="overwrite existing files")
    args = parser.parse_args(argv)
    spec = load_config(JOB)
    plan, run = spec["experiment"], spec["run"]
    _, t, y = simulate_plan(spec["model"], spec["params"], plan, spec["q0"], spec["qd0"],
                            dt=run["dt"], t1=run["t1"], solver=run["solver"])  # fmt: skip
    if t is None:
        raise SystemExit(f"make_tendon_arm: the rollout of {JOB} failed")
    write_plan(HERE, plan, t, y, spec["params"], force=args.force)
    print(f"wrote {HERE / plan.outputs[0]} ({t.shape[0]} marker frames, {plan.t_u.shape[0]} input samples)")


if __name__ == "__main__":
    main()
