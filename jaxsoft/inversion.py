"""Kinematic inversion: joint vectors `q` per frame from marker or pose observations.

Per frame, damped Gauss-Newton on the weighted reprojection residuals `(h(q) - y) / std`
(`jaxsoft.observe.observe`), with NaN observations (occluded markers) given zero weight.
The frames are split into contiguous runs solved side by side (a `vmap` of `lax.scan`s):
a run starts cold from `q0` on its first frame whose observations cover every section
(`covered`: not on a frame occlusions leave undetermined; staged section by section,
`cold_stages`), then every frame from its predecessor's solution (a few steps, for
continuous motion). The normal equations are solved by an unrolled LDL^T
(`jaxsoft.linalg.solve_spd_unrolled`, which XLA vectorises across frames), with a tiny
Levenberg term so that a frame whose markers are all occluded keeps its start. Exact at
zero curvature (the kinematics are). `Inversion.determined` says which frames the
observations determine (`MAX_CONDITION`).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.linalg import solve_spd_unrolled
from jaxsoft.observe import Joints, Markers, check_coverage, coordinate_sections, observation_names, observe

# Levenberg term relative to the largest diagonal entry of J^T J: far below any
# well-posed frame's curvature, enough to keep an unobserved frame's solve finite.
LEVENBERG = 1e-12
# Gauss-Newton steps per frame; a cold start solves its frame this many times per stage.
WARM_ITERATIONS, STAGE_REPEATS = 4, 3
# Runs of frames solved side by side: XLA vectorises across them.
DEFAULT_CHUNKS = 64
# Frames whose weighted Jacobian is worse conditioned than this are not determined.
MAX_CONDITION = 1e8
# Frames whose RMS weighted residual (noise stds) is above this are not determined: the
# solve stopped away from the markers (a wrong branch after an occlusion).
MAX_MISFIT = 10.0
# Marquardt damping (relative to diag(J^T J)): its start and range.
START_DAMPING, MIN_DAMPING, MAX_DAMPING = 1e-3, 1e-9, 1e9
# A length step never shrinks a section below this fraction of its current length.
MIN_LENGTH_RATIO = 0.5


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Inversion:
    """Result of `invert_markers`: `q` `(F, 2N)` m and 1/m; `residual` `(F, K)` the
    reprojection errors `h(q) - y` (tracker units, NaN where not observed); `cond` `(F,)`
    the condition number of the weighted Jacobian at the solution (inf where it is rank
    deficient, e.g. a frame with too many occluded markers); `misfit` `(F,)` the RMS of
    the weighted residuals over the seen coordinates (noise stds; 0 where none is seen)."""

    q: jax.Array
    residual: jax.Array
    cond: jax.Array
    misfit: jax.Array

    def determined(self, max_condition=MAX_CONDITION, max_misfit=MAX_MISFIT):
        """`(F,)` bool: the frames whose joints the observations determine and the solve
        found (`cond` at most `max_condition`, `misfit` at most `max_misfit`)."""
        return (np.asarray(self.cond) <= max_condition) & (np.asarray(self.misfit) <= max_misfit)

    def determined_q(self, max_condition=MAX_CONDITION, max_misfit=MAX_MISFIT):
        """`(F, 2N)` `q` with NaN rows for the frames not `determined`."""
        keep = self.determined(max_condition, max_misfit)
        return np.where(keep[:, None], np.asarray(self.q), np.nan)


def invert_markers(
    model,
    y,
    sensors,
    q0,
    calibration=None,
    *,
    noise_std=None,
    iterations=WARM_ITERATIONS,
    warm_start=True,
    chunks=DEFAULT_CHUNKS,
):
    """Joint vectors per frame from observations.

    **Arguments:**
    - `y`: observations `(F, K)` in `observe`'s order (m, rad); NaN: not observed;
    - `sensors`: tuple of `Markers` / `Pose` (see `jaxsoft.observe`); `q0` `(2N,)`: the
      start (e.g. the rest lengths, zero curvature); `calibration`: a `Calibration`;
    - `noise_std`: `(K,)` measurement standard deviations (weights; default 1);
    - `iterations`: Gauss-Newton steps per frame (a cold start: `N * STAGE_REPEATS` times
      as many, see `cold_stages`);
    - `warm_start`: frames split into `chunks` contiguous runs solved side by side, each
      run's first frame from `q0` (cold), every later one from its predecessor's solution;
      `False`: every frame cold from `q0` (independent frames; slower).

    Raises `ValueError` when the sensors cannot determine every joint (too few markers
    for the sections: see `jaxsoft.observe.check_coverage`) or the shapes do not fit.

    **Returns:** `Inversion`.
    """
    n = model.n_sections
    if any(isinstance(sensor, Joints) for sensor in sensors):
        raise ValueError("invert_markers: the sensors observe q directly (Joints): nothing to invert")
    check_coverage(sensors, n)
    y = jnp.asarray(y)
    names = observation_names(sensors, n)
    if y.ndim != 2 or y.shape[1] != len(names) or y.shape[0] < 1:
        raise ValueError(
            f"invert_markers: expected observations (F, {len(names)}) for {names}, got {y.shape}"
        )
    q0 = jnp.asarray(q0, y.dtype)
    if q0.shape != (2 * n,):
        raise ValueError(f"invert_markers: q0 must have shape ({2 * n},), got {q0.shape}")
    std = jnp.ones(y.shape[1], y.dtype) if noise_std is None else jnp.asarray(noise_std, y.dtype)
    if std.shape != (y.shape[1],) or not bool(jnp.all(std > 0)):
        raise ValueError(f"invert_markers: noise_std must be {y.shape[1]} positive values, got {std}")
    chunks = y.shape[0] if not warm_start else max(1, min(int(chunks), y.shape[0]))
    sections = tuple(int(i) for i in coordinate_sections(sensors, n))
    seen = covered(np.isfinite(np.asarray(y)), sections, n)
    return _invert(
        model, sensors, calibration, y, std, q0, jnp.asarray(seen), int(iterations), chunks, sections
    )


def covered(seen, sections, n_sections):
    """`(F,)` bool: the frames whose seen coordinates `seen` `(F, K)` satisfy
    `check_coverage`'s count (sections i..N carry at least 2 (N - i + 1) of them), the
    coordinates' sections `sections` `(K,)` (`coordinate_sections`)."""
    sections = np.asarray(sections)
    counts = np.stack([(seen & (sections == i)).sum(axis=1) for i in range(n_sections)], axis=1)
    beyond = np.cumsum(counts[:, ::-1], axis=1)[:, ::-1]  # coordinates on sections i..N
    return np.all(beyond >= 2 * (n_sections - np.arange(n_sections)), axis=1)


