"""TOML configuration pieces shared by `jaxsoft simulate` and `jaxsoft montecarlo`.

`[model]`: `kind = "pcc" | "paper2007"`, `n_sections = 3`.
`[params]`: `preset = "soft_arm" | "paper2007"` (with `total_mass`, kg), and/or the
`Params` fields (mass, kb, ke, rest_length, damping, gravity, rayleigh, loss_time; SI units), which override
the preset and any values read from a `params_file`. The schemas (`MODEL`, `PARAMS`,
`jaxsoft.schema`) check every key; errors are `ConfigError`s (`ValueError`s) naming the
file, table and key.
"""

from __future__ import annotations

import dataclasses

from jaxsoft.models import PCC, Paper2007
from jaxsoft.params import _FIELDS, Params
from jaxsoft.schema import Choice, ConfigError, Number, Spec, Table, Vector, check, read_toml

__all__ = ["read_toml"]  # kept here too: `jaxsoft.config.read_toml` is public

MODELS = {"pcc": PCC, "paper2007": Paper2007}

MODEL = Table(
    "the arm",
    keys={
        "kind": Choice("model: PCC (physical) or the paper's", choices=tuple(MODELS), default="pcc"),
        "n_sections": Number("number of constant-curvature sections N", low=1, integer=True, default=3),
    },
)

POSITIVE = Number(low=0, open_low=True)
NON_NEGATIVE = Number(low=0)
# Size and unit of each Params field (kb: N m^2 for PCC, N for Paper2007).
FIELDS = {
    "mass": ("N", "kg", POSITIVE),
    "kb": ("N", "N m^2 (PCC) or N (paper2007)", POSITIVE),
    "ke": ("N", "N/m", POSITIVE),
    "rest_length": ("N", "m", POSITIVE),
    "damping": ("2N", "N s/m for lengths, N m^2 s for curvatures", NON_NEGATIVE),
    "gravity": (None, "m/s^2", Number()),
    "rayleigh": (None, "1/s (mass-proportional damping)", NON_NEGATIVE),
    "loss_time": ("2N", "s (Kelvin-Voigt loss times: extension, then bending)", NON_NEGATIVE),
}


def field_spec(name, doc, **kwargs):
    """The spec of a `Params` field's value: a number for gravity, else (N,) or (2N,)."""
    size, unit, entries = FIELDS[name]
    if size is None:
        return dataclasses.replace(entries, doc=doc, unit=unit, **kwargs)
    return Vector(doc, unit, size=size, range=entries, **kwargs)


def joint_names(n_sections):
    """`["d1".."dN", "kappa1".."kappaN"]`: joint i + 1 is `joint_names(N)[i]`."""
    return [f"d{i}" for i in range(1, n_sections + 1)] + [f"kappa{i}" for i in range(1, n_sections + 1)]


@dataclasses.dataclass(frozen=True)
class Joint(Spec):
    """A joint: its number 1..2N or its name (`"d1"`, `"kappa3"`); checked as a zero-based index."""

    def kind(self):
        return 'joint number 1..2N or name "d1".."dN", "kappa1".."kappaN"'

    def check(self, value, where, ctx):
        names = joint_names(ctx["N"])
        if isinstance(value, str) and value in names:
            return names.index(value)
        if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= len(names):
            return value - 1
        raise ConfigError(f"{where} must be 1..{len(names)} or one of {names}, got {value!r}")


def q0_lengths_positive(values, where, ctx):
    """Table check: the section lengths in `q0` (its first N entries) are positive."""
    n = ctx["N"]
    if "q0" in values and (values["q0"][:n] <= 0).any():
        raise ConfigError(f"{where} q0: section lengths must be positive, got {values['q0'][:n].tolist()}")


def whole_steps(values, where, ctx):
    """Table check of a `[run]`: `dt <= t1`, and `t1` a whole number of steps and of save intervals."""
    from jaxsoft.integrate import _step_count

    dt, t1 = values["dt"], values["t1"]
    if dt > t1:
        raise ConfigError(f"{where}: dt ({dt} s) must not exceed t1 ({t1} s)")
    save_every = values.get("save_every", 1)
    try:
        _step_count(dt, t1, save_every)
    except ValueError as error:
        raise ConfigError(f"{where}: t1 = {t1} s, dt = {dt} s, save_every = {save_every}: {error}") from None


