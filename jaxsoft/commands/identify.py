"""`jaxsoft identify LOG... [--config JOB.toml]`: fit parameters to logs, with intervals,
metrics and plots. The job file's layout is `SCHEMA` (`jaxsoft identify --help-config`)."""

from __future__ import annotations

import dataclasses
import itertools
import json
import sys
from pathlib import Path

import numpy as np

from jaxsoft.commands._common import common_arguments, sidecar_argument, sidecars_for
from jaxsoft.commands.identify_experiment import is_experiment, run_experiment
from jaxsoft.config import FIELDS, NON_NEGATIVE, POSITIVE, field_spec
from jaxsoft.identify.observation_unknowns import CALIBRATION_FIELDS, CHANNEL_FIELDS
from jaxsoft.identify.parameterization import FITTABLE
from jaxsoft.identify.selection import AUTO, label, parse_candidate
from jaxsoft.identify.selection import MODELS as DAMPING_MODELS
from jaxsoft.outputs import check_output_folder
from jaxsoft.params import ENTRY_LABEL
from jaxsoft.schema import (
    Choice,
    ConfigError,
    Flag,
    Names,
    Number,
    Pair,
    Spec,
    Table,
    Text,
    Vector,
    check,
    read_toml,
)

DEFAULT_FREE = ["kb", "ke", "rest_length", "damping"]
# Every dissipation model and sum of them (docs/dissipation.md), and auto (AUTO's candidates).
DAMPING_CHOICES = tuple(
    "+".join(combo) for k in range(1, 4) for combo in itertools.combinations(DAMPING_MODELS, k)
) + ("auto",)


def canonical_damping(name):
    """A damping model's canonical spelling: a sum in `DAMPING_MODELS`' order (`material+rayleigh`
    -> `rayleigh+material`), spaces dropped; a name that is no model sum (`auto`, a typo) as given."""
    try:
        return label(parse_candidate(name))
    except ValueError:
        return name.strip()


# What `write_outputs` may write (the PNGs depend on the logs): checked before the fit.
OUTPUTS = ("params.json", "metrics.json", "loss.png", "model_selection.json")
OUTPUT_PATTERNS = tuple(
    f"{kind}_*.png" for kind in ("fit", "residuals", "open_loop", "holdout", "validation")
)


@dataclasses.dataclass(frozen=True)
class LogFiles(Spec):
    """Distinct log paths, each a string or a table `{ path = "log.csv", sidecar = "meta.json" }`
    (for a log whose sidecar is not `<log>.json|.toml`); checked as `[(path, sidecar or None)]`."""

    def kind(self):
        return 'list of paths or { path = "...", sidecar = "..." } tables'

    def check(self, value, where, ctx):
        if not isinstance(value, list):
            example = value if isinstance(value, str) else "log.csv"
            raise ConfigError(f'{where} must be a list of file paths, e.g. ["{example}"], got {value!r}')
        entries = []
        for i, entry in enumerate(value):
            if isinstance(entry, str):
                entries.append((entry, None))
                continue
            if (not isinstance(entry, dict) or set(entry) - {"path", "sidecar"} or not isinstance(entry.get("path"), str)
                    or not isinstance(entry.get("sidecar", ""), str)):  # fmt: skip
                raise ConfigError(
                    f'{where} #{i + 1} must be a path or a table {{ path = "log.csv", sidecar = "meta.json" }}, '
                    f"got {entry!r}"
                )
            entries.append((entry["path"], entry.get("sidecar")))
        paths = [path for path, _ in entries]
        if len(set(paths)) != len(paths):
            raise ConfigError(f"{where}: file paths must be distinct, got {paths}")
        return entries


def _fields_table(doc):
    return Table(doc, keys={name: field_spec(name, f"Params.{name}") for name in (*FITTABLE, "gravity")})


def _pairs_table(doc, first, second, names, checks):
    keys = {}
    for name in FITTABLE:
        size, unit = FIELDS[name][0], field_spec(name, "").unit
        keys[name] = Pair(f"{names[0]}, {names[1]} (numbers or per-entry lists)", unit, names=names,
                          first=Vector(size=size or 1, range=first), second=Vector(size=size or 1, range=second))  # fmt: skip
    return Table(doc, keys=keys, checks=checks)


def _low_below_high(values, where, ctx):
    for name, (low, high) in values.items():
        if np.any(low >= high):
            raise ConfigError(
                f"{where} {name}: low must be below high, got low = {low.tolist()}, high = {high.tolist()}"
            )


def _only_free(values, where, ctx):
    free = values["free"]
    for table in ("bounds", "priors"):
        extra = sorted(set(values[table]) - set(free))
        if extra:
            raise ConfigError(f"[{table}]: {extra} not free (free = {free}); free them or drop the entries")


