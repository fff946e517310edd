"""Generate Cosserat-rod logs of the bundled rod (`data/cosserat_rod_chirp.json`) with PyElastica.

    pip install -e .[cosserat]          # pyelastica 1.0.0 (not needed by jaxsoft itself)
    python data/make_cosserat.py [PROGRAM...] [--out DIR] [--duration S] [--seed K] [--force]
                                 [--split K] [--markers]

PROGRAMs: `chirp` (the bundled log's inputs, read back from `data/cosserat_rod_chirp.csv`:
reproduces it), `sag` (gravity only, from straight at rest), `decay` (couples and axial
forces held, released at 0.5 s), `steps` (random held levels), `multisine`; default: all
but `chirp`. Default `--out`: `data/generated/` (ignored by git); the bundled
`data/cosserat_rod_decay.csv` and `data/cosserat_rod_steps.csv` were written by

    python data/make_cosserat.py decay steps --out data

The rod, its damping and the noise follow the recipe in `cosserat_rod_chirp.json`: 132
elements (42, 42, 48 per section), radius 0.02 m, 1000 kg/m^3, E per section, Poisson
ratio 0.5, clamped at the origin along +x, gravity -z. Damping: uniform mass-proportional
damping of 1 1/s on velocities and angular velocities (PyElastica's
`AnalyticalLinearDamper`, uniform protocol) plus Kelvin-Voigt axial and bending dashpots
(stress `E (eps + tau_KV deps/dt)`, tau_KV = 1 ms), both applied after each step as exact
(mass-proportional) or implicit-Euler (dashpots) updates of the rates, so the 1 ms
dashpots do not limit the explicit step. Inputs per section: an axial force `f` (a force
pair along each element's tangent, the divergence of a uniform active tension) and a
couple `M` (+M on the section's last element, -M on its first), sampled at 200 Hz and
linearly interpolated in between, as the fit assumes. Logged: `d_i` (section arc
length), `kappa_i` (tangent-angle change over the section / d_i, angles at the section
boundaries from the neighbouring elements) with Gaussian noise (0.5 mm, 0.02 1/m) from
`--seed`, and the generalized forces `Q_d = f + M kappa`, `Q_kappa = M d` (noise-free
states). `--split K` also writes `<name>_pcc<3K>.csv` from the same simulation: the same
measure over K equal sub-sections per rod section (elements 21, 21, 21, 21, 24, 24 for
K = 2), each rod section's f and M acting on its sub-sections, noise from its own seed.
Every log except `sag` starts at rest in static equilibrium under gravity and
its inputs at t = 0 (reached with heavy damping before t = 0).

PyElastica position Verlet with dt = 20 us: about 5e5 steps per 10 s of log (the run time
is printed).
"""

from __future__ import annotations

import argparse
import json
import sys
import time as clock
from pathlib import Path

import numpy as np
from numba import njit

HERE = Path(__file__).resolve().parent
RECIPE = HERE / "cosserat_rod_chirp.json"
N_ELEMENTS = 132
POISSON = 0.5
KV_TIME_S = 1e-3
MASS_DAMPING_PER_S = 1.0
RATE_HZ = 200.0
DT_S = 2e-5
SETTLE_S, SETTLE_DAMPING_PER_S = 2.0, 10.0  # about critical for the first bending mode
RELEASE_S = 0.5
PROGRAMS = ("chirp", "sag", "decay", "steps", "multisine")
# Input ranges of the bundled chirp (f in N, M in N m), used by the other programs.
F_SCALE = np.array([500.0, 300.0, 150.0])
M_SCALE = np.array([3.0, 1.5, 0.6])
# Held couples of `decay` (N m): about straight against gravity, so the release swings ~1 1/m.
DECAY_COUPLE = np.array([4.5, 2.25, 0.9])
# `--markers`: node positions at these rest arc lengths (the sections' middles and ends), m,
# with this noise: enough markers for a 6-section PCC fit (one per section).
MARKER_ARC_M = (0.175, 0.35, 0.525, 0.7, 0.9, 1.1)
MARKER_NOISE_M = 1e-3


def load_recipe(path=RECIPE):
    """The bundled log's sidecar: rod, noise and gravity."""
    return json.loads(Path(path).read_text())


