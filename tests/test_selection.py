"""Dissipation-model selection (`identify/selection.py`) without fitting: candidates parsed,
rows scored (AIC, BIC, hold-out NRMSE), the choice and its reason, and the order of fits
`select_damping` asks for (`fit` replaced by a recorder). Fast, for the mutation run (issue
15, `benchmarks/mutation.py`); `test_dissipation.py` fits the real candidates.
"""

import math
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from jaxsoft.identify import selection
from jaxsoft.identify.selection import (
    AUTO,
    AUTO_HOLDOUT,
    apply_candidate,
    choose,
    comparison_row,
    fit_or_select,
    holdout_score,
    holdout_state,
    parse_candidate,
    parse_candidates,
    select_damping,
)
from jaxsoft.identify.shared_programs import SharedPrograms
from jaxsoft.params import Params


def fake_result(cost=10.0, n_residuals=100, n_free=2, states=(3, 4), free_states=True, predictions=()):
    """What `comparison_row` reads of a `FitResult`."""
    return SimpleNamespace(
        free=SimpleNamespace(size=n_free),
        labels=[f"p{i}" for i in range(n_free)],
        variables=SimpleNamespace(states=np.zeros(states)),
        problem=SimpleNamespace(free_states=free_states),
        converged=True,
        metrics={"n_residuals": n_residuals, "cost": cost, "chi2_per_dof": cost / n_residuals,
                 "predictions": list(predictions)},
    )  # fmt: skip


def prediction(kind, nrmse):
    return {"kind": kind, "nrmse_signal": nrmse}


# -- candidates --


def test_a_candidate_is_its_models_in_the_canonical_order():
    assert parse_candidate("material + viscous") == ("viscous", "material")
    assert parse_candidate(("rayleigh",)) == ("rayleigh",)
    assert parse_candidates(["viscous", "viscous", "rayleigh"]) == [("viscous",), ("rayleigh",)]
    assert parse_candidates("auto") == [("viscous",), ("rayleigh",), ("rayleigh", "material")]
    for bad in ("", "viscous+", "kelvin"):
        with pytest.raises(ValueError, match="expected viscous, rayleigh, material or a sum"):
            parse_candidate(bad)
    with pytest.raises(ValueError, match="damping: no candidate given"):
        parse_candidates([])


def test_a_candidate_frees_its_fields_and_zeroes_the_other_dissipation():
    free, fixed = apply_candidate(("viscous", "material"), ("kb", "rayleigh"), None)
    assert free == ("kb", "damping", "loss_time") and fixed == {"rayleigh": 0.0}
    truth = Params(mass=[0.4], kb=2.0, ke=600.0, rest_length=0.35, damping=[1.0, 0.05], rayleigh=0.5)
    free, fixed = apply_candidate(("rayleigh",), ("kb",), truth)  # a full Params: its own field freed
    assert free == ("kb", "rayleigh") and "rayleigh" not in fixed
    np.testing.assert_array_equal(fixed["damping"], [1.0, 0.05])


# -- scores and the choice --


def test_holdout_score_averages_the_held_out_channels_above_the_noise():
    preds = [
        prediction("fit", [9.0]),
        prediction("holdout", [0.1, None]),
        prediction("validation", [0.3, 0.2]),
    ]
    assert holdout_score(fake_result(predictions=preds)) == pytest.approx(0.2)
    assert holdout_score(fake_result(predictions=[prediction("fit", [0.1])])) is None
    failed = [prediction("holdout", [0.1]), prediction("validation", None)]
    assert holdout_score(fake_result(predictions=failed)) == math.inf
    at_rest = [prediction("holdout", [None, None])]  # nothing held out moves above the noise
    assert holdout_score(fake_result(predictions=at_rest)) is None
    states = [
        holdout_state(fake_result(predictions=p))
        for p in (preds, failed, at_rest, [prediction("fit", [0.1])])
    ]
    assert states == ["scored", "failed", "below noise", "none"]