SCHEMA = Table(
    "an identification job (`jaxsoft identify --config JOB.toml`); see identify/README.md",
    keys={
        "description": Text("what the job is"),
        "logs": LogFiles("logs to fit (CSV or NPZ + sidecar), relative to the job file; LOG arguments are added",
                         default=[]),
        "validate": LogFiles("logs predicted open loop, not fitted", default=[]),
        "model": Choice("model fitted (--model)", choices=("PCC", "Paper2007"), default="PCC"),
        "free": Names("fitted Params fields, all entries of each (--free); for experiment logs also the "
                      "input channels' gain, offset, lag and the tracker's base, angle, delay",
                      choices=FITTABLE + CHANNEL_FIELDS + CALIBRATION_FIELDS, what="Params fields",
                      default=DEFAULT_FREE),
        "fixed": _fields_table("known values (default: sidecar section_mass_kg, gravity_m_s2), SI units"),
        "init": _fields_table(
            "start here instead of the equation-error estimate, SI units (free fields left out: from it)"
        ),
        "bounds": _pairs_table("name = [low, high] on free fields, SI units (default: none, but rayleigh "
                               "and loss_time >= 1e-6)", NON_NEGATIVE, POSITIVE,
                               ("low", "high"), (_low_below_high,)),
        "priors": _pairs_table("name = [mean, std]: a Gaussian prior on a free field's physical value",
                               Number(), POSITIVE, ("mean", "std"), ()),
        "channels": Table(
            "experiment logs: start values of the input channels, one entry per input u1..uK (default: the "
            "sidecar's gain, offset, lag_s)",
            keys={"gain": Vector("effective input per raw unit", range=POSITIVE),
                  "offset": Vector("added to the effective input", "N or Pa"),
                  "lag": Vector("first-order lag time constant", "s", range=NON_NEGATIVE)},
        ),
        "calibration": Table(
            "experiment logs: start values of the tracker calibration (default: identity)",
            keys={"base": Vector("the arm's base in tracker coordinates", "m", size=2, scalar=False),
                  "angle": Number("the arm frame's rotation in the tracker frame", "rad"),
                  "delay": Number("observations lag the inputs by this much", "s")},
        ),
        "fit": Table(
            "keyword arguments of jaxsoft.identify.fit (absent: fit's defaults)",
            keys={
                "segment_s": Number("multiple-shooting segment length (longer than a log sample)", "s",
                                    low=0, open_low=True),
                "free_states": Flag("fit each segment's initial state"),
                "holdout": Number("fraction at the end of each log predicted, not fitted (--holdout)",
                                  low=0, high=1, open_high=True),
                "open_loop": Flag("also predict each fitted log open loop"),
                "window_s": Number("Savitzky-Golay smoothing window", "s", low=0, open_low=True),
                "omega_dt": Number("RK4 sub-step: omega h <= omega_dt for the modes below the Nyquist rate pi/dt", low=0, open_low=True),
                "max_iter": Number("iterations at most per pass (LM iterations or optax steps)", low=1, integer=True),
                "ftol": Number("stop when the relative cost decrease is below this", low=0, open_low=True),
                "jacobian": Choice("Jacobian of the rollout (--jacobian)", choices=("fd", "jvp")),
                "solver": Choice("Levenberg-Marquardt or optax on the same loss (--solver)", choices=("lm", "optax")),
                "optimizer": Choice("the optax optimizer (solver = optax)", choices=("lbfgs", "adam")),
                "robust": Choice("robust loss on the weighted residuals (absent: least squares)",
                                 choices=("huber", "cauchy")),
                "robust_scale": Number("where the robust loss departs from least squares", "noise stds",
                                       low=0, open_low=True),
                "initial": Choice("initial state of the open-loop predictions", choices=("fit", "log", "rest")),
                "damping": Names("dissipation models to fit side by side, picked by hold-out error (--damping; "
                                 "absent: free as given); see docs/dissipation.md", choices=DAMPING_CHOICES,
                                 what="damping models", normalize=canonical_damping),
            },
        ),
    },
    checks=(_only_free,),
)  # fmt: skip


# The [fit] keys: keyword arguments of `fit` (damping: of `fit_or_select`).
FIT_KEYS = tuple(SCHEMA.keys["fit"].keys)


