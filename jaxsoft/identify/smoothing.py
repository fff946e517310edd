"""Savitzky-Golay smoothing and differentiation of logged joints, and noise estimates.

`scipy.signal.savgol_filter` (scipy comes with jax) with `mode="interp"`: interior samples
use the centred filter, the first and last `window // 2` samples the polynomial fitted to
the first (last) window. `scipy.signal` is imported on first use: it takes 1.6 s, a third
of `import jaxsoft`, which `simulate` and `montecarlo` never need.
"""

from __future__ import annotations

import numpy as np


def smoothing_window(dt, window_s):
    """Odd window (samples) spanning about `window_s` seconds, at least 7."""
    window = max(7, round(window_s / dt))
    return window + 1 - window % 2


def savgol(x, window, order, deriv=0, dt=1.0):
    """Savitzky-Golay smoothing (`deriv = 0`) or `deriv`-th derivative of `x` `(T, C)` along
    time, sampled every `dt` s; same shape."""
    x = np.asarray(x, dtype=float)
    if window % 2 == 0 or window <= order or x.shape[0] < window:
        raise ValueError(
            f"Savitzky-Golay: need an odd window > order {order} and <= {x.shape[0]} samples, got {window}"
        )
    from scipy.signal import savgol_filter

    return savgol_filter(x, window, order, deriv=deriv, delta=dt, axis=0, mode="interp")


def smoothed_states(q, dt, window_s=0.05, order=4):
    """`(q, qd, qdd)` smoothed and differentiated, each `(T, 2N)`."""
    window = smoothing_window(dt, window_s)
    window = min(window, q.shape[0] - 1 + q.shape[0] % 2)
    order = min(order, window - 2)
    return tuple(savgol(q, window, order, deriv, dt) for deriv in range(3))


def estimate_noise(q, dt, window_s=0.05, order=4):
    """Per-channel noise std `(2N,)` from the residual of Savitzky-Golay smoothing
    (divided by `sqrt(1 - c_0)`, the share of white noise the smoother leaves)."""
    window = smoothing_window(dt, window_s)
    order = min(order, window - 2)
    smooth = savgol(q, window, order, 0, dt)
    half = window // 2
    from scipy.signal import savgol_coeffs

    centre = savgol_coeffs(window, order)[half]
    return np.std((q - smooth)[half:-half], axis=0) / np.sqrt(1.0 - centre)


def bridged(q, t):
    """`q` `(F, C)` at times `t` with its NaN entries (occluded frames) linearly interpolated."""
    q = np.asarray(q, float).copy()
    for j in range(q.shape[1]):
        bad = ~np.isfinite(q[:, j])
        if bad.all():
            raise ValueError("the kinematic inversion gave no finite joint values (every frame occluded?)")
        q[bad, j] = np.interp(t[bad], t[~bad], q[~bad, j])
    return q
