"""The unknowns of a fit in observation space: which fields are free, and their vector.

`theta` concatenates, in the order of the names, the logarithms of the free `Params`
fields, channel gains and lags (positive by construction, relative steps) and the channel
offsets, tracker base (m), angle (rad) and delay (s) as they are (either sign).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxsoft.identify.parameterization import FITTABLE
from jaxsoft.params import SCALARS, field_shape, field_size

CHANNEL_FIELDS = ("gain", "offset", "lag")
CALIBRATION_FIELDS = ("base", "angle", "delay")
# Fitted as they are (either sign); every other unknown is fitted as its logarithm.
LINEAR_FIELDS = ("offset", "base", "angle", "delay")


@dataclasses.dataclass(frozen=True)
class ObservationFree:
    """The free unknowns (static, hashable): `names` from `Params` (`FITTABLE`),
    `CHANNEL_FIELDS` (`n_channels` entries each) and `CALIBRATION_FIELDS` (base 2, angle
    and delay 1), concatenated in the order of `names`."""

    names: tuple
    n_sections: int
    n_channels: int

    def __post_init__(self):
        known = FITTABLE + CHANNEL_FIELDS + CALIBRATION_FIELDS
        unknown = [name for name in self.names if name not in known]
        if unknown:
            raise ValueError(f"fit_experiment: cannot fit {unknown}; choose from {known}")
        if not self.names or len(set(self.names)) != len(self.names):
            raise ValueError(f"fit_experiment: free names must be distinct and not empty, got {self.names}")

    def entries(self, name):
        if name in CHANNEL_FIELDS:
            return self.n_channels
        if name in CALIBRATION_FIELDS:
            return 2 if name == "base" else 1
        return field_size(name, self.n_sections)

    @property
    def size(self) -> int:
        return sum(self.entries(name) for name in self.names)

    def slices(self):
        out, start = {}, 0
        for name in self.names:
            out[name] = slice(start, start + self.entries(name))
            start += self.entries(name)
        return out

    def linear(self):
        """`(size,)` bool: entries fitted as they are (not as logarithms)."""
        return np.concatenate([np.full(self.entries(name), name in LINEAR_FIELDS) for name in self.names])

    def labels(self):
        """`kb[1]`, `gain[2]`, `base[1]`, `delay`, ... (1-based), one per entry."""
        return [
            name if self.entries(name) == 1 and name in SCALARS + ("angle", "delay") else f"{name}[{i + 1}]"
            for name in self.names
            for i in range(self.entries(name))
        ]

    def pack(self, params, channels, calibration):
        """`theta` `(size,)` (numpy) of the start values; `ValueError` for a log-fitted one <= 0."""
        parts = []
        for name in self.names:
            value = np.asarray(getattr(_owner(name, params, channels, calibration), name), float)
            if not np.all(np.isfinite(value)):
                raise ValueError(f"fit_experiment: the start of {name} must be finite, got {value}")
            if name not in LINEAR_FIELDS and np.any(value <= 0):
                raise ValueError(f"fit_experiment: the start of {name} must be positive, got {value}")
            parts.append((value if name in LINEAR_FIELDS else np.log(value)).reshape(-1))
        return np.concatenate(parts)

    def unpack(self, theta, params, channels, calibration):
        """`(params, channels, calibration)` with the free entries from `theta` (traceable)."""
        values = {"params": {}, "channels": {}, "calibration": {}}
        for name, part in self.slices().items():
            value = theta[part] if name in LINEAR_FIELDS else jnp.exp(theta[part])
            if name in CHANNEL_FIELDS:
                values["channels"][name] = value
            elif name in CALIBRATION_FIELDS:
                values["calibration"][name] = value if name == "base" else value[0]
            else:
                values["params"][name] = value.reshape(field_shape(name, self.n_sections))
        return (
            params.replace(**values["params"]),
            dataclasses.replace(channels, **values["channels"]),
            dataclasses.replace(calibration, **values["calibration"]),
        )


def _owner(name, params, channels, calibration):
    return channels if name in CHANNEL_FIELDS else calibration if name in CALIBRATION_FIELDS else params