def register(subparsers):
    parser = subparsers.add_parser(
        "identify",
        help="fit stiffness, rest lengths and damping to recorded logs",
        description="Fit model parameters to one or more logs (CSV or NPZ with a JSON/TOML sidecar; jointly, "
        "one parameter set): equation-error start, multiple-shooting Levenberg-Marquardt, Gauss-Newton "
        "intervals. Writes params.json (readable by `jaxsoft simulate`), metrics.json and PNG plots.",
    )
    parser.add_argument("logs", nargs="*", metavar="LOG", help="log files (added to the job file's logs)")
    parser.add_argument("--config", help="job file (TOML, see identify/README.md and --help-config)")
    sidecar_argument(parser)
    parser.add_argument("--free", help="comma-separated fitted fields, e.g. kb,ke,rest_length,damping")
    parser.add_argument("--model", choices=("PCC", "Paper2007"), help="model (default PCC)")
    parser.add_argument("--holdout", type=float, help="fraction at the end of each log predicted, not fitted")
    parser.add_argument("--jacobian", choices=("fd", "jvp"), help="Jacobian of the rollout (default fd)")
    parser.add_argument("--solver", choices=("lm", "optax"), help="Levenberg-Marquardt (default) or optax")
    parser.add_argument(
        "--damping",
        help="dissipation models, comma-separated, fitted side by side and picked by hold-out error: "
        "viscous, rayleigh, material, sums such as rayleigh+material, or auto "
        f"({','.join(AUTO)}; docs/dissipation.md)",
    )
    parser.add_argument(
        "--init",
        metavar="PARAMS",
        help="start from an earlier fit's params.json: the fields it fitted (its free list) for those this "
        "fit frees, over the job's [init]; the equation error starts the others",
    )
    parser.add_argument("--out", help="output folder (default: <first log stem>_identify)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs in --out")
    common_arguments(parser, SCHEMA)
    parser.set_defaults(run=run, interrupted=interrupted)


def interrupted(args):
    """What an interrupt leaves: nothing (a fit writes its outputs at the end and does not resume)."""
    return (
        "nothing written (outputs are written only at the end; a fit does not resume): rerun the same command"
    )


def load_job(path, args=None):
    """Read and check a job file (`SCHEMA`; None: an empty job) merged with the command-line
    options in `args`: `{logs, validate, model, free, fixed, init, bounds, priors, fit}`, with
    log paths resolved relative to the job file, `log_sidecars` and `validate_sidecars` (the
    `sidecar` of each entry of `logs` and `validate`, resolved likewise; None: the lookup
    rule of `jaxsoft.io.find_sidecar`), and `raw` (the merged TOML values, for
    `check_job_shapes`, which checks the shapes once the logs give N)."""
    raw = {} if path is None else read_toml(path)
    where = path or "command line"
    options = {}
    if args is not None:
        cli = SCHEMA.keys
        if args.free:
            options["free"] = cli["free"].check(args.free.split(","), "--free", {})
        if args.model:
            options["model"] = args.model
        fit_options = {
            key: getattr(args, key)
            for key in ("holdout", "jacobian", "solver")
            if getattr(args, key) is not None
        }
        if args.damping:
            fit_options["damping"] = [name.strip() for name in args.damping.split(",")]
        for key, value in fit_options.items():
            cli["fit"].keys[key].check(value, f"--{key}", {})
        if fit_options and isinstance(raw.get("fit", {}), dict):
            options["fit"] = raw.get("fit", {}) | fit_options
        if getattr(args, "init", None) and isinstance(raw.get("init", {}), dict):
            options["init"] = raw.get("init", {}) | fitted_fields(args.init)
    job = check(raw | options, SCHEMA, where)
    job["raw"] = raw | options
    base = Path(path).parent if path else Path(".")

    def resolve(p):
        return None if p is None else str(p) if Path(p).is_absolute() else str((base / p).resolve())

    for key, sidecars in (("logs", "log_sidecars"), ("validate", "validate_sidecars")):
        job[sidecars] = [resolve(side) for _, side in job[key]]
        job[key] = [resolve(p) for p, _ in job[key]]
    return job


def fitted_fields(path):
    """`{field: values}` of a fit's params.json: the `Params` fields its `free` list names
    (all fittable fields it holds if it has none), for `--init`."""
    from jaxsoft.identify.report import load_params

    _, params = load_params(path)  # checks the file
    labels = json.loads(Path(path).read_text()).get("free")
    matches = [ENTRY_LABEL.match(str(label)) for label in labels or []]
    if not all(matches):
        raise ValueError(f"{path}: its free list {labels} holds an entry that is not 'field' or 'field[i]'")
    names = FITTABLE if labels is None else {match.group(1) for match in matches}
    return {name: np.asarray(getattr(params, name)).tolist() for name in FITTABLE if name in names}


def check_job_shapes(job, logs, where):
    """Check the job's per-section values against the logs' N, and `segment_s` against
    the sampling; returns the job with values broadcast to their shapes."""
    checked = check(job["raw"], SCHEMA, where, {"N": logs[0].n_sections})
    segment_s, dt = checked["fit"].get("segment_s"), max(log.dt for log in logs)
    holdout, samples = checked["fit"].get("holdout", 0.0), min(log.t.size for log in logs)
    if round(samples * (1 - holdout)) < 4:
        raise ConfigError(
            f"{where}: [fit] holdout = {holdout} leaves {round(samples * (1 - holdout))} of the shortest log's "
            f"{samples} samples to fit (at least 4 needed)"
        )
    if segment_s is not None and segment_s <= dt:
        raise ConfigError(
            f"{where}: [fit] segment_s = {segment_s} s must be longer than a log sample ({dt:.4g} s)"
        )
    return job | {k: checked[k] for k in ("fixed", "init", "bounds", "priors")}


