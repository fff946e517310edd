"""What the fitted data show of each stiffness and dashpot.

A stiffness or dashpot entry acts on one joint coordinate: `ke[j]` and the extension
dashpots on the length `d_j`, `kb[j]` and the bending dashpots on the curvature `kappa_j`.
Where that coordinate shows no signal above its noise in any fitted log, the data do not
determine the entry, whatever its interval says: the interval assumes that the model
explains the noise-level motion exactly, and a model error far below the noise then moves
the estimate far beyond it. (On a Cosserat rod's gravity sag, whose lengths show nothing,
the fit put ke 5-7 times too low with a relative std of 0.1-0.15.) A joint-space fit
judges its logs' fitted samples; a marker fit the joints inverted from its frames
(`observation_fit.unseen_in_markers`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxsoft.io import column_names

# A coordinate shows nothing for a fit below this ratio of its noise-free signal to its
# noise std. Measured on the fitted 70 % of the Cosserat logs: the gravity sag's lengths
# 0.10, 0.00, 0.26 (noise alone: the sample variance of 1400 samples scatters by 4 %, which
# shows as up to about 0.3); the free decay's, which determine ke within 2 %, 1.6-1.8.
SILENT_SIGNAL_RATIO = 0.5


class Unseen(NamedTuple):
    """A free entry the data do not show: its `label` (e.g. `ke[2]`), the joint `coordinate`
    it acts on (0-based, lengths first), whether it is seen by the coordinate's level about
    zero (`about_zero`) or its motion, and the largest signal / noise `ratio` over the logs."""

    label: str
    coordinate: int
    about_zero: bool
    ratio: float


def signal_over_noise(values, noise_std, about_zero=False):
    """`(C,)`: the noise-free signal's RMS over the noise std, per channel of `values`
    `(T, C)` (rows with NaN left out) with noise `noise_std` `(C,)`:
    `sqrt(max(s^2 / sigma^2 - 1, 0))`, with `s^2` the variance about the mean (motion), or
    about zero (`about_zero`: a level, which is what a stiffness without a rest value, such
    as `kb`, is seen by)."""
    values = np.asarray(values, float)
    values = values[np.all(np.isfinite(values), axis=1)]
    power = np.mean(values**2, axis=0) if about_zero else np.var(values, axis=0)
    return np.sqrt(np.maximum(power / np.asarray(noise_std, float) ** 2 - 1.0, 0.0))


def acted_on(name, free_names, n_sections):
    """`(channels, about_zero)` of the field `name`'s entries (one joint coordinate each,
    lengths first), or None: for a field that acts on every coordinate (`mass`, the scalars),
    for `rest_length` (a level, which a still coordinate shows too), for fields that are not
    `Params` fields (a marker fit's gains, lags, calibration), and for `ke` when the rest
    lengths are not free (the stretch's level then tells ke; with them free, only the motion
    does)."""
    n = n_sections
    if name == "kb":
        return np.arange(n, 2 * n), True
    if name == "ke":
        return (np.arange(n), False) if "rest_length" in free_names else None
    if name in ("damping", "loss_time"):
        return np.arange(2 * n), False
    return None


def unseen_entries(free, coordinates, noise):
    """`[Unseen]`: the free entries whose coordinate shows no signal above
    `SILENT_SIGNAL_RATIO` in any fitted log. `free`: a `FreeSet` or a marker fit's
    `ObservationFree`; `coordinates`: per log, the joint vectors it was fitted on `(T, 2N)`
    (the fitted samples only; NaN rows, e.g. frames the markers do not determine, are left
    out); `noise`: their noise std `(2N,)` per log."""
    labels = free.labels()
    out = []
    for name, part in free.slices().items():
        acts = acted_on(name, free.names, free.n_sections)
        if acts is None:
            continue
        channels, about_zero = acts
        ratio = np.max([signal_over_noise(q, sigma, about_zero) for q, sigma in zip(coordinates, noise)], 0)
        for label, channel in zip(labels[part], channels):
            if ratio[channel] < SILENT_SIGNAL_RATIO:
                out.append(Unseen(label, int(channel), about_zero, float(ratio[channel])))
    return out


def unseen_warnings(free, coordinates, noise):
    """Warnings (at most one) naming `unseen_entries`, their coordinates (a curvature both by
    its motion and by its level, when both kinds of entry are named on it) and what to do."""
    unseen = unseen_entries(free, coordinates, noise)
    if not unseen:
        return []
    names = column_names(free.n_sections)[1:]
    shown = {(u.coordinate, u.about_zero): u.ratio for u in unseen}
    coordinates = ", ".join(
        f"{names[channel]}{' level' if about_zero else ''} {ratio:.2f}"
        for (channel, about_zero), ratio in sorted(shown.items())
    )
    message = (
        f"{', '.join(u.label for u in unseen)} act on coordinates that show no signal above "
        f"their noise in the fitted data (signal / noise: {coordinates}; {SILENT_SIGNAL_RATIO:g} needed): "
        "the data do not determine them, and their intervals hold only if the model explains "
        "noise-level motion exactly; hold them (fixed), give priors, or fit a log that moves those coordinates"
    )
    return [message]