def section_elements(recipe):
    """Element counts per section `(N,)`, proportional to the rest lengths (42, 42, 48)."""
    lengths = np.asarray(recipe["rod"]["rest_lengths_m"])
    counts = np.round(lengths / lengths.sum() * N_ELEMENTS).astype(int)
    counts[-1] = N_ELEMENTS - counts[:-1].sum()
    return counts


def inputs_from_log(path):
    """`(t, f (T, N), M (T, N))` recovered from a log's generalized forces (Q_kappa = M d,
    Q_d = f + M kappa); the measured d and kappa are noisy, which perturbs f by M sigma_kappa
    (< 0.2 N of several hundred) and M by d's relative noise (0.15 %)."""
    table = np.genfromtxt(path, delimiter=",", names=True)
    n = sum(1 for name in table.dtype.names if name.startswith("kappa"))
    d = np.stack([table[f"d{i}"] for i in range(1, n + 1)], 1)
    kappa = np.stack([table[f"kappa{i}"] for i in range(1, n + 1)], 1)
    tau = np.stack([table[f"tau{i}"] for i in range(1, 2 * n + 1)], 1)
    couple = tau[:, n:] / d
    return table["t"], tau[:, :n] - couple * kappa, couple


def program_inputs(name, t, seed):
    """`(f (T, 3), M (T, 3))` of a named program at sample times `t` (see the module docstring)."""
    rng = np.random.default_rng(seed)
    zeros = np.zeros((t.size, 3))
    if name == "sag":
        return zeros, zeros.copy()
    if name == "decay":
        held = (t < RELEASE_S)[:, None].astype(float)
        return held * F_SCALE, held * DECAY_COUPLE
    if name == "steps":
        hold_s = 1.0
        levels = rng.uniform(-1.0, 1.0, (int(np.ceil(t[-1] / hold_s)) + 1, 6))
        levels[0] = 0.0
        which = np.minimum((t / hold_s).astype(int), levels.shape[0] - 1)
        values = levels[which] * np.concatenate([F_SCALE, M_SCALE * 2.0])
        return values[:, :3], values[:, 3:]
    if name == "multisine":
        freq = rng.uniform(0.2, 4.0, (5, 6))
        phase = rng.uniform(0, 2 * np.pi, (5, 6))
        tones = np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None]).sum(1) / 5**0.5
        ramp = np.minimum(t / 0.5, 1.0)[:, None]  # starts from the rest equilibrium
        values = ramp * tones * np.concatenate([F_SCALE, M_SCALE * 1.5])
        return values[:, :3], values[:, 3:]
    raise ValueError(f"unknown program {name!r}: choose from {PROGRAMS}")


class RodDamping:
    """Mass-proportional damping (exact decay) and Kelvin-Voigt dashpots (implicit Euler) on
    the planar (x-z) rates of a clamped rod, applied after each step (PyElastica's `dampen`)."""

    def __init__(self, rod, youngs_element, dt, kv_time=KV_TIME_S, rate=MASS_DAMPING_PER_S):
        self.dt, self.rate = dt, rate
        area = np.pi * rod.radius**2
        inertia = area * rod.radius**2 / 4
        youngs_voronoi = _voronoi_average(youngs_element, rod.rest_lengths)
        self.axial = kv_time * youngs_element * area / rod.rest_lengths  # N s/m per element
        self.bending = kv_time * youngs_voronoi * inertia[1:] / rod.rest_voronoi_lengths  # N m s
        self.mass = rod.mass.copy()
        self.moment = rod.mass_second_moment_of_inertia[1, 1].copy()

    def dampen_rates(self, rod, time):
        decay = np.exp(-self.rate * self.dt)
        rod.velocity_collection *= decay
        rod.omega_collection *= decay
        _axial_dashpots(rod.position_collection, rod.velocity_collection, self.mass, self.dt * self.axial)
        _bending_dashpots(rod.omega_collection, self.moment, self.dt * self.bending)