def _total_mass_needs_paper_preset(values, where, ctx):
    if "total_mass" in values and values.get("preset") != "paper2007":
        raise ConfigError(f"{where}: total_mass needs preset = 'paper2007' (otherwise give mass per section)")


PARAMS = Table(
    "the nominal parameters: a preset and/or fields (override a preset and a params_file)",
    keys={
        "preset": Choice(
            "preset values (Params.soft_arm, Params.paper2007)", choices=("soft_arm", "paper2007")
        ),
        "total_mass": Number("with preset = 'paper2007': the arm's mass", "kg", low=0, open_low=True),
    }
    | {name: field_spec(name, f"Params.{name}") for name in _FIELDS},
    checks=(_total_mass_needs_paper_preset,),
)


def n_sections_of(config, path):
    """The `n_sections` of a raw config's `[model]` table (checked), for the shapes of the rest."""
    model = check({"model": config.get("model", {})}, Table(keys={"model": MODEL}), path)["model"]
    return model["n_sections"]


def model_from_table(table):
    """The model a `[model]` table (raw or checked) describes (default: 3-section PCC)."""
    values = MODEL.check(table, "[model]", {})
    return MODELS[values["kind"]](values["n_sections"])


def params_from_table(table, n_sections, file_values=None):
    """The `Params` a `[params]` table (raw or checked) describes, over optional
    `file_values` (a dict of fields)."""
    values = PARAMS.check(table, "[params]", {"N": n_sections})
    preset = values.pop("preset", None)
    total_mass = values.pop("total_mass", 1.0)
    if preset == "soft_arm":
        base = Params.soft_arm(n_sections)
    elif preset == "paper2007":
        base = Params.paper2007(n_sections, total_mass=total_mass)
    else:
        base = None
    fields = {} if base is None else {name: getattr(base, name) for name in _FIELDS}
    fields |= file_values or {}
    fields |= values
    missing = sorted({"mass", "kb", "ke", "rest_length"} - set(fields))
    if missing:
        raise ConfigError(f"[params]: give a preset, a params_file or every field (missing {missing})")
    try:
        return Params(**fields)
    except ValueError as error:
        raise ConfigError(f"[params]: {error}") from None


def _same_lengths(values, where, names):
    lengths = {name: len(values[name]) for name in names if name in values}
    if len(set(lengths.values())) > 1:
        raise ConfigError(f"{where}: {', '.join(lengths)} need one value each per tone, got {lengths}")


def signal_variants(unit):
    """The `jaxsoft.control` signals a config names by `type` (sinusoid, step, multisine,
    chirp), as `{type: Table}` with values in `unit`: the joint signals of `jaxsoft simulate`'s
    `[inputs]` and the raw-input programs of its `[[experiment.inputs]]`."""
    lengths = (lambda v, where, ctx: _same_lengths(v, where, ("amplitudes", "frequencies", "phases")),)
    return {
        "sinusoid": Table(keys={
            "amplitude": Number("amplitude", unit, required=True),
            "period": Number("period", "s", low=0, open_low=True, required=True),
            "phase": Number("phase", "rad", default=0.0),
            "offset": Number("offset", unit, default=0.0),
        }),
        "step": Table(keys={
            "amplitude": Number("step height", unit, required=True),
            "t_step": Number("time of the step", "s", default=0.0),
            "offset": Number("value before the step", unit, default=0.0),
        }),
        "multisine": Table(
            keys={
                "amplitudes": Vector("amplitude per tone", unit, scalar=False, required=True),
                "frequencies": Vector("frequency per tone", "Hz", scalar=False, range=Number(low=0), required=True),
                "phases": Vector("phase per tone (default 0)", "rad", scalar=False),
            },
            checks=lengths,
        ),
        "chirp": Table(keys={
            "amplitude": Number("amplitude", unit, required=True),
            "f0": Number("start frequency", "Hz", low=0, required=True),
            "f1": Number("end frequency", "Hz", low=0, required=True),
            "duration": Number("sweep duration", "s", low=0, open_low=True, required=True),
            "t_start": Number("start of the sweep", "s", default=0.0),
        }),
    }  # fmt: skip


def signal_from_table(spec, skip=()):
    """The scalar `jaxsoft.control` signal a checked `signal_variants` table describes
    (its `type` and keys, less those in `skip`)."""
    from jaxsoft import control

    args = {k: v for k, v in spec.items() if k != "type" and k not in skip}
    args = {k: v.tolist() if hasattr(v, "tolist") else v for k, v in args.items()}
    return getattr(control, spec["type"])(**args)
