"""How well a fit reproduces its logs: NRMSE per channel, traces for plots."""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxsoft.integrate import status_message


@dataclasses.dataclass(frozen=True)
class Trace:
    """One log's measured and simulated joints for plots: `kind` (`fit`, `open_loop`,
    `holdout`, `validation`), `log` (its source), `t` `(T,)` s, `measured`, `simulated`
    `(T, 2N)` (NaN where a fit segment does not reach), `noise_std` `(2N,)`; for an
    experiment log, observations `(T, K)` and their coordinate `names` (`(K,)`, else None)."""

    kind: str
    log: str
    t: np.ndarray
    measured: np.ndarray
    simulated: np.ndarray
    noise_std: np.ndarray
    names: tuple | None = None


def rms(error):
    """Root-mean-square per channel of `error` `(T, C)`."""
    return np.sqrt(np.mean(error**2, axis=0))


def nrmse(measured, simulated):
    """Root-mean-square error per channel divided by the channel's standard deviation."""
    return rms(simulated - measured) / np.maximum(np.std(measured, axis=0), 1e-300)


def fit_traces(r, seg, logs, noise):
    """The multiple-shooting fit (weighted residuals `r` `(S, R)` of the segments `seg`)
    per log: `(metrics, traces)`, metrics with `rms_error` and `nrmse` per channel, traces
    full-length (NaN outside the segments)."""
    weight = np.asarray(seg.weight)
    q = np.asarray(seg.q)
    err = np.asarray(r).reshape(q.shape) / weight[:, None, :]
    out, traces = [], []
    for i, log in enumerate(logs):
        mine = np.asarray(seg.log_index) == i
        sim = np.full(log.q.shape, np.nan)
        for s in np.flatnonzero(mine):
            k = seg.start[s]
            sim[k : k + seg.length] = q[s] + err[s]
        traces.append(Trace("fit", log.source, log.t, log.q, sim, noise[i]))
        measured = q[mine].reshape(-1, q.shape[-1])
        simulated = measured + err[mine].reshape(-1, q.shape[-1])
        out.append(
            {
                "log": log.source,
                "rms_error": rms(simulated - measured).tolist(),
                "nrmse": nrmse(measured, simulated).tolist(),
            }
        )
    return out, traces


# A channel whose standard deviation is below this many noise stds has no motion to score.
MOTION_NOISE_RATIO = 2.0


def prediction_entry(kind, log, simulated, noise_std, status):
    """Metrics of one open-loop prediction (JSON-ready): per channel `rmse` (SI units),
    `rmse_over_noise`, `nrmse` (RMSE / the channel's std; null where the channel moves less
    than `MOTION_NOISE_RATIO` noise stds: `below_noise`), `nrmse_signal` (the same with the
    noise variance taken out of both, `noise_corrected_nrmse`), and for a failed rollout `ok`
    false and `failure` (when and why)."""
    ok = bool(np.all(np.isfinite(simulated)))
    noise_std = np.asarray(noise_std, float)
    below = np.std(log.q, axis=0) < MOTION_NOISE_RATIO * noise_std
    entry = {
        "kind": kind,
        "log": log.source,
        "start_s": float(log.t[0]),
        "duration_s": float(log.t[-1] - log.t[0]),
        "ok": ok,
        "below_noise": below.tolist(),
    }
    if not ok:
        reason = status_message(status) if int(status.code) else "the prediction is not finite"
        return entry | {
            "nrmse": None, "nrmse_signal": None, "rmse": None, "rmse_over_noise": None, "failure": reason,
        }  # fmt: skip
    error = rms(simulated - log.q)
    scores = nrmse(log.q, simulated)
    corrected = noise_corrected_nrmse(log.q, simulated, noise_std)
    return entry | {
        "nrmse": [None if b else float(v) for v, b in zip(scores, below)],
        "nrmse_signal": [None if b else float(v) for v, b in zip(corrected, below)],
        "rmse": error.tolist(),
        "rmse_over_noise": (error / noise_std).tolist(),
    }


def noise_corrected_nrmse(measured, simulated, noise_std):
    """NRMSE against the noise-free signal, estimated per channel: with `measured = signal +
    noise` (independent, std `noise_std`), `E rmse^2 = |simulated - signal|^2 + sigma^2` and
    `var(measured) = var(signal) + sigma^2`, so `sqrt((rmse^2 - sigma^2) / (var - sigma^2))`
    (negative differences clipped to 0). A perfect prediction scores about 0 where `nrmse`
    would score `sigma / std`."""
    sigma = np.asarray(noise_std, float)
    return noise_corrected_ratio(rms(simulated - measured) / sigma, np.std(measured, axis=0) / sigma)


def noise_corrected_ratio(rmse_over_noise, std_over_noise):
    """`noise_corrected_nrmse` from the RMSE and the channel's std, each over the noise std
    (arrays of one shape): `sqrt((e^2 - 1) / (s^2 - 1))`, clipped at 0."""
    error2 = np.maximum(np.asarray(rmse_over_noise, float) ** 2 - 1.0, 0.0)
    return np.sqrt(error2 / np.maximum(np.asarray(std_over_noise, float) ** 2 - 1.0, 1e-300))