@njit(cache=True)
def _axial_dashpots(position, velocity, mass, coef):
    """Solve `(m + dt L) v = m v_old` in place on the (x, z) node velocities (node 0
    clamped): block-tridiagonal elimination; `L` couples neighbouring nodes along each
    element's tangent t with the block `c t t^T`, `coef` = dt c per element."""
    n = position.shape[1]
    tangent = np.empty((n - 1, 2))
    for e in range(n - 1):
        tx, tz = position[0, e + 1] - position[0, e], position[2, e + 1] - position[2, e]
        norm = np.sqrt(tx * tx + tz * tz)
        tangent[e, 0], tangent[e, 1] = tx / norm, tz / norm
    cp = np.zeros((n, 2, 2))  # eliminated blocks (i, i+1); cp[n - 1] stays 0
    dp = np.zeros((n, 2))
    for i in range(1, n):
        # diagonal block m I + c_{i-1} P_{i-1} + c_i P_i, less the eliminated coupling to i - 1
        c, tx, tz = coef[i - 1], tangent[i - 1, 0], tangent[i - 1, 1]
        l00, l01, l11 = -c * tx * tx, -c * tx * tz, -c * tz * tz  # block (i, i-1), symmetric
        a00, a01, a11 = mass[i] - l00, -l01, mass[i] - l11
        a10 = a01
        r0, r1 = mass[i] * velocity[0, i], mass[i] * velocity[2, i]
        if i > 1:  # node 0 is clamped: no coupling to it
            a00 -= l00 * cp[i - 1, 0, 0] + l01 * cp[i - 1, 1, 0]
            a01 -= l00 * cp[i - 1, 0, 1] + l01 * cp[i - 1, 1, 1]
            a10 -= l01 * cp[i - 1, 0, 0] + l11 * cp[i - 1, 1, 0]
            a11 -= l01 * cp[i - 1, 0, 1] + l11 * cp[i - 1, 1, 1]
            r0 -= l00 * dp[i - 1, 0] + l01 * dp[i - 1, 1]
            r1 -= l01 * dp[i - 1, 0] + l11 * dp[i - 1, 1]
        u00 = u01 = u11 = 0.0  # block (i, i+1)
        if i < n - 1:
            c, tx, tz = coef[i], tangent[i, 0], tangent[i, 1]
            a00 += c * tx * tx
            a01 += c * tx * tz
            a10 += c * tx * tz
            a11 += c * tz * tz
            u00, u01, u11 = -c * tx * tx, -c * tx * tz, -c * tz * tz
        det = a00 * a11 - a01 * a10
        i00, i01, i10, i11 = a11 / det, -a01 / det, -a10 / det, a00 / det
        cp[i, 0, 0], cp[i, 0, 1] = i00 * u00 + i01 * u01, i00 * u01 + i01 * u11
        cp[i, 1, 0], cp[i, 1, 1] = i10 * u00 + i11 * u01, i10 * u01 + i11 * u11
        dp[i, 0], dp[i, 1] = i00 * r0 + i01 * r1, i10 * r0 + i11 * r1
    velocity[0, 0] = velocity[2, 0] = 0.0
    x0 = x1 = 0.0  # the next node's solution (none beyond the tip)
    for i in range(n - 1, 0, -1):
        x0, x1 = (
            dp[i, 0] - cp[i, 0, 0] * x0 - cp[i, 0, 1] * x1,
            dp[i, 1] - cp[i, 1, 0] * x0 - cp[i, 1, 1] * x1,
        )
        velocity[0, i], velocity[2, i] = x0, x1


@njit(cache=True)
def _bending_dashpots(omega, moment, coef):
    """Solve `(J + dt L) w = J w_old` in place for the angular velocity about d2 (element 0
    clamped); `L` couples neighbouring elements through the interior nodes, `coef` = dt b."""
    n = omega.shape[1]
    cp = np.zeros(n)  # cp[n - 1] stays 0: nothing beyond the tip
    dp = np.zeros(n)
    for i in range(1, n):
        a = moment[i] + coef[i - 1]
        r = moment[i] * omega[1, i]
        if i < n - 1:
            a += coef[i]
        if i > 1:  # element 0 is clamped: no coupling to it
            a += coef[i - 1] * cp[i - 1]
            r += coef[i - 1] * dp[i - 1]
        if i < n - 1:
            cp[i] = -coef[i] / a
        dp[i] = r / a
    omega[1, 0] = 0.0
    x = 0.0
    for i in range(n - 1, 0, -1):
        x = dp[i] - cp[i] * x
        omega[1, i] = x


def _voronoi_average(element_values, lengths):
    """Length-weighted average of element values at the interior nodes `(n_elem - 1,)`."""
    return (element_values[:-1] * lengths[:-1] + element_values[1:] * lengths[1:]) / (
        lengths[:-1] + lengths[1:]
    )


