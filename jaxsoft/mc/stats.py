"""Streamed statistics over rollouts, in fixed memory and independent of the chunking.

Samples arrive in *units* of `batch_size` consecutive samples (unit u holds samples
`[u B, (u + 1) B)`). Per unit, on the host in float64:
- count, mean and sum of squared deviations (two-pass), merged with Chan et al.'s
  parallel formula along a fixed binary tree over unit indices (`Tree`), so the result
  is bitwise the same whatever the chunk size, device count or process count;
- per time and channel, a histogram over fixed edges (`n_bins` bins on `[lo, hi]` plus
  an underflow and an overflow bin), and the exact min and max: integer counts and
  extrema combine exactly in any order.

Quantiles come from the histogram: the cumulative count is interpolated linearly inside
the bin holding rank `q n`, with the exact min and max as the outer edges of the
under- and overflow bins. The estimate lies in the same bin as the sample quantile
`x_(ceil(q n))`, so inside `[lo, hi]` its error is at most one bin width
`(hi - lo) / n_bins`.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class Moments:
    """Count `n` (int), `mean` and `m2` (sum of squared deviations), shape `(T, C)`."""

    n: int
    mean: np.ndarray
    m2: np.ndarray

    @classmethod
    def of(cls, x):
        """Moments of samples `x` `(b, T, C)` (float64, two-pass)."""
        n = x.shape[0]
        if n == 0:
            return cls(0, np.zeros(x.shape[1:]), np.zeros(x.shape[1:]))
        mean = x.sum(axis=0) / n
        return cls(n, mean, ((x - mean) ** 2).sum(axis=0))

    def merge(self, other):
        """Chan, Golub and LeVeque's pairwise update (self holds the earlier samples)."""
        if other.n == 0:
            return self
        if self.n == 0:
            return other
        n = self.n + other.n
        delta = other.mean - self.mean
        mean = self.mean + delta * (other.n / n)
        m2 = self.m2 + other.m2 + delta**2 * (self.n * other.n / n)
        return Moments(n, mean, m2)


class Tree:
    """Moments merged along the binary tree over unit indices: node `(level, start)`
    covers units `[start, start + 2^level)` and is merged with its sibling as soon as both
    are known. `push` units (or nodes) in increasing order; `stack` holds disjoint nodes."""

    def __init__(self, stack=()):
        self.stack = list(stack)  # [(level, start, Moments)]

    def push(self, level, start, moments):
        while self.stack:
            top_level, top_start, top = self.stack[-1]
            siblings = (
                top_level == level and top_start % (2 << level) == 0 and top_start + (1 << level) == start
            )
            if not siblings:
                break
            self.stack.pop()
            level, start, moments = level + 1, top_start, top.merge(moments)
        self.stack.append((level, start, moments))

    def total(self, shape):
        total = Moments(0, np.zeros(shape), np.zeros(shape))
        for _, _, moments in self.stack:
            total = total.merge(moments)
        return total

    def to_arrays(self, shape):
        """`(meta (S, 3) int64 [level, start, n], mean (S, T, C), m2 (S, T, C))`."""
        meta = np.array([(lv, st, m.n) for lv, st, m in self.stack], np.int64).reshape(-1, 3)
        mean = np.stack([m.mean for _, _, m in self.stack]) if self.stack else np.zeros((0, *shape))
        m2 = np.stack([m.m2 for _, _, m in self.stack]) if self.stack else np.zeros((0, *shape))
        return meta, mean, m2

    @classmethod
    def from_arrays(cls, meta, mean, m2):
        return cls(
            [(int(lv), int(st), Moments(int(n), mean[i], m2[i])) for i, (lv, st, n) in enumerate(meta)]
        )


def histogram_edges(x, n_bins):
    """Edges `(lo, hi)` `(T, C)` from pilot samples `x` `(b, T, C)`: their range widened by a
    quarter on each side (a constant channel gets a small range around its value)."""
    if x.shape[0] == 0:
        return np.full(x.shape[1:], -1.0), np.full(x.shape[1:], 1.0)
    lo, hi = x.min(axis=0), x.max(axis=0)
    span = hi - lo
    span = np.where(span > 0, span, np.maximum(1e-3 * np.abs(lo), 1e-9))
    return lo - 0.25 * span, hi + 0.25 * span


