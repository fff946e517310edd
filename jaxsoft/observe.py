"""Observation models `y = h(q, calibration)`: what a tracker sees of the arm.

Sensors (each a pytree: static structure, array values):

- `Joints()`: `q` itself, `(2N,)` (today's logs);
- `Markers(section, fraction, offset)`: planar marker positions, `(2M,)` as
  `[x_1, z_1, x_2, z_2, ...]`, m;
- `Pose(section, fraction)`: one material point's `(x, z, theta)`, m and rad (the tip by default).

Markers are fixed on the material: a marker has a section and a label `fraction` in
[0, 1] of that section (MODEL.md section 1's lambda), so it moves with the section's
stretch, and an offset `(along, normal)` m in the backbone frame there (tangent
`[cos theta, sin theta]`, normal `[-sin theta, cos theta]`). `Markers.at_arc` converts arc
lengths measured along the arm at known section lengths.

The tracker frame (`Calibration`): a point `p` of the arm's frame (MODEL.md section 1) is
seen at `R(angle) p + base`, a tangent angle at `theta + angle`; joints are seen as they
are. `delay` s: the observation stream at time t sees the arm at `t - delay`
(`states_at`, differentiable in the delay). Only `PCC` kinematics (a continuous backbone)
can be observed this way.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.models.pcc import PCC

# Relative slack of the arm's length (a sum of section lengths) when a marker's arc length
# is checked against it: 6 x 0.175 + 2 x 0.2 sums to 1.0999999999999999, and a marker at
# the tip (1.1 m) is on the arm.
ARC_ROUNDING = 1e-12


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Calibration:
    """Pose of the arm's base in the tracker frame and the observation delay.

    `base` `(2,)` m: the base point in tracker coordinates; `angle` rad: the arm frame's
    rotation in the tracker frame; `delay` s: observations lag the inputs by this much.
    """

    base: jax.Array
    angle: jax.Array
    delay: jax.Array

    @classmethod
    def identity(cls, dtype=float):
        """The tracker frame is the arm's frame, no delay."""
        return cls(jnp.zeros(2, dtype), jnp.zeros((), dtype), jnp.zeros((), dtype))

    @classmethod
    def of(cls, values):
        """From a dict `{base, angle, delay}` (m, rad, s; a missing field: the identity's)."""
        identity = cls.identity()
        return cls(*(jnp.asarray(values.get(f.name, getattr(identity, f.name)), float)
                     for f in dataclasses.fields(cls)))  # fmt: skip


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Joints:
    """`q` observed directly: `y = q` `(2N,)`, not moved by the calibration."""

    def size(self, n_sections):
        return 2 * n_sections

    def names(self, n_sections):
        return [f"d{i}" for i in range(1, n_sections + 1)] + [f"kappa{i}" for i in range(1, n_sections + 1)]

    def measure(self, model, q, calibration):
        return q


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Markers:
    """`M` planar markers: `section` (static tuple of 0-based section indices), `fraction`
    `(M,)` labels in [0, 1], `offset` `(M, 2)` m `(along, normal)` in the backbone frame.
    Observation `(2M,)`: `[x_1, z_1, ...]` m in the tracker frame. Columns `m1_x, m1_z, ...`."""

    fraction: jax.Array
    offset: jax.Array
    section: tuple = dataclasses.field(metadata={"static": True})

    @classmethod
    def create(cls, section, fraction, offset=None):
        """Markers with checked values (a clear `ValueError` naming the marker)."""
        section = tuple(int(i) for i in np.atleast_1d(section))
        fraction = np.asarray(fraction, float).reshape(-1)
        offset = np.zeros((len(section), 2)) if offset is None else np.asarray(offset, float)
        if fraction.shape != (len(section),) or offset.shape != (len(section), 2):
            raise ValueError(
                f"Markers: {len(section)} sections need fractions ({len(section)},) and offsets "
                f"({len(section)}, 2), got {fraction.shape} and {offset.shape}"
            )
        for m, (i, lam) in enumerate(zip(section, fraction), start=1):
            if i < 0:
                raise ValueError(f"Markers: marker m{m} has section {i + 1}; sections count from 1")
            if not 0.0 <= lam <= 1.0:
                raise ValueError(f"Markers: marker m{m} has fraction {lam}, outside [0, 1] of its section")
        if not np.all(np.isfinite(offset)):
            raise ValueError(f"Markers: offsets must be finite, got {offset.tolist()}")
        return cls(jnp.asarray(fraction), jnp.asarray(offset), section)

    @classmethod
    def at_arc(cls, s, lengths, offset=None):
        """Markers at arc lengths `s` `(M,)` m from the base, measured on the arm when its
        sections had `lengths` `(N,)` m (e.g. the rest lengths); a marker on a section
        boundary belongs to the proximal section (fraction 1)."""
        s = np.asarray(s, float).reshape(-1)
        lengths = np.asarray(lengths, float).reshape(-1)
        ends = np.cumsum(lengths)
        for m, value in enumerate(s, start=1):
            if not 0.0 <= value <= ends[-1] * (1 + ARC_ROUNDING):
                raise ValueError(
                    f"Markers: marker m{m} at arc length {value} m is beyond the arm (0 to {ends[-1]:g} m)"
                )
        section = np.clip(np.searchsorted(ends, s, side="left"), 0, lengths.shape[0] - 1)
        fraction = (s - (ends - lengths)[section]) / lengths[section]
        return cls.create(section, np.clip(fraction, 0.0, 1.0), offset)

    def size(self, n_sections):
        return 2 * len(self.section)

    def names(self, n_sections):
        return [f"m{m}_{axis}" for m in range(1, len(self.section) + 1) for axis in ("x", "z")]

    def measure(self, model, q, calibration):
        pose = point_poses(model, q, self.section, self.fraction, self.offset)
        return to_tracker(pose, calibration)[..., :2].reshape(-1)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Pose:
    """One material point's pose `(x, z, theta)` (m, rad) in the tracker frame, at label
    `fraction` of `section` (default: the tip). Columns `<name>_x, <name>_z, <name>_theta`."""

    fraction: jax.Array = 1.0
    section: int = dataclasses.field(default=-1, metadata={"static": True})
    name: str = dataclasses.field(default="tip", metadata={"static": True})

    def size(self, n_sections):
        return 3

    def names(self, n_sections):
        return [f"{self.name}_{axis}" for axis in ("x", "z", "theta")]

    def measure(self, model, q, calibration):
        section = self.section % model.n_sections
        fraction = jnp.asarray(self.fraction, q.dtype)
        return to_tracker(point_poses(model, q, section, fraction, jnp.zeros(2, q.dtype)), calibration)


