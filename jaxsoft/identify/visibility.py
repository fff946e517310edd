"""What the fitted data show of each stiffness and dashpot.

A stiffness or dashpot entry acts on one joint coordinate: `ke[j]` and the extension
dashpots on the length `d_j`, `kb[j]` and the bending dashpots on the curvature `kappa_j`.
Where that coordinate shows no signal above its noise in any fitted log, the data do not
determine the entry, whatever its interval says: the interval assumes that the model
explains the noise-level motion exactly, and a model error far below the noise then moves
the estimate far beyond it. (On a Cosserat rod's gravity sag, whose lengths show nothing,
the fit put ke 5-7 times too low with a relative std of 0.1-0.15.)
"""

from __future__ import annotations

import numpy as np

from jaxsoft.io import column_names

# A coordinate shows nothing for a fit below this ratio of its noise-free signal to its
# noise std. Measured on the fitted 70 % of the Cosserat logs: the gravity sag's lengths
# 0.10, 0.00, 0.26 (noise alone: the sample variance of 1400 samples scatters by 4 %, which
# shows as up to about 0.3); the free decay's, which determine ke within 2 %, 1.6-1.8.
SILENT_SIGNAL_RATIO = 0.5


def signal_over_noise(values, noise_std, about_zero=False):
    """`(C,)`: the noise-free signal's RMS over the noise std, per channel of `values`
    `(T, C)` with noise `noise_std` `(C,)`: `sqrt(max(s^2 / sigma^2 - 1, 0))`, with `s^2`
    the variance about the mean (motion), or about zero (`about_zero`: a level, which is
    what a stiffness without a rest value, such as `kb`, is seen by)."""
    values = np.asarray(values, float)
    power = np.mean(values**2, axis=0) if about_zero else np.var(values, axis=0)
    return np.sqrt(np.maximum(power / np.asarray(noise_std, float) ** 2 - 1.0, 0.0))


def acted_on(name, free_names, n_sections):
    """`(channels, about_zero)` of the field `name`'s entries (one joint coordinate each,
    lengths first), or None: for a field that acts on every coordinate (`mass`, the scalars),
    for `rest_length` (a level, which a still coordinate shows too), and for `ke` when the
    rest lengths are not free (the stretch's level then tells ke; with them free, only the
    motion does)."""
    n = n_sections
    if name == "kb":
        return np.arange(n, 2 * n), True
    if name == "ke":
        return (np.arange(n), False) if "rest_length" in free_names else None
    if name in ("damping", "loss_time"):
        return np.arange(2 * n), False
    return None


def unseen_entries(free, logs, noise, stop):
    """`[(label, channel, ratio)]`: the free entries whose coordinate shows no signal above
    `SILENT_SIGNAL_RATIO` in any of `logs` (their first `stop` samples, the fitted part;
    `noise`: `(2N,)` per log), with the largest ratio over the logs."""
    labels = free.labels()
    out = []
    for name, part in free.slices().items():
        acts = acted_on(name, free.names, free.n_sections)
        if acts is None:
            continue
        channels, about_zero = acts
        ratio = np.max(
            [signal_over_noise(log.q[:stop], sigma, about_zero) for log, sigma in zip(logs, noise)], 0
        )
        for label, channel in zip(labels[part], channels):
            if ratio[channel] < SILENT_SIGNAL_RATIO:
                out.append((label, int(channel), float(ratio[channel])))
    return out


def unseen_warnings(free, logs, noise, stop):
    """Warnings (at most one) naming `unseen_entries`, their coordinates and what to do."""
    unseen = unseen_entries(free, logs, noise, stop)
    if not unseen:
        return []
    names = column_names(free.n_sections)[1:]
    shown = {channel: ratio for _, channel, ratio in unseen}
    coordinates = ", ".join(f"{names[channel]} {ratio:.2f}" for channel, ratio in sorted(shown.items()))
    message = (
        f"{', '.join(label for label, _, _ in unseen)} act on coordinates that show no signal above "
        f"their noise in the fitted data (signal / noise: {coordinates}; {SILENT_SIGNAL_RATIO:g} needed): "
        "the data do not determine them, and their intervals hold only if the model explains "
        "noise-level motion exactly; hold them (fixed), give priors, or fit a log that moves those coordinates"
    )
    return [message]
