"""Dissipation-model selection: fit candidate damping laws side by side, pick by hold-out error.

A candidate names the dissipation models it sums (docs/dissipation.md): `viscous` (the joint
`damping`), `rayleigh` (`rayleigh M qd`), `material` (Kelvin-Voigt `loss_time`), or a sum
such as `rayleigh+material`. Its fit frees those fields and holds the other dissipation
fields at 0 (or at values the user fixed). `auto` stands for `AUTO`.

`AUTO` leaves out `material` alone: in the PCC model its damping matrix is diagonal,
`diag(loss_time * [ke, kb d])`, the joint viscous damping with each coefficient tied to its
own spring (and the bending ones scaled by the length, nearly constant). It fitted what
`viscous` fitted on the five Cosserat logs: chi^2/dof within 1 % of viscous's and the
hold-out score within 4e-4 (`benchmarks/results/cross_prediction.json`, 2026-12-21), while
it was the slowest or second slowest candidate (58-76 s of each log's 187-228 s).
`rayleigh+material` holds it too (rayleigh 0). Name it (`--damping viscous,material`) to fit
it anyway.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from jaxsoft.identify.shared_programs import SharedPrograms
from jaxsoft.params import _FIELDS, DISSIPATION, Params

MODELS = {"viscous": "damping", "rayleigh": "rayleigh", "material": "loss_time"}
AUTO = ("viscous", "rayleigh", "rayleigh+material")
AUTO_HOLDOUT = 0.25  # hold-out fraction when neither a hold-out nor validation logs are given


def parse_candidate(spec):
    """`"rayleigh+material"` (or the tuple itself) -> `("rayleigh", "material")` (sorted as in
    `MODELS`); raises on an unknown name."""
    names = list(spec) if isinstance(spec, tuple) else [name.strip() for name in str(spec).split("+")]
    unknown = [name for name in names if name not in MODELS]
    if unknown or not names:
        raise ValueError(
            f"damping model {spec!r}: expected {', '.join(MODELS)} or a sum such as rayleigh+material"
        )
    return tuple(name for name in MODELS if name in names)


def parse_candidates(specs):
    """A list of candidates from `"viscous,rayleigh,auto"` or a list of names (`auto`
    expands to `AUTO`), duplicates dropped, order kept."""
    out = []
    for item in _items(specs):
        for spec in AUTO if _is_auto(item) else [item]:
            candidate = parse_candidate(spec)
            if candidate not in out:
                out.append(candidate)
    if not out:
        raise ValueError("damping: no candidate given")
    return out


def names_auto(specs):
    """Whether a candidate list (as for `parse_candidates`) asks for `auto`."""
    return any(_is_auto(item) for item in _items(specs))


def _items(specs):
    return specs.split(",") if isinstance(specs, str) else list(specs)


def _is_auto(item):
    return isinstance(item, str) and item.strip() == "auto"


def label(candidate):
    return "+".join(candidate)


def apply_candidate(candidate, free, fixed):
    """`(free, fixed)` for a candidate: its dissipation fields free, the others held at 0
    unless `fixed` gives them. Raises if the user fixed a field the candidate frees."""
    fields = [MODELS[name] for name in candidate]
    if isinstance(fixed, Params):  # every field given: the candidate's own are freed
        fixed = {name: getattr(fixed, name) for name in _FIELDS if name not in fields}
    fixed = dict(fixed or {})
    clash = [name for name in fields if name in fixed]
    if clash:
        raise ValueError(f"damping {label(candidate)!r} fits {clash}, which fixed also gives: drop one")
    free = [name for name in free if name not in DISSIPATION] + fields
    for name in DISSIPATION:
        if name not in fields:
            fixed.setdefault(name, 0.0)
    return tuple(free), fixed


def only_free(table, free):
    """`table` (bounds or priors, `{field: ...}` or None) without the dissipation fields that
    `free` leaves out: a job's bounds on `damping` do not stop a `rayleigh` candidate."""
    if table is None:
        return None
    return {name: value for name, value in table.items() if name in free or name not in DISSIPATION}