def point_poses(model, q, section, fraction, offset):
    """Poses of material points in the arm's frame.

    **Arguments:** `q` `(2N,)`; `section` int or tuple of ints (0-based); `fraction`
    labels in [0, 1], shape `(M,)` (or scalar); `offset` `(M, 2)` (or `(2,)`) m, `(along,
    normal)` in the backbone frame at the point.

    **Returns:** `(M, 3)` (or `(3,)`): `x, z` m and the tangent angle `theta` rad.
    """
    if not isinstance(model, PCC):
        raise ValueError(  # noqa: TRY004 (the CLI reports ValueError as bad input)
            f"observations need PCC kinematics (a continuous backbone), got {type(model).__name__}"
        )
    section = jnp.asarray(section)
    d, kappa = model.split(q)
    theta0, _, _ = model.section_frames(q)
    fraction = jnp.asarray(fraction, q.dtype)
    point = model._points(q, section, fraction)
    theta = theta0[section] + kappa[section] * d[section] * fraction
    c, s = jnp.cos(theta), jnp.sin(theta)
    x = point[..., 0] + c * offset[..., 0] - s * offset[..., 1]
    z = point[..., 1] + s * offset[..., 0] + c * offset[..., 1]
    return jnp.stack([x, z, theta], axis=-1)


