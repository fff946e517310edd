"""Distributions of parameters, initial states and inputs for Monte-Carlo runs.

Every draw takes its own key: sample `i` uses `jax.random.fold_in(key, i)`, and each
quantity folds in a fixed tag, so samples never depend on the chunking or the devices.

Fitted covariance files (`Posterior.load`), JSON in the layout of `jaxsoft identify`'s
params file (`FitResult.params_dict`), with two more keys:
- the `Params` fields at the top level (`"kb": [...]`, ...): the estimate, in SI units;
- `free`: labels of the fitted entries as `FitResult.labels` writes them, `"kb[1]"`
  (one-based) or a whole field `"kb"` (all its entries, in order);
- `covariance_log`: `(P, P)` covariance of the natural logs of those entries
  (`FitResult.covariance_log`), in the order of `free`;
- optionally `estimate_log`: the logs of the estimate (default: from the fields).
Draws are `exp(log estimate + L z)`, `L L^T = covariance_log`: positive by construction.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.params import _FIELDS, ENTRY_LABEL, Params, field_size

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
        return median * jnp.exp(
            jnp.asarray(self.sigma, dtype) * jax.random.normal(key, np.shape(base), dtype)
        )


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



@dataclasses.dataclass(frozen=True)
class Posterior:
    """A log-normal over chosen `Params` entries: a fitted estimate and its log-space
    covariance (e.g. from `jaxsoft identify`).

    `entries`: tuple of `(field, index)` (zero-based index); `estimate_log` `(K,)`;
    `covariance_log` `(K, K)`; `params`: the fitted `Params` (base of the other entries),
    or None to use the run's base params.
    """

    entries: tuple
    estimate_log: np.ndarray
    covariance_log: np.ndarray
    params: Params | None = None

    def __post_init__(self):
        k = len(self.entries)
        if np.shape(self.estimate_log) != (k,) or np.shape(self.covariance_log) != (k, k):
            raise ValueError(
                f"Posterior: {k} free entries need an estimate of shape ({k},) and a covariance of shape "
                f"({k}, {k}), got {np.shape(self.estimate_log)} and {np.shape(self.covariance_log)}"
            )
        if not np.all(np.isfinite(self.estimate_log)):
            raise ValueError(
                "Posterior: the estimate must be finite (a log-normal needs positive fitted values), "
                f"got log values {np.asarray(self.estimate_log).tolist()}"
            )
        cov = np.asarray(self.covariance_log, float)
        if not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T, rtol=1e-10, atol=0):
            raise ValueError("Posterior: the covariance must be finite and symmetric")
        if np.linalg.eigvalsh(cov).min() < -1e-12 * max(abs(cov).max(), 1e-300):
            raise ValueError("Posterior: the covariance must be positive semi-definite")

    @classmethod
    def load(cls, path, n_sections):
        """Read a fitted covariance file (format in this module's docstring)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
            labels, covariance = data["free"], data["covariance_log"]
        except (json.JSONDecodeError, KeyError, TypeError) as error:
            raise ValueError(
                f"{path}: not a fitted covariance file (needs 'free' and 'covariance_log'): {error}"
            ) from None
        entries = []
        for label in labels:
            match = ENTRY_LABEL.match(str(label))
            if match is None or match.group(1) not in _FIELDS or match.group(1) == "gravity":
                raise ValueError(
                    f"{path}: free entry {label!r} is not 'field' or 'field[i]' (i from 1), field a Params field"
                )
            field, index = match.group(1), match.group(2)
            size = field_size(field, n_sections)
            indices = range(size) if index is None else [int(index) - 1]
            for i in indices:
                if not 0 <= i < size:
                    raise ValueError(
                        f"{path}: free entry {label!r} is out of range for {n_sections} sections"
                    )
                entries.append((field, i))
        fields = {name: data[name] for name in _FIELDS if name in data}
        try:
            params = Params(**fields) if {"mass", "kb", "ke", "rest_length"} <= set(fields) else None
            if "estimate_log" in data:
                estimate = np.asarray(data["estimate_log"], float)
            elif params is not None:
                estimate = np.log([float(np.ravel(getattr(params, f))[i]) for f, i in entries])
            else:
                raise ValueError(
                    "needs 'estimate_log' or the fitted Params fields (mass, kb, ke, rest_length)"
                )
            return cls(tuple(entries), estimate, np.asarray(covariance, float), params)
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None

    def sample(self, key, base: Params, dtype) -> dict:
        """`{field: array}`: every field of the fitted `params` if given (free entries drawn),
        else only the fields with free entries."""
        base = self.params.astype(dtype) if self.params is not None else base
        # Cholesky of a PSD matrix with a tiny jitter, computed once on the host.
        cov = np.asarray(self.covariance_log, float)
        chol = np.linalg.cholesky(cov + 1e-14 * max(np.trace(cov), 1e-300) / len(cov) * np.eye(len(cov)))
        z = jnp.asarray(self.estimate_log, dtype) + jnp.asarray(chol, dtype) @ jax.random.normal(
            key, (len(self.entries),), dtype
        )
        values = jnp.exp(z)
        out = {} if self.params is None else {name: getattr(base, name) for name in _FIELDS}
        for k, (field, i) in enumerate(self.entries):
            current = out.get(field, jnp.asarray(getattr(base, field), dtype))
            out[field] = jnp.ravel(current).at[i].set(values[k]).reshape(jnp.shape(current))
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
            pairs = [
                (name, name, dist if hasattr(dist, "sample") else distribution(dist))
                for name, dist in item.items()
            ]
        else:
            raise ValueError(  # noqa: TRY004 (the CLI reports ValueError as bad input)
                f"param_dists: expected a dict, a Posterior or a list of them, got {type(item).__name__}"
            )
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
            return lambda key, params: lambda t, q, qd: inputs(t, q, qd, params)
    return lambda key, params: inputs


def draw_sample(key, index, base_params, param_dists, q0, qd0, q0_dist, qd0_dist, input_fn, dtype):
    """Sample `index`'s params, initial state and inputs, from `fold_in(key, index)`."""
    key = jax.random.fold_in(key, index)
    sub = lambda tag: jax.random.fold_in(key, _TAGS[tag])
    fields = {name: jnp.asarray(getattr(base_params, name), dtype) for name in _FIELDS}
    # A posterior may set every field from its fitted params: apply it before the others.
    for tag, name, dist in sorted(param_dists, key=lambda item: item[1] is not None):
        if name is None:
            fields.update(dist.sample(sub(tag), base_params, dtype))
        else:
            fields[name] = dist.sample(sub(tag), fields[name], dtype)
    params = jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(base_params), [fields[n] for n in _FIELDS]
    )
    q = q0 if q0_dist is None else q0_dist.sample(sub("q0"), q0, dtype)
    qd = qd0 if qd0_dist is None else qd0_dist.sample(sub("qd0"), qd0, dtype)
    return params, q, qd, input_fn(sub("inputs"), params)