@dataclasses.dataclass
class Selection:
    """`results`: `{label: FitResult}` per candidate (the chosen one refitted on the whole logs
    if the hold-out was only for scoring); `rows`: the comparison table (JSON-ready dicts);
    `chosen`: the label picked; `reason`: why; `holdout`: the hold-out fraction that scored them."""

    results: dict
    rows: list
    chosen: str
    reason: str
    holdout: float

    @property
    def result(self):
        return self.results[self.chosen]

    def table(self):
        """The rows as aligned text, one line per candidate (the chosen one marked `*`; an
        unconverged fit's chi^2/dof is only an upper bound of its model's)."""
        head = (
            f"  {'damping':<24}{'chi2/dof':>10}{'AIC':>14}{'BIC':>14}{'hold-out NRMSE*':>16}{'fit s':>8}"
            f"{'converged':>11}"
        )
        lines = [head]
        for row in self.rows:
            mark = "*" if row["damping"] == self.chosen else " "
            lines.append(
                f"{mark} {row['damping']:<24}{row['chi2_per_dof']:10.3f}{row['aic']:14.6g}{row['bic']:14.6g}"
                f"{score_text(row):>16}{row['fit_s']:8.1f}{'yes' if row['converged'] else 'no':>11}"
            )
        return "\n".join(lines)


def holdout_score(result):
    """Mean over the hold-out and validation predictions, and over their channels that move
    above the noise, of the noise-corrected NRMSE (`nrmse_signal`: plain NRMSE would rank
    channels at their noise floor); None if there is none, inf if one failed."""
    scores = []
    for entry in result.metrics["predictions"]:
        if entry["kind"] not in ("holdout", "validation"):
            continue
        if entry["nrmse_signal"] is None:
            return math.inf
        scores += [v for v in entry["nrmse_signal"] if v is not None]
    return float(np.mean(scores)) if scores else None


def holdout_state(result):
    """What `holdout_score` rests on: `"scored"`, `"failed"` (a prediction failed), `"below
    noise"` (no held-out channel moves above its noise: a log that ends at rest) or `"none"`
    (no hold-out or validation prediction)."""
    score = holdout_score(result)
    if score is None:
        held = any(entry["kind"] in ("holdout", "validation") for entry in result.metrics["predictions"])
        return "below noise" if held else "none"
    return "failed" if math.isinf(score) else "scored"


def comparison_row(name, result, seconds):
    """One table row: chi^2/dof, AIC and BIC (`cost + 2k`, `cost + k ln n`, k counting every
    fitted number, segment states included), hold-out NRMSE, fit time."""
    k = result.free.size + (int(np.size(result.variables.states)) if result.problem.free_states else 0)
    n, cost = result.metrics["n_residuals"], result.metrics["cost"]
    score = holdout_score(result)
    return {
        "damping": name,
        "free": list(result.labels),
        "converged": result.converged,
        "chi2_per_dof": result.metrics["chi2_per_dof"],
        "cost": cost,
        "n_parameters": k,
        "aic": cost + 2 * k,
        "bic": cost + k * math.log(n),
        "holdout_nrmse": None if score is None or not math.isfinite(score) else score,
        "holdout": holdout_state(result),
        "fit_s": seconds,
    }


def score_text(row):
    """A row's hold-out score as shown: the NRMSE*, or why there is none."""
    return row.get("holdout", "failed") if row["holdout_nrmse"] is None else f"{row['holdout_nrmse']:.4f}"


def outcome(row):
    """A table row in one line, said as its candidate ends: chi^2/dof, hold-out score,
    convergence, fit time."""
    state = "converged" if row["converged"] else "not converged"
    return f"chi^2/dof {row['chi2_per_dof']:.3f}, hold-out NRMSE* {score_text(row)}, {state}, {row['fit_s']:.1f} s"