def run(args) -> int:
    import jax

    from jaxsoft.xla_flags import use_one_cpu_device_per_core

    use_one_cpu_device_per_core()  # the fit's rollouts are spread over the devices
    jax.config.update("jax_enable_x64", True)
    from jaxsoft.identify.report import load_params, write_outputs
    from jaxsoft.identify.selection import fit_or_select
    from jaxsoft.io import load_logs, write_json
    from jaxsoft.models import PCC, Paper2007
    from jaxsoft.plausibility import check_log

    progress = args.progress
    job = load_job(args.config, args)
    paths = list(args.logs) + job["logs"]
    if not paths:
        raise ValueError("no log given (pass LOG files or a --config job file with logs = [...])")
    progress(f"loading {len(paths) + len(job['validate'])} log(s)")
    sidecars = sidecars_for(args.logs, args.sidecar) + job["log_sidecars"]
    if is_experiment(paths[0], sidecars[0]):
        where = args.config or "command line"
        return run_experiment(
            args, job, paths, sidecars, lambda n: check(job["raw"], SCHEMA, where, {"N": n})
        )
    logs = load_logs(paths, sidecars=sidecars)
    if args.init:
        earlier, _ = load_params(args.init)
        if earlier.n_sections != logs[0].n_sections:
            raise ValueError(
                f"--init {args.init} is a fit of {earlier.n_sections} sections, {paths[0]} has {logs[0].n_sections}"
            )
    extra = [name for name in job["free"] if name not in FITTABLE]
    if extra:
        raise ValueError(
            f"free {extra}: channels and calibration are fitted from experiment logs (markers) only"
        )
    validate = load_logs(job["validate"], sidecars=job["validate_sidecars"]) if job["validate"] else []
    job = check_job_shapes(job, logs, args.config or "command line")
    rest_length = job["init"].get("rest_length", job["fixed"].get("rest_length"))
    early = [w for log in logs + validate for w in check_log(log, rest_length=rest_length)]
    for warning in early:
        print(f"warning: {warning}", file=sys.stderr)
    out = Path(args.out) if args.out else Path(f"{Path(paths[0]).stem}_identify")
    check_output_folder(out, OUTPUTS, () if args.no_plots else OUTPUT_PATTERNS, force=args.force)
    model = {"PCC": PCC, "Paper2007": Paper2007}[job["model"]](logs[0].n_sections)
    progress(
        f"{len(logs)} log(s), {sum(log.t.size for log in logs)} samples, model {job['model']}, "
        f"free {', '.join(job['free'])}"
    )

    def report(iteration, cost, lam, step):
        steps = "" if np.isnan(lam) else f"  lambda {lam:8.1e}  step {step:9.2e}"
        progress(f"iteration {iteration:3d}  loss {cost:14.6g}{steps}")

    options = dict(job["fit"])
    settings = {
        "model": model, "free": job["free"], "fixed": job["fixed"] or None, "init": job["init"] or None,
        "bounds": job["bounds"] or None, "priors": job["priors"] or None, "validate": validate or None,
        "callback": report, "progress": progress,
    }  # fmt: skip
    result, selection = fit_or_select(logs, options.pop("damping", None), **settings, **options)
    if selection is not None:
        print("dissipation models (* chosen):")
        print(selection.table())
        print(f"chosen: damping {selection.chosen}: {selection.reason}")
    print(result.summary())
    for entry in result.metrics["predictions"]:
        values = (
            entry.get("failure", "failed")
            if entry["nrmse"] is None
            else " ".join("below-noise" if v is None else f"{v:.3f}" for v in entry["nrmse"])
        )
        print(f"{entry['kind']} NRMSE per channel ({Path(entry['log']).name}): {values}")
    for warning in result.warnings:
        if warning not in early:  # the plausibility warnings were printed before the fit
            print(f"warning: {warning}", file=sys.stderr)
    written = write_outputs(result, out, force=args.force, plot=not args.no_plots)
    if selection is not None:
        comparison = {"chosen": selection.chosen, "reason": selection.reason, "holdout": selection.holdout,
                      "candidates": selection.rows}  # fmt: skip
        write_json(out / "model_selection.json", comparison, force=args.force)
        written.append(out / "model_selection.json")
    progress(f"{result.message}; {result.iterations} iterations; wrote {len(written)} files to {out}")
    return 0