def to_tracker(pose, calibration):
    """Poses `(..., 3)` of the arm's frame in the tracker frame (`Calibration`)."""
    if calibration is None:
        return pose
    c, s = jnp.cos(calibration.angle), jnp.sin(calibration.angle)
    x, z, theta = pose[..., 0], pose[..., 1], pose[..., 2]
    return jnp.stack(
        [calibration.base[0] + c * x - s * z, calibration.base[1] + s * x + c * z, theta + calibration.angle],
        axis=-1,
    )


def observe(model, q, sensors, calibration=None):
    """`y = h(q, calibration)`: the sensors' readings, concatenated, `(K,)`.

    **Arguments:** `q` `(2N,)`; `sensors` a tuple of `Joints`, `Markers`, `Pose`;
    `calibration`: a `Calibration` (None: the identity).
    """
    return jnp.concatenate([jnp.atleast_1d(sensor.measure(model, q, calibration)) for sensor in sensors])


def observation_names(sensors, n_sections):
    """Column names of `observe`'s entries, in order (`m1_x, m1_z, ..., tip_x, ...`)."""
    return [name for sensor in sensors for name in sensor.names(n_sections)]


def states_at(t, t0, dt, q, qd):
    """Joint vectors at times `t` `(F,)` s from states saved every `dt` s from `t0`: cubic
    Hermite interpolation of `q` `(L, 2N)` with its rates `qd` `(L, 2N)` (fourth-order
    accurate, differentiable in `t`, so in a delay `t - delay`); end values held outside.

    **Returns:** `(F, 2N)`.
    """
    position = jnp.clip((t - t0) / dt, 0.0, q.shape[0] - 1)
    k = jnp.clip(jnp.floor(position).astype(jnp.int32), 0, q.shape[0] - 2)
    u = (position - k).astype(q.dtype)[:, None]
    h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
    h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
    return h00 * q[k] + h10 * dt * qd[k] + h01 * q[k + 1] + h11 * dt * qd[k + 1]


def coordinate_sections(sensors, n_sections):
    """The last section whose joints each observed coordinate depends on, `(K,)` ints
    (-1: none, the base). A marker at fraction 0 of section i > 1 sits at the end of
    section i - 1 (its offset is in that end's frame too)."""
    out = []
    for sensor in sensors:
        if isinstance(sensor, Joints):
            out += list(range(n_sections)) * 2
        elif isinstance(sensor, Markers):
            for i, lam in zip(sensor.section, np.asarray(sensor.fraction)):
                out += [i - 1 if lam == 0.0 else i] * 2
        else:  # a Pose
            i = sensor.section % n_sections
            out += [i - 1 if float(sensor.fraction) == 0.0 else i] * 3
    return np.asarray(out, int)


def coordinates_by_section(sensors, n_sections):
    """Observed coordinates that depend on each section's joints and none beyond, `(N,)`."""
    sections = coordinate_sections(sensors, n_sections)
    return np.bincount(sections[sections >= 0], minlength=n_sections)


def check_coverage(sensors, n_sections, where=""):
    """Raise `ValueError` unless the sensors can determine every joint: the coordinates on
    sections i..N (the only ones that depend on their 2 (N - i + 1) joints) must be at
    least as many, i.e. one marker (2 coordinates) per section, counted from the tip."""
    for sensor in sensors:
        if isinstance(sensor, Markers) and any(i >= n_sections for i in sensor.section):
            bad = next(m for m, i in enumerate(sensor.section, start=1) if i >= n_sections)
            raise ValueError(
                f"{where}marker m{bad} is on section {sensor.section[bad - 1] + 1}, "
                f"but the arm has {n_sections} sections"
            )
    counts = coordinates_by_section(sensors, n_sections)
    for i in range(n_sections):
        have, need = int(counts[i:].sum()), 2 * (n_sections - i)
        if have < need:
            raise ValueError(
                f"{where}too few markers for {n_sections} sections: each section needs one marker "
                f"(2 coordinates for its length and curvature) on it or beyond it; sections {i + 1}..{n_sections} "
                f"carry {have} observed coordinates for their {need} joints (markers per section from the "
                f"base: {(counts // 2).tolist()})"
            )