def build_rod(recipe):
    """A straight clamped PyElastica rod with E per section; returns `(rod, E per element, counts)`."""
    import elastica as ea

    rod_spec = recipe["rod"]
    counts = section_elements(recipe)
    youngs = np.repeat(np.asarray(rod_spec["youngs_modulus_Pa"], float), counts)
    e_ref = youngs[0]
    rod = ea.CosseratRod.straight_rod(
        N_ELEMENTS, np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]),
        float(np.sum(rod_spec["rest_lengths_m"])), rod_spec["radius_m"], rod_spec["density_kg_m3"],
        youngs_modulus=e_ref, shear_modulus=e_ref / (2 * (1 + POISSON)),
    )  # fmt: skip
    rod.shear_matrix *= (youngs / e_ref)[None, None, :]
    rod.bend_matrix *= (_voronoi_average(youngs, rod.rest_lengths) / e_ref)[None, None, :]
    return rod, youngs, counts


def split_counts(counts, split):
    """Element counts `(N split,)` of `split` near-equal sub-sections per section (42 -> 21, 21)."""
    return np.concatenate([np.diff(np.round(np.linspace(0, c, split + 1))).astype(int) for c in counts])


def measure(xz, counts):
    """`(d (..., N), kappa (..., N))` of node positions `xz` `(..., 2, nodes)` (x, z), m: arc
    lengths and mean curvatures (tangent-angle change / d) of the sections of `counts`
    elements, angles at the section boundaries from the neighbouring elements."""
    edge = np.diff(xz, axis=-1)
    lengths = np.linalg.norm(edge, axis=-2)
    angle = np.unwrap(np.arctan2(edge[..., 1, :], edge[..., 0, :]), axis=-1)
    bounds = np.concatenate([[0], np.cumsum(counts)])
    node_angle = np.concatenate(
        [np.zeros_like(angle[..., :1]), (angle[..., :-1] + angle[..., 1:]) / 2,
         1.5 * angle[..., -1:] - 0.5 * angle[..., -2:-1]], axis=-1,
    )  # fmt: skip
    d = np.add.reduceat(lengths, bounds[:-1], axis=-1)
    return d, (node_angle[..., bounds[1:]] - node_angle[..., bounds[:-1]]) / d


def simulate(recipe, t, force, couple, dt=DT_S, settle=True, progress=None):
    """Run the rod through sampled inputs `force`, `couple` `(T, N)` (linear in between).

    **Returns:** the node positions (x, z) `(T, 2, nodes)`, m (`measure` gives d and kappa).
    """
    import elastica as ea

    class Simulator(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    rod, youngs, counts = build_rod(recipe)
    bounds = np.concatenate([[0], np.cumsum(counts)])
    section = np.repeat(np.arange(counts.size), counts)
    state = {"offset": 0.0}
    sample_dt = t[1] - t[0]

    def inputs_at(time):
        x = np.clip((time - state["offset"]) / sample_dt, 0.0, t.size - 1.0)
        k = min(int(x), t.size - 2)
        w = x - k
        return (1 - w) * force[k] + w * force[k + 1], (1 - w) * couple[k] + w * couple[k + 1]

    class Actuation(ea.NoForces):
        def apply_forces(self, system, time=0.0):
            f, _ = inputs_at(time)
            pair = system.tangents * f[section][None, :]
            system.external_forces[:, :-1] -= pair
            system.external_forces[:, 1:] += pair

        def apply_torques(self, system, time=0.0):
            _, m = inputs_at(time)
            system.external_torques[1, bounds[1:] - 1] += m
            system.external_torques[1, bounds[:-1]] -= m

    damping = RodDamping(rod, youngs, dt)

    class Damper(ea.DamperBase):
        def dampen_rates(self, system, time):
            damping.dampen_rates(system, time)

    sim = Simulator()
    sim.append(rod)
    sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
    sim.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=np.array([0.0, 0.0, -recipe["gravity_m_s2"]]))
    sim.add_forcing_to(rod).using(Actuation)
    sim.dampen(rod).using(Damper)
    sim.finalize()
    stepper = ea.PositionVerlet()
    steps_per_sample = round(sample_dt / dt)
    time = 0.0
    if settle:  # hold the t = 0 inputs with heavy damping until at rest
        state["offset"] = SETTLE_S
        damping.rate = SETTLE_DAMPING_PER_S
        for _ in range(round(SETTLE_S / dt)):
            time = stepper.step(sim, time, dt)
        damping.rate = MASS_DAMPING_PER_S
        rod.velocity_collection[:] = 0.0
        rod.omega_collection[:] = 0.0
    xz = np.zeros((t.size, 2, N_ELEMENTS + 1))
    xz[0] = rod.position_collection[[0, 2]]
    for k in range(1, t.size):
        for _ in range(steps_per_sample):
            time = stepper.step(sim, time, dt)
        xz[k] = rod.position_collection[[0, 2]]
        if not np.all(np.isfinite(xz[k])):
            raise FloatingPointError(f"the rod simulation diverged at t = {t[k]:.3f} s")
        if progress and k % round(1.0 / sample_dt) == 0:
            progress(f"t = {t[k]:.1f} s")
    return xz