def test_a_row_counts_the_segment_states_in_aic_and_bic():
    row = comparison_row("viscous", fake_result(cost=10.0, n_residuals=100, n_free=2), 1.5)
    assert row["n_parameters"] == 2 + 12 and row["aic"] == 10.0 + 2 * 14
    assert row["bic"] == pytest.approx(10.0 + 14 * math.log(100))
    assert row["chi2_per_dof"] == 0.1 and row["free"] == ["p0", "p1"] and row["fit_s"] == 1.5
    assert row["holdout_nrmse"] is None and row["damping"] == "viscous" and row["converged"]
    fixed_states = comparison_row("viscous", fake_result(free_states=False), 0.0)
    assert fixed_states["n_parameters"] == 2
    failed = comparison_row("x", fake_result(predictions=[prediction("holdout", None)]), 0.0)
    assert failed["holdout_nrmse"] is None  # a failed prediction scores nothing (not inf in JSON)


def row(name, nrmse, bic):
    return {"damping": name, "holdout_nrmse": nrmse, "bic": bic}


def test_the_lowest_holdout_error_wins_else_the_lowest_bic():
    chosen, reason = choose([row("a", 0.3, 1.0), row("b", 0.1, 9.0), row("c", None, 0.0), row("d", 0.2, 5.0)])
    assert chosen == "b" and reason == "lowest hold-out NRMSE* 0.1000 (next best 0.2000) (* noise-corrected)"
    assert choose([row("a", 0.3, 1.0)]) == ("a", "lowest hold-out NRMSE* 0.3000 (* noise-corrected)")
    chosen, reason = choose([row("a", None, 7.0), row("b", None, 3.0), row("c", None, 5.0)])
    assert chosen == "b" and reason == "no hold-out prediction succeeded: lowest BIC 3"
    # A log that ends at rest (free decay, sag): its hold-out scores nothing, and the reason says why.
    at_rest = [
        row("a", None, 7.0) | {"holdout": "below noise"},
        row("b", None, 3.0) | {"holdout": "below noise"},
    ]
    assert choose(at_rest) == ("b", "the held-out data do not move above the noise: lowest BIC 3")
    assert choose([row("a", None, 2.0) | {"holdout": "none"}])[1] == "no hold-out data: lowest BIC 2"
    mixed = [row("a", None, 7.0) | {"holdout": "below noise"}, row("b", None, 3.0)]
    assert choose(mixed)[1] == "no hold-out prediction succeeded: lowest BIC 3"


def test_the_table_marks_the_chosen_candidate():
    rows = [comparison_row("viscous", fake_result(predictions=[prediction("holdout", [0.25])]), 2.0),
            comparison_row("rayleigh", fake_result(predictions=[prediction("holdout", None)]), 3.0)]  # fmt: skip
    rows[1]["converged"] = False
    lines = selection.Selection({}, rows, "viscous", "", 0.25).table().splitlines()
    header = ["damping", "chi2/dof", "AIC", "BIC", "hold-out", "NRMSE*", "fit", "s", "converged"]
    assert lines[0].split() == header
    assert lines[1].split()[:3] == ["*", "viscous", "0.100"]
    assert lines[1].split()[-3:] == ["0.2500", "2.0", "yes"]
    assert lines[2].startswith("  rayleigh") and lines[2].split()[-3:] == ["failed", "3.0", "no"]
    assert len({len(line) for line in lines}) == 1  # aligned
    rows[1] = comparison_row("rayleigh", fake_result(predictions=[prediction("holdout", [None])]), 3.0)
    line = selection.Selection({}, rows, "viscous", "", 0.25).table().splitlines()[2]
    assert line.split()[-4:] == ["below", "noise", "3.0", "yes"]


# -- select_damping's fits (fit replaced) --


@pytest.fixture
def fits(monkeypatch):
    """The `fit` calls made, as `(damping, holdout, kwargs)`; each result's hold-out score is
    the candidate's entry of `scores` (None: no hold-out prediction)."""
    calls, scores = [], {"viscous": 0.4, "rayleigh": 0.2, "material": 0.3}

    def fake_fit(logs, *, damping, holdout=0.0, **kwargs):
        calls.append((damping, holdout, kwargs))
        score = scores.get(damping)
        preds = [] if score is None or not holdout else [prediction("holdout", [score])]
        return fake_result(cost=len(calls), predictions=preds)

    monkeypatch.setattr(sys.modules["jaxsoft.identify.fit"], "fit", fake_fit)
    return calls


