"""Plausibility of a log before any work: values far from what its units and its
sidecar's masses make plausible point to a unit mistake (a log in mm labelled m).

`check_log` raises `PlausibilityError` on clear mistakes and returns warnings for values
that are merely unusual. Thresholds are generous: a real soft arm is far inside them.
"""

from __future__ import annotations

import numpy as np

from jaxsoft.io import LogError

MAX_LENGTH_M = 10.0
# Mean length / rest length beyond this factor (either way) is a unit mistake.
MAX_REST_RATIO = 30.0
# Bend angle kappa d per section (rad) beyond two full turns.
MAX_BEND_RAD = 4 * np.pi
# Section mass per metre (kg/m) outside this range: thinner than a fibre, denser than a steel bar.
LINEAR_DENSITY_KG_M = (1e-4, 1e3)
# Forces beyond this multiple of the arm's weight (N; N m^2 with the length squared).
MAX_FORCE_PER_WEIGHT = 1e4


class PlausibilityError(LogError):
    """A log's values point to a unit mistake; the message names the likely one."""


def _unit_factor(ratio):
    """The power of ten (10, 100, 1000) closest to `ratio` in log scale, as a unit pair."""
    exponent = int(np.clip(np.round(np.log10(ratio)), 1, 3))
    return {1: "dm", 2: "cm", 3: "mm"}[exponent]


def check_log(log, rest_length=None, max_length_m=MAX_LENGTH_M):
    """Check a `Log`'s lengths, curvatures and forces against its units and sidecar masses.

    **Arguments:**
    - `log`: a `jaxsoft.io.Log` (SI units after loading).
    - `rest_length`: expected rest lengths `(N,)` m (e.g. a job's `init`), or None.
    - `max_length_m`: longest plausible section, m.

    **Returns:** a list of warning strings (empty when everything is plausible).
    **Raises:** `PlausibilityError` for lengths above `max_length_m`, a mean length more than
    `MAX_REST_RATIO` times off the rest lengths, or bend angles above `MAX_BEND_RAD`.
    """
    n, source = log.n_sections, log.meta.get("_sidecar", log.source)
    d, kappa = np.asarray(log.q[:, :n]), np.asarray(log.q[:, n:])
    longest = float(np.max(d))
    hint = 'set the sidecar\'s units (e.g. "units": {"d": "mm", "kappa": "1/mm"}) or convert the log to SI'
    if longest > max_length_m:
        unit = _unit_factor(longest / 0.5)  # a soft-arm section is about 0.1-1 m
        raise PlausibilityError(
            f"{log.source}: section lengths up to {longest:.4g} m (above {max_length_m:g} m): a log in "
            f"{unit} labelled m? ({source}: {hint})"
        )
    d_mean = np.mean(d, axis=0)
    if rest_length is not None:
        ratio = d_mean / np.broadcast_to(np.asarray(rest_length, float), d_mean.shape)
        worst = float(ratio[np.argmax(np.abs(np.log(ratio)))])
        if not 1 / MAX_REST_RATIO <= worst <= MAX_REST_RATIO:
            unit = _unit_factor(max(worst, 1 / worst))
            if worst > 1:
                which = f"the log in {unit} labelled m? ({hint})"
            else:
                which = f"the rest lengths in {unit} given as m? (rest_length is in m)"
            raise PlausibilityError(
                f"{log.source}: mean section lengths are {worst:.3g} x the rest lengths "
                f"{np.asarray(rest_length).tolist()} m: {which}"
            )
    bend = float(np.max(np.abs(kappa * d)))
    if bend > MAX_BEND_RAD:
        raise PlausibilityError(
            f"{log.source}: bend angles kappa d up to {bend:.4g} rad per section (more than two turns): "
            f"curvatures and lengths in different units (lengths in mm labelled m, or curvatures in 1/mm "
            f"labelled 1/m)? ({hint})"
        )
    warnings = []
    mass = log.mass
    if mass is not None:
        density = np.asarray(mass, float) / d_mean
        low, high = LINEAR_DENSITY_KG_M
        if np.any(density < low) or np.any(density > high):
            guess = "g labelled kg" if np.any(density > high) else "lengths in mm labelled m, or mass in t"
            warnings.append(
                f"{log.source}: section masses per metre {np.round(density, 6).tolist()} kg/m are outside "
                f"[{low:g}, {high:g}] kg/m: {guess}? (sidecar section_mass_kg is in kg)"
            )
        gravity = log.gravity
        if gravity:
            weight, length = float(np.sum(mass)) * abs(gravity), float(np.sum(d_mean))
            force = float(np.max(np.abs(log.tau[:, :n])))
            moment = float(np.max(np.abs(log.tau[:, n:])))
            if force > MAX_FORCE_PER_WEIGHT * weight or moment > MAX_FORCE_PER_WEIGHT * weight * length**2:
                warnings.append(
                    f"{log.source}: inputs up to {force:.4g} N (lengths) and {moment:.4g} N m^2 (curvatures) "
                    f"exceed {MAX_FORCE_PER_WEIGHT:g} x the arm's weight ({weight:.4g} N): inputs in mN or "
                    "N mm^2 labelled SI, or masses too small?"
                )
    return warnings