def make_log(recipe, program, duration=10.0, seed=0, progress=None):
    """Simulate one program. **Returns:** `(t, xz (T, 2, nodes), f (T, 3), M (T, 3), seconds)`:
    the node positions (x, z), m, of `simulate` and its inputs, N and N m."""
    if program == "chirp":
        t, force, couple = inputs_from_log(HERE / "cosserat_rod_chirp.csv")
        keep = t <= duration + 1e-9
        t, force, couple = t[keep], force[keep], couple[keep]
    else:
        t = np.arange(round(duration * RATE_HZ) + 1) / RATE_HZ
        force, couple = program_inputs(program, t, seed)
    start = clock.perf_counter()
    xz = simulate(recipe, t, force, couple, settle=program != "sag", progress=progress)
    return t, xz, force, couple, clock.perf_counter() - start


def joint_log(recipe, program, seed, xz, force, couple, split=1):
    """The joint-space log of `split` PCC sections per rod section from a simulation:
    `(q (T, 2 N split) noisy, tau (T, 2 N split), q_clean)`. Each rod section's tension f
    and couple M act on its sub-sections j (`jaxsoft.actuation.AxialForce/Couple` spans):
    `Q_d_j = f + M kappa_j`, `Q_kappa_j = M d_j` (noise-free states)."""
    d, kappa = measure(xz, split_counts(section_elements(recipe), split))
    noise = recipe["measurement_noise"]
    key = [seed, PROGRAMS.index(program)] + ([] if split == 1 else [2, split])  # split 1: the old seeds
    q_clean = np.concatenate([d, kappa], axis=1)
    sigma = np.repeat([noise["d_std_m"], noise["kappa_std_per_m"]], d.shape[1])
    q = q_clean + np.random.default_rng(key).normal(size=q_clean.shape) * sigma
    force, couple = np.repeat(force, split, axis=1), np.repeat(couple, split, axis=1)
    return q, np.concatenate([force + couple * kappa, couple * d], axis=1), q_clean


def marker_log(recipe, program, seed, t, xz, force, couple):
    """`(t, y (T, 2 M) noisy, u (T, 2N) = [f, M])`: the node positions at `MARKER_ARC_M`
    (m1_x, m1_z, m2_x, ...), m, and the raw inputs."""
    arc = np.asarray(MARKER_ARC_M) / np.sum(recipe["rod"]["rest_lengths_m"])
    y = xz[:, :, np.round(arc * N_ELEMENTS).astype(int)].transpose(0, 2, 1).reshape(t.size, -1)
    y = y + np.random.default_rng([seed, PROGRAMS.index(program), 1]).normal(size=y.shape) * MARKER_NOISE_M
    return t, y, np.concatenate([force, couple], axis=1)


def section_shares(meta, split):
    """`(N split,)`: each sub-section's share of its rod section (d*_j / d*_i, its element count's)."""
    counts = section_elements(meta)
    return split_counts(counts, split) / np.repeat(counts, split)