def choose(rows):
    """`(label, reason)`: the lowest hold-out NRMSE, else the lowest BIC, with why no hold-out
    scored (every prediction failed, nothing held out moves above the noise, or no hold-out)."""
    scored = [row for row in rows if row["holdout_nrmse"] is not None]
    if scored:
        best = min(scored, key=lambda row: row["holdout_nrmse"])
        others = sorted(row["holdout_nrmse"] for row in scored if row is not best)
        margin = f" (next best {others[0]:.4f})" if others else ""
        return best[
            "damping"
        ], f"lowest hold-out NRMSE* {best['holdout_nrmse']:.4f}{margin} (* noise-corrected)"
    best = min(rows, key=lambda row: row["bic"])
    states = {row.get("holdout", "failed") for row in rows}
    (state,) = states if len(states) == 1 else ("mixed",)
    cause = {"below noise": "the held-out data do not move above the noise", "none": "no hold-out data"}
    why = cause.get(state, "no hold-out prediction succeeded")
    return best["damping"], f"{why}: lowest BIC {best['bic']:.6g}"


def select_damping(
    logs, candidates, *, free, fixed=None, holdout=0.0, validate=None, progress=None, **fit_kwargs
):
    """Fit each dissipation candidate and pick one by hold-out error.

    **Arguments:** `logs` as for `fit`; `candidates`: a spec such as `"auto"` or
    `"viscous,rayleigh+material"`, or a list; `free`, `fixed`: as for `fit` (the dissipation
    fields are set per candidate); `holdout`, `validate`: the data predicted to score the
    candidates (neither given: `AUTO_HOLDOUT` of each log is held out, then the chosen
    candidate is refitted on the whole logs, starting from its estimate); `progress(message)`;
    further keyword arguments go to `fit`. **Returns:** a `Selection`.
    """
    from jaxsoft.identify.fit import fit

    say = progress or (lambda message: None)
    scoring = holdout
    if not holdout and not validate:
        scoring = AUTO_HOLDOUT
        say(f"damping selection: holding out the last {AUTO_HOLDOUT:.0%} of each log to score the candidates")
    if names_auto(candidates):
        say(
            f"damping auto: {', '.join(AUTO)} (material alone is left out: a diagonal damping like "
            "viscous, it fitted what viscous fitted on every Cosserat log; name it to fit it)"
        )
    candidates = parse_candidates(candidates)
    # One compilation of the Gauss-Newton programs serves every candidate (`shared_programs`).
    programs = SharedPrograms(tuple(apply_candidate(candidate, free, fixed)[0] for candidate in candidates))
    common = dict(
        free=free, fixed=fixed, validate=validate, progress=say, share_programs=programs, **fit_kwargs
    )
    results, rows = {}, []
    for candidate in candidates:
        name = label(candidate)
        say(f"damping candidate {name}")
        begin = time.perf_counter()
        results[name] = fit(logs, damping=name, holdout=scoring, **common)
        rows.append(comparison_row(name, results[name], time.perf_counter() - begin))
        say(f"damping candidate {name} done: {outcome(rows[-1])}")
    chosen, reason = choose(rows)
    if scoring != holdout:
        say(f"damping {chosen} chosen ({reason}): refitting it on the whole logs, from its estimate")
        results[chosen] = fit(logs, damping=chosen, holdout=holdout, **(common | {"init": results[chosen]}))
        reason += f"; then refitted on the whole logs (the scores held out the last {scoring:.0%})"
    return Selection(results, rows, chosen, reason, scoring)


def fit_or_select(logs, damping=None, **settings):
    """`(FitResult, Selection or None)`: one `fit` for None or a single candidate, else
    `select_damping` over the candidates (`damping` as for `parse_candidates`)."""
    from jaxsoft.identify.fit import fit

    candidates = None if damping is None else parse_candidates(damping)
    if candidates is None or len(candidates) == 1:
        return fit(logs, damping=None if candidates is None else label(candidates[0]), **settings), None
    chosen = select_damping(logs, candidates, **settings)
    return chosen.result, chosen