def bin_counts(x, lo, hi, n_bins):
    """Counts `(T, C, n_bins + 2)` int64 of samples `x` `(b, T, C)`: bin 0 holds `x < lo`,
    bin `n_bins + 1` holds `x >= hi`."""
    _b, T, C = x.shape
    width = (hi - lo) / n_bins
    # Clip before the cast: far outliers would overflow int64.
    index = np.floor(np.clip((x - lo) / width, -1.0, n_bins)).astype(np.int64) + 1
    flat = (np.arange(T * C, dtype=np.int64).reshape(T, C) * (n_bins + 2) + index).ravel()
    return np.bincount(flat, minlength=T * C * (n_bins + 2)).reshape(T, C, n_bins + 2)


def quantiles_from_histogram(counts, lo, hi, vmin, vmax, quantiles):
    """Quantile estimates `(len(quantiles), T, C)` from histogram `counts` `(T, C, K + 2)`
    with edges `lo`, `hi` and exact extrema `vmin`, `vmax` (see the module docstring)."""
    n_bins = counts.shape[-1] - 2
    frac = np.arange(n_bins + 1) / n_bins
    inner = lo[..., None] + (hi - lo)[..., None] * frac  # (T, C, K + 1)
    edges = np.concatenate([np.minimum(vmin, lo)[..., None], inner, np.maximum(vmax, hi)[..., None]], axis=-1)
    cum = np.cumsum(counts, axis=-1)
    n = cum[..., -1]
    out = np.full((len(quantiles),) + counts.shape[:2], np.nan)
    for k, q in enumerate(quantiles):
        rank = q * n
        # First bin whose cumulative count reaches the rank (at least one sample in it).
        j = np.argmax(cum >= np.maximum(rank, 1e-300)[..., None], axis=-1)
        below = np.where(j > 0, np.take_along_axis(cum, np.maximum(j - 1, 0)[..., None], -1)[..., 0], 0)
        in_bin = np.take_along_axis(counts, j[..., None], -1)[..., 0]
        left = np.take_along_axis(edges, j[..., None], -1)[..., 0]
        right = np.take_along_axis(edges, (j + 1)[..., None], -1)[..., 0]
        t = np.clip((rank - below) / np.maximum(in_bin, 1), 0.0, 1.0)
        value = left + t * (right - left)
        out[k] = np.clip(np.where(n > 0, value, np.nan), vmin, vmax)
    return out


BLOCK = 128  # samples per float64 reduction block in `Accumulator.add`
# The record of each listed failed sample, one array per item (see `Accumulator`).
_FAILED = ("failed", "failed_code", "failed_step", "failed_time")