def test_without_a_holdout_the_candidates_are_scored_on_one_then_the_winner_refitted(fits):
    said = []
    chosen = select_damping(["log"], "viscous,rayleigh", free=("kb",), progress=said.append, max_iter=7)
    assert [(c[0], c[1]) for c in fits] == [
        ("viscous", AUTO_HOLDOUT),
        ("rayleigh", AUTO_HOLDOUT),
        ("rayleigh", 0.0),
    ]
    assert all(c[2]["free"] == ("kb",) and c[2]["max_iter"] == 7 for c in fits)
    # every fit's programs are laid out for both candidates' free sets: one compilation serves all
    shared = SharedPrograms((("kb", "damping"), ("kb", "rayleigh")))
    assert all(c[2]["share_programs"] == shared for c in fits)
    assert chosen.chosen == "rayleigh" and chosen.holdout == AUTO_HOLDOUT
    assert chosen.result.metrics["cost"] == 3  # the refit, not the scored fit
    assert "init" not in fits[0][2] and "init" not in fits[1][2]
    assert fits[2][2]["init"].metrics["cost"] == 2  # the refit starts from the scored rayleigh fit
    assert chosen.reason.endswith("; then refitted on the whole logs (the scores held out the last 25%)")
    assert said[0] == "damping selection: holding out the last 25% of each log to score the candidates"
    done = [line for line in said if " done: " in line]
    assert done[0].startswith(
        "damping candidate viscous done: chi^2/dof 0.010, hold-out NRMSE* 0.4000, converged, "
    )
    assert done[1].startswith("damping candidate rayleigh done: chi^2/dof 0.020, hold-out NRMSE* 0.2000, ")
    assert len(done) == 2 and said.index(done[0]) < said.index("damping candidate rayleigh")
    assert "damping rayleigh chosen (lowest hold-out NRMSE* 0.2000" in said[-1]
    assert [row["damping"] for row in chosen.rows] == ["viscous", "rayleigh"]


def test_the_candidates_start_from_a_given_init_and_the_refit_from_its_estimate(fits):
    select_damping(["log"], "viscous,rayleigh", free=("kb",), init={"kb": 2.0})
    assert [c[2]["init"] for c in fits[:2]] == [{"kb": 2.0}] * 2
    assert fits[2][2]["init"].metrics["cost"] == 2


def test_with_a_holdout_or_validation_logs_nothing_is_refitted(fits):
    chosen = select_damping(["log"], "auto", free=("kb",), holdout=0.3)
    assert [c[1] for c in fits] == [0.3] * len(AUTO) and chosen.chosen == "rayleigh" and chosen.holdout == 0.3
    assert "refitted" not in chosen.reason
    fits.clear()
    select_damping(["log"], "viscous,material", free=("kb",), validate=["other"])
    assert [(c[0], c[1], c[2]["validate"]) for c in fits] == [
        ("viscous", 0.0, ["other"]),
        ("material", 0.0, ["other"]),
    ]


def test_auto_says_which_candidates_it_fits_and_why_not_material(fits):
    said = []
    select_damping(["log"], "auto", free=("kb",), holdout=0.3, progress=said.append)
    assert [c[0] for c in fits] == ["viscous", "rayleigh", "rayleigh+material"]
    assert said[0].startswith("damping auto: viscous, rayleigh, rayleigh+material (material alone is left out")
    said.clear()
    select_damping(["log"], "viscous,material", free=("kb",), holdout=0.3, progress=said.append)
    assert not any(line.startswith("damping auto") for line in said)


def test_fit_or_select_fits_once_for_one_candidate(fits):
    result, chosen = fit_or_select(["log"], "viscous", free=("kb",))
    assert chosen is None and [(c[0], c[1]) for c in fits] == [("viscous", 0.0)]
    fits.clear()
    result, chosen = fit_or_select(["log"], None, free=("kb",), holdout=0.1)
    assert chosen is None and [(c[0], c[1]) for c in fits] == [(None, 0.1)]
    fits.clear()
    result, chosen = fit_or_select(["log"], "viscous,rayleigh", free=("kb",), holdout=0.2)
    assert chosen.chosen == "rayleigh" and result is chosen.result and len(fits) == 2