@functools.partial(jax.jit, static_argnums=(0, 7, 8, 9))
def _invert(model, sensors, calibration, y, std, q0, seen, iterations, chunks, sections):
    """Runs of frames side by side (a vmap of scans); see `invert_markers`."""
    weight = jnp.where(jnp.isfinite(y), 1.0 / std, 0.0)
    y = jnp.where(jnp.isfinite(y), y, 0.0)
    F = y.shape[0]
    length = -(-F // chunks)
    pad = chunks * length - F  # the last run repeats the last frame

    def runs(x):
        return jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]).reshape(chunks, length, -1)

    # A cold start: the run's first frame, seen section by section (see `cold_stages`).
    stages = jnp.asarray(cold_stages(sections, model.n_sections), weight.dtype)

    def frame(q, data):
        q = gauss_newton(model, sensors, calibration, data[0], data[1], q, iterations)
        return q, q

    def run(y_run, w_run, seen_run):
        first = jnp.argmax(seen_run[:, 0])  # the cold start solves the run's first covered frame
        y_all = jnp.concatenate([jnp.repeat(y_run[first][None], stages.shape[0], axis=0), y_run])
        w_all = jnp.concatenate([w_run[first][None] * stages, w_run])
        return jax.lax.scan(frame, q0, (y_all, w_all))[1][stages.shape[0] :]

    q = jax.vmap(run)(runs(y), runs(weight), runs(seen[:, None])).reshape(chunks * length, -1)[:F]
    h = jax.vmap(lambda q_: observe(model, q_, sensors, calibration))(q)
    residual = jnp.where(weight > 0, h - y, jnp.nan)
    eig = jnp.linalg.eigvalsh(weighted_gram(model, sensors, calibration, q, weight))
    cond = jnp.where(eig[:, 0] > 0, jnp.sqrt(eig[:, -1] / jnp.where(eig[:, 0] > 0, eig[:, 0], 1.0)), jnp.inf)
    seen = weight > 0
    misfit = jnp.sqrt(
        jnp.sum(jnp.where(seen, (h - y) * weight, 0.0) ** 2, axis=1) / jnp.maximum(jnp.sum(seen, axis=1), 1)
    )
    return Inversion(q, residual, cond, misfit)


