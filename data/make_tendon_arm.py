"""Generate the bundled tendon-driven experiment (issue 12): markers only, no q.

    python data/make_tendon_arm.py [--force]

A 3-section PCC arm (the parameters of `synthetic_pcc`), three tendons at 3 cm from the
backbone ending at sections 1, 2 and 3 (alternating sides), tensions at 500 Hz (20 N plus
multisines of 8 N, seed 0) through a channel gain of 0.85 (losses) and a 30 ms first-order
lag; 4 markers at 0.2, 0.5, 0.8 and 1.1 m (the tip) with 1 cm normal offsets, recorded at
120 Hz with 1 mm noise, for 10 s. Writes `data/tendon_arm.csv` (markers), `..._inputs.csv`
(tensions), `.json` (sidecar) and `tendon_arm_true_params.json`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxsoft import PCC, Params
from jaxsoft.actuation import Channels, Tendon
from jaxsoft.experiment import write_experiment
from jaxsoft.io import write_json
from jaxsoft.observe import Markers
from jaxsoft.synthetic import observe_rollout

HERE = Path(__file__).resolve().parent
REST = [0.35, 0.35, 0.4]
PARAMS = Params(
    mass=[0.4, 0.4, 0.45], kb=[2.0, 1.2, 0.6], ke=[3000.0, 2000.0, 1500.0], rest_length=REST,
    damping=[3.0, 3.0, 3.0, 0.05, 0.05, 0.02],
)  # fmt: skip
OFFSETS, LAST = [0.03, -0.03, 0.03], [1, 2, 3]
GAIN, LAG_S = 0.85, 0.03
ARCS = [0.2, 0.5, 0.8, 1.1]
INPUT_DT, MARKER_DT, DURATION, NOISE_M = 1 / 500, 1 / 120, 10.0, 1e-3


def tensions(seed=0):
    """`(T, 3)` N: 20 N plus multisines of 8 N rms (12 tones, 0.1-3 Hz, random phases),
    every `INPUT_DT` s over `DURATION`, kept above 2 N (a tendon cannot push)."""
    t = np.arange(round(DURATION / INPUT_DT) + 1) * INPUT_DT
    rng = np.random.default_rng(seed)
    freq = np.geomspace(0.1, 3.0, 12)
    phase = rng.uniform(0, 2 * np.pi, (3, 12))
    waves = np.sin(2 * np.pi * freq[None, None, :] * t[:, None, None] + phase[None])
    return t, np.maximum(20.0 + 8.0 * np.sqrt(2.0 / 12) * waves.sum(axis=2), 2.0)


def sidecar():
    return {
        "n_sections": 3,
        "description": "synthetic 3-section tendon-driven arm (data/make_tendon_arm.py): 4 markers at 120 Hz, "
        "1 mm noise; tensions at 500 Hz through a gain of 0.85 and a 30 ms lag",
        "section_mass_kg": PARAMS.mass.tolist(),
        "gravity_m_s2": 9.81,
        "section_lengths_m": REST,
        "markers": [{"arc_length_m": s, "offset_m": [0.0, 0.01]} for s in ARCS],
        "marker_noise_m": NOISE_M,
        "inputs": [
            {"unit": "N", "actuator": {"kind": "tendon", "offset_m": r, "last_section": last}}
            for r, last in zip(OFFSETS, LAST)
        ],
        "true_params": "tendon_arm_true_params.json",
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--force", action="store_true")
    args = parser.parse_args()
    model = PCC(3)
    actuators = tuple(Tendon(jnp.asarray(r), last - 1) for r, last in zip(OFFSETS, LAST))
    channels = Channels(jnp.full(3, GAIN), jnp.zeros(3), jnp.full(3, LAG_S))
    t_u, u = tensions()
    markers = Markers.at_arc(ARCS, REST, offset=[[0.0, 0.01]] * len(ARCS))
    t, y, _ = observe_rollout(model, PARAMS, actuators, u, INPUT_DT, (markers,), obs_dt=MARKER_DT, t1=DURATION,
                              noise_std=NOISE_M, channels=channels, n_sub=2)  # fmt: skip
    write_experiment(HERE / "tendon_arm.csv", t, y, sidecar(), t_u=t_u, u=u, force=args.force)
    truth = {
        name: np.asarray(getattr(PARAMS, name)).tolist()
        for name in ("mass", "kb", "ke", "rest_length", "damping")
    }
    truth.update(gravity=9.81, gain=[GAIN] * 3, lag_s=[LAG_S] * 3)
    write_json(HERE / "tendon_arm_true_params.json", truth, force=args.force)
    print(f"wrote {HERE / 'tendon_arm.csv'} ({t.shape[0]} marker frames, {t_u.shape[0]} input samples)")


if __name__ == "__main__":
    main()
