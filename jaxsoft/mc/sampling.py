"""Distributions of parameters, initial states and inputs for Monte-Carlo runs.

Every draw takes its own key: sample `i` uses `jax.random.fold_in(key, i)`, and each
quantity folds in a fixed tag, so samples never depend on the chunking or the devices.

Fitted covariance files (`Posterior.load`): JSON with
- `free`: names of the free entries, `"field"` (every entry of a `Params` field) or
  `"field[i]"` (entry i, zero-based), e.g. `["kb[0]", "kb[1]", "ke"]`; a whole-field name
  stands for all its entries, in order;
- `estimate`: the estimate of the free entries, in `space` (one number per entry);
- `covariance`: its covariance, square, same order and space;
- `space`: `"log"` (natural log of the physical value, the default) or `"linear"`;
- optionally `params`: the fitted `Params` fields (`{"kb": [...], ...}`), used as the base
  for the entries that are not free.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.params import _FIELDS, Params

# Fixed tags folded into a sample's key, one per drawn quantity.
_TAGS = {name: i for i, name in enumerate(_FIELDS)} | {"posterior": 50, "q0": 100, "qd0": 101, "inputs": 102}


def _base(value, base, what):
    if value is None:
        if base is None:
            raise ValueError(f"{what}: no value given and no base value to default to")
        return base
    return value


@dataclasses.dataclass(frozen=True)
class Fixed:
    """Always `value` (default: the base value)."""

    value: object = None

    def sample(self, key, base, dtype):
        return jnp.broadcast_to(jnp.asarray(_base(self.value, base, "Fixed"), dtype), np.shape(base))


@dataclasses.dataclass(frozen=True)
class Normal:
    """Independent normal entries: `mean` (default: the base value) and standard deviation `std`."""

    std: object
    mean: object = None

    def sample(self, key, base, dtype):
        mean = jnp.asarray(_base(self.mean, base, "Normal.mean"), dtype)
        return mean + jnp.asarray(self.std, dtype) * jax.random.normal(key, np.shape(base), dtype)


@dataclasses.dataclass(frozen=True)
class LogNormal:
    """`median * exp(sigma * z)`, z standard normal: `sigma` is the standard deviation of
    the log (0.1 is about 10 % spread); `median` defaults to the base value."""

    sigma: object
    median: object = None

    def sample(self, key, base, dtype):
        median = jnp.asarray(_base(self.median, base, "LogNormal.median"), dtype)
        return median * jnp.exp(jnp.asarray(self.sigma, dtype) * jax.random.normal(key, np.shape(base), dtype))


@dataclasses.dataclass(frozen=True)
class Uniform:
    """Independent uniform entries on `[low, high)`."""

    low: object
    high: object

    def sample(self, key, base, dtype):
        low, high = jnp.asarray(self.low, dtype), jnp.asarray(self.high, dtype)
        return low + (high - low) * jax.random.uniform(key, np.shape(base), dtype)


DISTRIBUTIONS = {"fixed": Fixed, "normal": Normal, "lognormal": LogNormal, "uniform": Uniform}


def distribution(spec):
    """A distribution from a dict such as `{"dist": "lognormal", "sigma": 0.1}` (TOML tables)."""
    spec = dict(spec)
    kind = spec.pop("dist", None)
    if kind not in DISTRIBUTIONS:
        raise ValueError(f"distribution: 'dist' must be one of {sorted(DISTRIBUTIONS)}, got {kind!r}")
    try:
        return DISTRIBUTIONS[kind](**spec)
    except TypeError as error:
        raise ValueError(f"distribution {kind!r}: {error}") from None


_ENTRY = re.compile(r"^([a-z_]+)(?:\[(\d+)\])?$")


@dataclasses.dataclass(frozen=True)
class Posterior:
    """A multivariate normal over chosen `Params` entries (a fitted estimate and its
    covariance, e.g. from `jaxsoft identify`), in log space or linear space.

    `entries`: tuple of `(field, index)`; `estimate` `(K,)`; `covariance` `(K, K)`;
    `space`: `"log"` or `"linear"`; `params`: optional fitted `Params` for the other entries.
    """

    entries: tuple
    estimate: np.ndarray
    covariance: np.ndarray
    space: str = "log"
    params: Params | None = None

    def __post_init__(self):
        k = len(self.entries)
        if np.shape(self.estimate) != (k,) or np.shape(self.covariance) != (k, k):
            raise ValueError(
                f"Posterior: {k} free entries need an estimate of shape ({k},) and a covariance of shape "
                f"({k}, {k}), got {np.shape(self.estimate)} and {np.shape(self.covariance)}"
            )
        if self.space not in ("log", "linear"):
            raise ValueError(f"Posterior: space must be 'log' or 'linear', got {self.space!r}")
        cov = np.asarray(self.covariance, float)
        if not np.allclose(cov, cov.T, rtol=1e-10, atol=0) or np.linalg.eigvalsh(cov).min() < -1e-12 * abs(cov).max():
            raise ValueError("Posterior: the covariance must be symmetric positive semi-definite")

    @classmethod
    def load(cls, path, n_sections):
        """Read a fitted covariance file (format in this module's docstring)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
            names, estimate, covariance = data["free"], data["estimate"], data["covariance"]
        except FileNotFoundError:
            raise
        except (json.JSONDecodeError, KeyError, TypeError) as error:
            raise ValueError(f"{path}: not a fitted covariance file (needs 'free', 'estimate', 'covariance'): {error}") from None
        entries = []
        for name in names:
            match = _ENTRY.match(str(name))
            if match is None or match.group(1) not in _FIELDS:
                raise ValueError(f"{path}: free entry {name!r} is not 'field' or 'field[i]' with field in {_FIELDS}")
            field, index = match.group(1), match.group(2)
            size = {"damping": 2 * n_sections, "gravity": 1}.get(field, n_sections)
            indices = range(size) if index is None else [int(index)]
            for i in indices:
                if i >= size:
                    raise ValueError(f"{path}: free entry {name!r} is out of range for {n_sections} sections")
                entries.append((field, i))
        params = Params(**data["params"]) if "params" in data else None
        try:
            return cls(tuple(entries), np.asarray(estimate, float), np.asarray(covariance, float), data.get("space", "log"), params)
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None

    def sample(self, key, base: Params, dtype) -> dict:
        """Drawn values of the fields it touches, `{field: array}` (full field shapes)."""
        base = self.params.astype(dtype) if self.params is not None else base
        # Cholesky of a PSD matrix with a tiny jitter, computed once on the host.
        cov = np.asarray(self.covariance, float)
        chol = np.linalg.cholesky(cov + 1e-14 * np.trace(cov) / len(cov) * np.eye(len(cov)))
        z = jnp.asarray(self.estimate, dtype) + jnp.asarray(chol, dtype) @ jax.random.normal(key, (len(self.entries),), dtype)
        values = jnp.exp(z) if self.space == "log" else z
        out = {}
        for k, (field, i) in enumerate(self.entries):
            current = out.get(field, jnp.asarray(getattr(base, field), dtype))
            out[field] = current.at[i].set(values[k]) if current.ndim else values[k]
        return out


@dataclasses.dataclass(frozen=True)
class PerSample:
    """Inputs drawn per sample: `fn(key, params) -> inputs` returns anything `simulate`
    accepts (a signal, a controller built from the sample's `params`, an array)."""

    fn: Callable


def normalize_param_dists(param_dists):
    """`param_dists` (None, a dict `{field: distribution}`, a `Posterior`, or a list of
    these) as a list of `(tag, name or None, distribution)`; checks field names and overlaps."""
    if param_dists is None:
        return []
    items = param_dists if isinstance(param_dists, (list, tuple)) else [param_dists]
    out, seen = [], set()
    for item in items:
        if isinstance(item, Posterior):
            fields = {field for field, _ in item.entries}
            pairs = [("posterior", None, item)]
        elif isinstance(item, dict):
            for name in item:
                if name not in _FIELDS:
                    raise ValueError(f"param_dists: unknown parameter {name!r} (choose from {_FIELDS})")
            fields = set(item)
            pairs = [(name, name, dist if hasattr(dist, "sample") else distribution(dist)) for name, dist in item.items()]
        else:
            raise ValueError(f"param_dists: expected a dict, a Posterior or a list of them, got {type(item).__name__}")
        if seen & fields:
            raise ValueError(f"param_dists: {sorted(seen & fields)} given more than once")
        seen |= fields
        out += pairs
    return out


def normalize_inputs(inputs):
    """`inputs` as a function `(key, params) -> inputs for simulate`. A callable taking
    four arguments is read as `tau(t, q, qd, params)` with the sample's params."""
    if isinstance(inputs, PerSample):
        return inputs.fn
    if callable(inputs) and not hasattr(inputs, "tau"):
        try:
            n_args = len(inspect.signature(inputs).parameters)
        except (TypeError, ValueError):
            n_args = 3
        if n_args == 4:
            return lambda key, params: (lambda t, q, qd: inputs(t, q, qd, params))
    return lambda key, params: inputs


def draw_sample(key, index, base_params, param_dists, q0, qd0, q0_dist, qd0_dist, input_fn, dtype):
    """Sample `index`'s params, initial state and inputs, from `fold_in(key, index)`."""
    key = jax.random.fold_in(key, index)
    sub = lambda tag: jax.random.fold_in(key, _TAGS[tag])  # noqa: E731
    fields = {name: jnp.asarray(getattr(base_params, name), dtype) for name in _FIELDS}
    for tag, name, dist in param_dists:
        if name is None:
            fields.update(dist.sample(sub(tag), base_params, dtype))
        else:
            fields[name] = dist.sample(sub(tag), fields[name], dtype)
    params = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(base_params), [fields[n] for n in _FIELDS])
    q = q0 if q0_dist is None else q0_dist.sample(sub("q0"), q0, dtype)
    qd = qd0 if qd0_dist is None else qd0_dist.sample(sub("qd0"), qd0, dtype)
    return params, q, qd, input_fn(sub("inputs"), params)