def weighted_gram(model, sensors, calibration, q, weight):
    """`(F, 2N, 2N)`: `J^T W^2 J` per frame, `J` the Jacobian of the observations (`observe`)
    at the joints `q` `(F, 2N)` and `W` their weights `weight` `(F, K)` (1 / noise std, 0:
    not seen): the Gauss-Newton matrix of a frame's inversion."""
    J = jax.vmap(jax.jacfwd(lambda q_: observe(model, q_, sensors, calibration)))(q) * weight[:, :, None]
    return jnp.einsum("fki,fkj->fij", J, J)


@functools.partial(jax.jit, static_argnums=0)
def joint_noise_std(model, sensors, q, weight, calibration=None):
    """`(F, 2N)`: the std of each frame's inverted joints `q` `(F, 2N)` that the observation
    noise gives, to first order, `sqrt(diag((J^T W^2 J)^-1))` (`weighted_gram`, `weight`
    `(F, K)` 1 / noise std, 0: not seen); inf where a frame's seen observations do not
    determine its joints (condition number above `MAX_CONDITION`)."""
    gram = weighted_gram(model, sensors, calibration, jnp.asarray(q), jnp.asarray(weight))
    eig, vectors = jnp.linalg.eigh(gram)
    determined = eig[:, :1] > eig[:, -1:] / MAX_CONDITION**2
    variance = jnp.einsum("fij,fj->fi", vectors**2, 1.0 / jnp.where(determined, eig, 1.0))
    return jnp.where(determined, jnp.sqrt(variance), jnp.inf)


def cold_stages(sections, n_sections):
    """Masks `(n_sections * STAGE_REPEATS, K)` of a cold start: a frame solved `STAGE_REPEATS`
    times seeing only the coordinates of sections 1..k, for k = 1..N (`sections`:
    `coordinate_sections`), so that each bend is placed on the ones before it; all at once
    from straight can stop in a local minimum of a curled arm."""
    sections = np.asarray(sections)
    return np.stack([sections <= k for k in range(n_sections) for _ in range(STAGE_REPEATS)])


def gauss_newton(model, sensors, calibration, y, weight, q, iterations):
    """`iterations` damped Gauss-Newton (Levenberg-Marquardt) steps on
    `sum (weight (h(q) - y))^2` from `q` `(2N,)`: a step that raises the cost is refused
    and the damping raised tenfold, an accepted one lowers it tenfold (near the solution
    the steps are Gauss-Newton's); lengths stay positive (a step shrinks a section at most
    to `MIN_LENGTH_RATIO` of its length). **Returns:** `q` `(2N,)`."""
    n = model.n_sections

    def residual(x):
        return (observe(model, x, sensors, calibration) - y) * weight

    def step(_, carry):
        q_, damping = carry
        r, J = residual(q_), jax.jacfwd(residual)(q_)
        g, A = J.T @ r, J.T @ J
        floor = LEVENBERG * jnp.max(jnp.diagonal(A)) + jnp.finfo(q_.dtype).tiny
        rows = [
            [A[i, j] + (damping * A[i, i] + floor if i == j else 0.0) for j in range(2 * n)]
            for i in range(2 * n)
        ]
        trial = q_ - jnp.stack(solve_spd_unrolled(rows, [g[i] for i in range(2 * n)]))
        trial = jnp.concatenate([jnp.maximum(trial[:n], MIN_LENGTH_RATIO * q_[:n]), trial[n:]])
        better = jnp.sum(residual(trial) ** 2) < jnp.sum(r**2)
        damping = jnp.clip(jnp.where(better, damping * 0.1, damping * 10.0), MIN_DAMPING, MAX_DAMPING)
        return jnp.where(better, trial, q_), damping

    return jax.lax.fori_loop(0, iterations, step, (q, jnp.asarray(START_DAMPING, q.dtype)))[0]


def reprojection_rmse(inversion, sensors, n_sections):
    """Root-mean-square reprojection error per observed point over the frames where it was
    seen: `{"m1": m, ..., "tip": m, "tip_theta": rad}` (marker distances in m; NaN if a
    point was never seen)."""
    r = np.asarray(inversion.residual)
    names = observation_names(sensors, n_sections)
    out, column = {}, 0
    for sensor in sensors:
        width = sensor.size(n_sections)
        block = r[:, column : column + width]
        if isinstance(sensor, Markers):
            for m in range(width // 2):
                out[f"m{m + 1}"] = _rms(np.sum(block[:, 2 * m : 2 * m + 2] ** 2, axis=1))
        else:  # a Pose: its point's distance, then its angle
            out[sensor.name] = _rms(np.sum(block[:, :2] ** 2, axis=1))
            out[names[column + 2]] = _rms(block[:, 2] ** 2)
        column += width
    return out


def _rms(squares):
    seen = squares[np.isfinite(squares)]
    return float(np.sqrt(np.mean(seen))) if seen.size else float("nan")
