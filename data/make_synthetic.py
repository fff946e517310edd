"""Generate the bundled synthetic logs: a 3-section PCC arm with known parameters.

    python data/make_synthetic.py [--force]

The logs are 10 s at 100 Hz (about 250 KiB each); `make(...)` also builds other
durations and rates in memory (the benchmark's 1 kHz log). Each log is simulated with `jaxsoft.simulate` (RK4, dt = 1 ms) through multisine inputs
around a gravity-supporting offset, sampled at the log's rate and linearly interpolated
in between (`InputTable`: a log holds tau only at its samples, and the fit assumes this), then Gaussian noise of 1 % of each channel's standard
deviation is added to q (40 dB SNR). Writes `data/<name>.csv` + `.json` (with the noise
level) and `data/<name>_true_params.json`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxsoft import PCC, InputTable, Params, simulate
from jaxsoft.control import multisine
from jaxsoft.io import write_json, write_log

HERE = Path(__file__).resolve().parent
NOISE_FRACTION = 0.01

TRUE = Params(
    mass=[0.40, 0.40, 0.45],
    kb=[2.0, 1.2, 0.6],
    ke=[3000.0, 2000.0, 1500.0],
    rest_length=[0.35, 0.35, 0.40],
    damping=[3.0, 3.0, 3.0, 0.05, 0.05, 0.02],
)
# Offsets (N, N m^2) that hold the arm up against gravity, and multisine amplitudes.
OFFSET = np.array([15.0, 8.0, 4.0, 2.0, 0.8, 0.2])
AMPLITUDE = np.array([12.0, 8.0, 5.0, 1.0, 0.5, 0.2])


def random_multisine(seed, n_tones=4, f_min=0.2, f_max=3.0):
    """`tau(t, q, qd)`: offset plus, per joint, `n_tones` sines (`jaxsoft.control.multisine`)
    of random frequency and phase."""
    rng = np.random.default_rng(seed)
    freq = rng.uniform(f_min, f_max, (n_tones, 6))
    phase = rng.uniform(0, 2 * np.pi, (n_tones, 6))
    tones = [multisine(np.full(n_tones, AMPLITUDE[j] / n_tones), freq[:, j], phase[:, j]) for j in range(6)]

    def tau(t, q, qd):
        return jnp.asarray(OFFSET) + jnp.stack([signal(t) for signal in tones])

    return tau


def make(
    params=TRUE, model=None, seed=0, duration=10.0, dt=1e-3, save_every=1, noise_fraction=NOISE_FRACTION
):
    """Simulate and add noise. **Returns:** `(t, q_noisy, tau, noise_std (6,), q_clean)`."""
    model = model or PCC(3)
    q0 = jnp.concatenate([params.rest_length, jnp.zeros(3)])
    t = jnp.arange(round(duration / (dt * save_every)) + 1) * (dt * save_every)
    table = InputTable(t, jax.vmap(random_multisine(seed), (0, None, None))(t, q0, q0))
    traj = simulate(model, params, q0, jnp.zeros(6), table, dt=dt, t1=duration, save_every=save_every)
    if not bool(traj.ok):
        raise RuntimeError(f"synthetic rollout failed: {traj.message()}")
    q = np.asarray(traj.q)
    sigma = noise_fraction * np.std(q, axis=0)
    noisy = q + np.random.default_rng(1000 + seed).normal(size=q.shape) * sigma
    return np.asarray(traj.t), noisy, np.asarray(traj.tau), sigma, q


def params_json(params, model_name="PCC"):
    return {
        name: np.asarray(getattr(params, name)).tolist()
        for name in ("mass", "kb", "ke", "rest_length", "damping", "gravity")
    } | {"model": model_name, "n_sections": params.n_sections}


LOGS = {
    # name: (seed, duration s, sample step s)
    "synthetic_pcc": (0, 10.0, 1e-2),
    "synthetic_pcc_validation": (1, 10.0, 1e-2),
}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--force", action="store_true", help="overwrite existing files")
    args = parser.parse_args(argv)
    for name, (seed, duration, step) in LOGS.items():
        save_every = round(step / 1e-3)
        t, q, tau, sigma, _ = make(seed=seed, duration=duration, save_every=save_every)
        meta = {
            "description": f"synthetic 3-section PCC arm, multisine inputs (seed {seed}), "
            f"noise {NOISE_FRACTION:.0%} of each channel's std, made by data/make_synthetic.py",
            "section_mass_kg": np.asarray(TRUE.mass).tolist(),
            "gravity_m_s2": float(TRUE.gravity),
            "noise_std": sigma.tolist(),
            "true_params": f"{name}_true_params.json",
        }
        write_log(HERE / f"{name}.csv", t, q, tau, metadata=meta, force=args.force)
        write_json(HERE / f"{name}_true_params.json", params_json(TRUE), force=args.force)
        print(f"wrote data/{name}.csv ({t.size} samples), noise std {np.array2string(sigma, precision=3)}")


if __name__ == "__main__":
    main()