def split_sections(meta, split):
    """The per-section sidecar entries of `split` PCC sections per rod section: n_sections,
    section_mass_kg and `expected_pcc_stiffness_from_rod_theory` (kb = E I of the parent,
    ke = E A / d*_j, rest lengths d*_j; the parent's in proportion to the element counts)."""
    share = section_shares(meta, split)
    out = {
        "n_sections": int(meta["n_sections"]) * split,
        "section_mass_kg": (np.repeat(meta["section_mass_kg"], split) * share).tolist(),
    }
    expected = meta.get("expected_pcc_stiffness_from_rod_theory")
    if expected is not None:
        kb, ke, rest = (
            np.repeat(expected[k], split)
            for k in ("kb_Nm2 (=E I)", "ke_N_per_m (=E A / d*)", "rest_length_m")
        )
        out["expected_pcc_stiffness_from_rod_theory"] = {
            "kb_Nm2 (=E I)": kb.tolist(), "ke_N_per_m (=E A / d*)": (ke / share).tolist(),
            "rest_length_m": (rest * share).tolist(),
        }  # fmt: skip
    return out


def marker_sidecar(meta, split=1):
    """The experiment sidecar of a marker log (`jaxsoft.experiment`) from the q log's
    sidecar `meta`: markers at `MARKER_ARC_M`, inputs the axial tension and the couple of
    each rod section (N, N m) as raw channels; `split` PCC sections per rod section (2: a
    6-section model of the 3-section rod, its inputs over the section pairs)."""
    n = int(meta["n_sections"])
    lengths = (np.repeat(meta["rod"]["rest_lengths_m"], split) * section_shares(meta, split)).tolist()
    spans = [[split * i + 1, split * (i + 1)] for i in range(n)]
    keep = (
        "description",
        "gravity_m_s2",
        "frame",
        "rod",
        "expected_pcc_stiffness_from_rod_theory",
        "damping",
    )
    return (
        {key: meta[key] for key in keep if key in meta}
        | split_sections(meta, split)
        | {
            "section_lengths_m": lengths,
            "markers": [{"arc_length_m": s} for s in MARKER_ARC_M],
            "marker_noise_m": MARKER_NOISE_M,
            "inputs": [{"unit": "N", "actuator": {"kind": "axial", "sections": span}} for span in spans]
            + [{"unit": "N m", "actuator": {"kind": "couple", "sections": span}} for span in spans],
            "generator": dict(
                meta.get("generator", {}), markers="node positions at the markers' rest arc lengths"
            ),
        }
    )


DESCRIPTIONS = {
    "chirp": "the bundled chirp log's inputs (recovered from its generalized forces), from rest",
    "sag": "gravity only, released straight and at rest at t = 0 (no inputs)",
    "decay": f"axial forces {F_SCALE.tolist()} N and couples {DECAY_COUPLE.tolist()} N m held (the arm about "
    f"straight against gravity), released at t = {RELEASE_S} s: free decay",
    "steps": "held levels of f and M per section, uniform random in +-[500, 300, 150] N and +-[6, 3, 1.2] N m, "
    "new every 1 s (zero for the first second), from rest",
    "multisine": "per input 5 sines of random frequency 0.2-4 Hz and phase, ramped in over 0.5 s, from rest",
}


def sidecar(recipe, program, duration, seed, seconds):
    """The bundled log's sidecar with this log's description and provenance."""
    meta = dict(recipe)
    meta["description"] = (
        "Recorded trajectory of a soft 3-section arm simulated with a Cosserat-rod simulator (PyElastica "
        f"1.0.0, 132 elements, shear and rotary inertia included), input program {program!r}: "
        f"{DESCRIPTIONS[program]}. {duration:g} s at {RATE_HZ:g} Hz."
    )
    meta["damping"] = (
        f"mass-proportional {MASS_DAMPING_PER_S:g} 1/s on velocities and angular velocities, plus Kelvin-Voigt "
        f"axial and bending dashpots with a {KV_TIME_S * 1e3:g} ms time constant; no single PCC damping "
        "value is exact"
    )
    meta["generator"] = {
        "script": "data/make_cosserat.py",
        "program": program,
        "seed": seed,
        "step_s": DT_S,
        "initial_state": "straight, at rest"
        if program == "sag"
        else "static equilibrium of the t = 0 inputs",
        "run_time_s": round(seconds, 1),
    }
    return meta