class Accumulator:
    """Everything streamed so far over samples `x` `(b, T, C)`: the moments tree, the
    histogram on edges `lo`, `hi` `(T, C)`, exact extrema (over successful rollouts), the
    count of each status code and the first `n_listed` failed samples: their indices
    `failed`, codes `failed_code`, first failed steps `failed_step` (int64) and times
    `failed_time` (s, float64), in sample order."""

    def __init__(self, lo, hi, n_bins, n_codes, n_listed=20):
        self.lo, self.hi, self.n_bins, self.n_listed = lo, hi, n_bins, n_listed
        self.tree = Tree()
        self.counts = np.zeros(lo.shape + (n_bins + 2,), np.int64)
        self.vmin, self.vmax = np.full(lo.shape, np.inf), np.full(lo.shape, -np.inf)
        self.codes = np.zeros(n_codes, np.int64)
        self.failed = self.failed_code = self.failed_step = np.zeros(0, np.int64)
        self.failed_time = np.zeros(0, np.float64)

    def add(self, unit, index, x, code, ok_code=0, step=None, time=None):
        """Unit `unit`: samples `index` `(b,)`, values `x` `(b, T, C)` (any float dtype), status
        `code` `(b,)`, first failed `step` and its `time` `(b,)` (default -1 and NaN). The
        successful samples are converted to float64 and reduced `BLOCK` at a time (their
        moments merged in order), so host memory does not grow with `b`."""
        ok = code == ok_code
        moments = None
        for start in range(0, max(x.shape[0], 1), BLOCK):
            block = x[start : start + BLOCK][ok[start : start + BLOCK]].astype(np.float64)
            part = Moments.of(block)
            moments = part if moments is None else moments.merge(part)
            self.counts += bin_counts(block, self.lo, self.hi, self.n_bins)
            if block.shape[0]:
                self.vmin = np.minimum(self.vmin, block.min(axis=0))
                self.vmax = np.maximum(self.vmax, block.max(axis=0))
        self.tree.push(0, unit, moments)
        self.codes += np.bincount(code, minlength=len(self.codes))[: len(self.codes)]
        step = np.full(code.shape, -1) if step is None else step
        time = np.full(code.shape, np.nan) if time is None else time
        for name, new in zip(_FAILED, (index, code, step, time)):
            old = getattr(self, name)
            setattr(
                self, name, np.concatenate([old, np.asarray(new)[~ok].astype(old.dtype)])[: self.n_listed]
            )

    _ARRAYS = ("lo", "hi", "counts", "vmin", "vmax", "codes", *_FAILED)

    def state(self):
        """The accumulator as a dict of arrays (for checkpoints)."""
        meta, mean, m2 = self.tree.to_arrays(self.lo.shape)
        return {name: getattr(self, name) for name in self._ARRAYS} | {
            "tree_meta": meta,
            "tree_mean": mean,
            "tree_m2": m2,
        }

    @classmethod
    def from_state(cls, arrays, n_listed=20):
        """The accumulator of `state()`; `ValueError` naming what is missing otherwise."""
        missing = [name for name in (*cls._ARRAYS, "tree_meta", "tree_mean", "tree_m2") if name not in arrays]
        if missing:
            raise ValueError(f"the saved state lacks {', '.join(missing)}")
        acc = cls(arrays["lo"], arrays["hi"], arrays["counts"].shape[-1] - 2, len(arrays["codes"]), n_listed)
        for name in cls._ARRAYS:
            setattr(acc, name, arrays[name])
        acc.tree = Tree.from_arrays(arrays["tree_meta"], arrays["tree_mean"], arrays["tree_m2"])
        return acc

    def combined(self, gather, n_processes):
        """All processes' accumulators merged, in process order (their units are
        contiguous and increasing): `gather(array)` stacks every process's array."""
        if n_processes == 1:
            return self
        meta, mean, m2 = self.tree.to_arrays(self.lo.shape)
        sizes = gather(np.array([meta.shape[0]], np.int64))[:, 0]
        pad = int(sizes.max()) - meta.shape[0]
        padded = [np.concatenate([a, np.zeros((pad,) + a.shape[1:], a.dtype)]) for a in (meta, mean, m2)]
        all_meta, all_mean, all_m2 = (gather(a) for a in padded)
        out = Accumulator(self.lo, self.hi, self.n_bins, len(self.codes), self.n_listed)
        for p, size in enumerate(sizes):
            for i in range(int(size)):
                level, start, n = (int(v) for v in all_meta[p, i])
                out.tree.push(level, start, Moments(n, all_mean[p, i], all_m2[p, i]))
        out.counts = gather(self.counts).sum(axis=0)
        out.vmin, out.vmax = gather(self.vmin).min(axis=0), gather(self.vmax).max(axis=0)
        out.codes = gather(self.codes).sum(axis=0)
        pad = self.n_listed - len(self.failed)
        listed = [
            gather(np.concatenate([a, np.full(pad, -1, a.dtype)])).ravel()
            for a in (getattr(self, name) for name in _FAILED)
        ]
        keep = listed[0] >= 0
        order = np.argsort(listed[0][keep], kind="stable")[: self.n_listed]
        for name, values in zip(_FAILED, listed):
            setattr(out, name, values[keep][order])
        return out