def write(path, t, q, tau, meta, force=False):
    """CSV with 10 significant digits (as the bundled log) plus the JSON sidecar."""
    from jaxsoft.io import column_names, sidecar_path, write_atomic, write_json

    lines = [",".join(column_names(q.shape[1] // 2))]
    lines += [",".join(f"{x:.10g}" for x in row) for row in np.concatenate([t[:, None], q, tau], axis=1)]
    write_atomic(path, "\n".join(lines) + "\n", force=force)
    write_json(sidecar_path(path), meta, force=force)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "programs", nargs="*", choices=PROGRAMS, default=[p for p in PROGRAMS if p != "chirp"]
    )
    parser.add_argument(
        "--out", default=str(HERE / "generated"), help="output folder (default data/generated)"
    )
    parser.add_argument("--duration", type=float, default=10.0, help="log length, s (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the inputs and the noise (default 0)")
    parser.add_argument("--force", action="store_true", help="overwrite existing logs")
    parser.add_argument(
        "--markers", action="store_true",
        help="also write <name>_markers.csv: an experiment log of marker positions (MARKER_ARC_M, 1 mm noise) "
        "and the raw inputs, with sidecars for 3 PCC sections (.json) and 6 (_pcc6.json)",
    )  # fmt: skip
    parser.add_argument(
        "--split", type=int, default=1,
        help="also write <name>_pcc<3K>.csv: the joint-space log of K equal PCC sub-sections per rod section "
        "(default 1: none), from the same simulation",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if args.split < 1:
        raise SystemExit(f"--split must be a positive integer, got {args.split}")
    recipe = load_recipe()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for program in args.programs:
        path = out / f"cosserat_rod_{program}.csv"
        split_path = out / f"cosserat_rod_{program}_pcc{3 * args.split}.csv"
        for p in (path, split_path) if args.split > 1 else (path,):
            if p.exists() and not args.force:
                raise SystemExit(f"{p} exists (use --force to overwrite)")
        t, xz, f, m, seconds = make_log(
            recipe,
            program,
            args.duration,
            args.seed,
            progress=lambda msg, p=program: print(f"{p}: {msg}", file=sys.stderr),
        )
        meta = sidecar(recipe, program, args.duration, args.seed, seconds)
        q, tau, _ = joint_log(recipe, program, args.seed, xz, f, m)
        write(path, t, q, tau, meta, force=args.force)
        print(f"{path}: {t.size} samples, simulated in {seconds:.0f} s")
        if args.split > 1:
            q, tau, _ = joint_log(recipe, program, args.seed, xz, f, m, split=args.split)
            write(split_path, t, q, tau, split_sidecar(meta, args.split), force=args.force)
            print(f"{split_path}: {q.shape[1] // 2} PCC sections")
        if args.markers:
            markers = marker_log(recipe, program, args.seed, t, xz, f, m)
            write_markers(path.with_name(f"{path.stem}_markers.csv"), markers, meta, force=args.force)


def split_sidecar(meta, split):
    """The sidecar of the `split`-section-per-rod-section joint log from the q log's `meta`."""
    n = int(meta["n_sections"]) * split
    columns = (
        f"t [s], d1..d{n} [m] arc lengths and kappa1..kappa{n} [1/m] mean curvatures of {split} equal "
        f"sub-sections per rod section (element counts {split_counts(section_elements(meta), split).tolist()}), "
        f"tau1..tau{n} [N] and tau{n + 1}..tau{2 * n} [N m^2]: the generalized forces of each rod section's "
        "axial force f and couple M over its sub-sections j (Q_d_j = f + M kappa_j, Q_kappa_j = M d_j)"
    )
    generator = dict(meta["generator"], split=split, noise_seed=f"[seed, program index, 2, {split}]")
    return meta | {"columns": columns, "generator": generator} | split_sections(meta, split)


def write_markers(path, markers, meta, force=False):
    """The marker log at `path` (`jaxsoft.experiment.write_experiment`, inputs in the same
    CSV) with its 3-section sidecar, and the 6-section sidecar `<stem>_pcc6.json`."""
    from jaxsoft.experiment import write_experiment
    from jaxsoft.io import write_json

    t, y, u = markers
    write_experiment(path, t, y, marker_sidecar(meta), u=u, force=force)
    write_json(path.with_name(f"{path.stem}_pcc6.json"), marker_sidecar(meta, split=2), force=force)
    print(f"{path}: {len(MARKER_ARC_M)} markers, {u.shape[1]} inputs")


if __name__ == "__main__":
    main()
