"""Identification: recovery from noisy logs, interval coverage, mismatched models, CLI.

The fits use a one-section PCC arm (10 s at 50 Hz, 1 % noise on q) so that one compiled
rollout serves every test in the file; `data/make_synthetic.py` and the bundled logs
exercise three sections (see identify/README.md and benchmarks/bench_identify.py).
"""

import dataclasses
import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import PCC, InputTable, Params, simulate
from jaxsoft.cli import main
from jaxsoft.identify import fit
from jaxsoft.identify.equation_error import initialize
from jaxsoft.identify.parameterization import FreeSet
from jaxsoft.identify.segments import make_segments
from jaxsoft.io import Log, write_log

MODEL = PCC(1)
TRUE = Params(mass=[0.4], kb=2.0, ke=600.0, rest_length=0.35, damping=[1.0, 0.05])
DT, DURATION = 0.02, 10.0
MASS = {"section_mass_kg": [0.4]}


def inputs(seed=0):
    rng = np.random.default_rng(seed)
    freq = jnp.asarray(rng.uniform(0.2, 2.5, (4, 2)))
    phase = jnp.asarray(rng.uniform(0, 2 * np.pi, (4, 2)))
    offset, amp = jnp.array([8.0, 2.0]), jnp.array([1.5, 0.25])
    return lambda t, q, qd: offset + amp * jnp.sum(jnp.sin(2 * jnp.pi * freq * t + phase), axis=0)


def clean_log(hidden_stiffening=0.0):
    """Simulated through the inputs sampled at the log's rate and linearly interpolated:
    the input model the fit assumes (a log records tau only at its samples). With
    `hidden_stiffening` c, the arm also feels an unlogged force `-c kappa^3` (N m^2): a
    hardening bending law the PCC model cannot reproduce."""
    q0 = jnp.concatenate([TRUE.rest_length, jnp.zeros(1)])
    t = jnp.arange(round(DURATION / DT) + 1) * DT
    table = InputTable(t, jax.vmap(inputs(), (0, None, None))(t, q0, q0))
    plant = lambda t_, q, qd: table(t_) - hidden_stiffening * jnp.array([0.0, 1.0]) * q[1] ** 3
    traj = simulate(MODEL, TRUE, q0, jnp.zeros(2), plant, dt=1e-3, t1=DURATION, save_every=int(DT / 1e-3))
    assert bool(traj.ok), traj.message()
    return np.asarray(traj.t), np.asarray(traj.q), np.asarray(jax.vmap(table)(jnp.asarray(traj.t)))


@pytest.fixture(scope="module")
def clean():
    return clean_log()


def noisy(clean, seed, fraction=0.01):
    t, q, tau = clean
    sigma = fraction * np.std(q, axis=0)
    q = q + np.random.default_rng(seed).normal(size=q.shape) * sigma
    return Log(t=t, q=q, tau=tau, qd=None, meta={**MASS, "noise_std": sigma.tolist()}, source=f"seed{seed}")


def test_equation_error_is_exact_on_clean_data(clean):
    """The regressor is exact: noise-free data give the truth up to derivative error."""
    t, q, tau = clean
    log = Log(t=t, q=q, tau=tau, qd=None, meta=MASS, source="clean")
    base = TRUE.replace(kb=1.0, ke=100.0, rest_length=0.3, damping=0.1)
    start = initialize(MODEL, [log], FreeSet(("kb", "ke", "rest_length", "damping"), 1), base)
    est = start.params
    assert start.rank == 5 and not start.warnings
    for name, tol in (("kb", 1e-2), ("ke", 1e-2), ("rest_length", 1e-4), ("damping", 5e-2)):
        np.testing.assert_allclose(getattr(est, name), getattr(TRUE, name), rtol=tol, err_msg=name)


def test_recovers_truth_from_three_times_away(clean):
    start = TRUE.replace(
        kb=3 * TRUE.kb, ke=TRUE.ke / 3, rest_length=3 * TRUE.rest_length, damping=3 * TRUE.damping
    )
    result = fit(noisy(clean, 0), model=MODEL, init=start, open_loop=False)
    assert result.converged, result.message
    for name, tol in (("kb", 0.02), ("ke", 0.02), ("rest_length", 0.02), ("damping", 0.10)):
        np.testing.assert_allclose(getattr(result.params, name), getattr(TRUE, name), rtol=tol, err_msg=name)
    assert 0.8 < result.metrics["chi2_per_dof"] < 1.2  # residuals at the noise level
    assert not result.warnings


def test_a_fit_names_the_entries_a_still_coordinate_cannot_show(clean):
    # The length's motion 4 times below its noise (signal / noise 0.25, and the sample
    # variance of 350 samples scatters by +-0.08 of the noise's): its stiffness and dashpot
    # come out with intervals, but the data do not show them, and the fit says so. Only the
    # fitted samples count: in the held-out 30 % the length moves by 10 noise stds.
    log = noisy(clean, 0, np.array([4.0, 0.01]))
    stop, sigma = round(0.7 * log.t.size), log.meta["noise_std"][0]
    q = log.q.copy()
    q[stop:, 0] += 10 * sigma * np.sin(2 * np.pi * log.t[stop:])
    result = fit(dataclasses.replace(log, q=q), model=MODEL, init=TRUE, open_loop=False, holdout=0.3)
    (unseen,) = [w for w in result.warnings if "act on coordinates that show no signal" in w]
    assert unseen.startswith("ke[1], damping[1] act on coordinates"), unseen
    assert float(re.search(r"\(signal / noise: d1 (\d\.\d\d); 0\.5 needed\)", unseen).group(1)) < 0.5


def test_intervals_cover_truth_in_at_least_16_of_20_seeds(clean):
    """Gauss-Newton 95 % intervals: each parameter's interval holds the truth in >= 16 of
    20 noise seeds (binomial(20, 0.95): P(< 16) = 0.3 %)."""
    hits = {name: 0 for name in ("kb", "ke", "rest_length", "damping")}
    for seed in range(20):
        result = fit(noisy(clean, 100 + seed), model=MODEL, init=TRUE, open_loop=False)
        for name in hits:
            inside = (result.ci95_low[name] <= np.asarray(getattr(TRUE, name))) & (
                np.asarray(getattr(TRUE, name)) <= result.ci95_high[name]
            )
            hits[name] += int(np.all(inside))
    assert min(hits.values()) >= 16, hits


def test_a_fit_starts_from_an_earlier_fit_of_the_same_arm(clean):
    """`init=FitResult`: its estimate of the fields both fits free, its fitted states where it
    had the same segment (here the first 70 %), equation error and smoothed data elsewhere."""
    from jaxsoft.identify.fit import earlier_states

    log = noisy(clean, 3)
    first = fit(
        log, model=MODEL, free=("kb", "ke"), fixed={"rest_length": 0.35}, holdout=0.3, open_loop=False
    )
    again = fit(log, model=MODEL, init=first, fixed={"rest_length": 0.35}, open_loop=False, max_iter=1)
    for name in ("kb", "ke"):
        np.testing.assert_array_equal(getattr(again.init, name), getattr(first.params, name))
    # damping: not fitted before, so the equation error's estimate (within 50 % of the truth)
    np.testing.assert_allclose(again.init.damping, TRUE.damping, rtol=0.5)
    states = earlier_states(again.problem, first)
    kept = len(first.problem.segments.start)
    assert 0 < kept < len(again.problem.segments.start)
    np.testing.assert_array_equal(states[:kept], first.variables.states)
    np.testing.assert_array_equal(states[kept:], again.problem.segments.y0[kept:])
    assert not np.array_equal(first.variables.states, first.problem.segments.y0)
    elsewhere = make_segments([noisy(clean, 4)], again.problem.segments.length, [np.ones(2)])
    unmatched = earlier_states(dataclasses.replace(again.problem, segments=elsewhere), first)
    np.testing.assert_array_equal(unmatched, elsewhere.y0)  # another noise draw: no state carried
    two = Params(
        mass=[0.4, 0.4], kb=[2.0, 2.0], ke=[600.0, 600.0], rest_length=[0.35, 0.35], damping=[1.0] * 4
    )
    two_sections = dataclasses.replace(first, params=two)
    with pytest.raises(ValueError, match=r"earlier fit's kb has shape \(2,\), this arm's \(1,\)"):
        fit(log, model=MODEL, init=two_sections, open_loop=False)


def test_a_partial_init_starts_the_other_free_fields_from_the_equation_error(clean):
    """`init={"kb": 2.0}` (the truth) with ke, rest length and damping free too: kb as given,
    the others from the equation error made with kb held there (not `base`'s placeholders)."""
    from jaxsoft.identify.fit import starting_point
    from jaxsoft.identify.problem import make_problem

    log = noisy(clean, 0)
    free = ("kb", "ke", "rest_length", "damping")
    problem = make_problem([log], model=MODEL, free=free)
    start, _ = starting_point(problem, [log], {"kb": 2.0}, 0.05)
    np.testing.assert_allclose(start.params.kb, [2.0], rtol=1e-12)
    held = initialize(MODEL, [log], FreeSet(free[1:], 1), problem.base.replace(kb=2.0))
    for name in free[1:]:
        np.testing.assert_allclose(getattr(start.params, name), getattr(held.params, name), rtol=1e-12)
    np.testing.assert_allclose(start.params.ke, TRUE.ke, rtol=0.05)
    assert abs(float(problem.base.ke[0]) / TRUE.ke - 1) > 0.5  # the placeholder is far from it


def test_cli_init_starts_from_the_fields_an_earlier_fit_fitted(tmp_path, clean, capsys):
    """`--init params.json`: the fields its `free` list names (kb, at the truth) start there;
    ke, which it holds but did not fit, starts from the equation error (near the truth)."""
    log = noisy(clean, 8)
    write_log(tmp_path / "arm.csv", log.t, log.q, log.tau, metadata=log.meta)
    earlier = {"model": "PCC", "n_sections": 1, "free": ["kb[1]"], "mass": [0.4], "kb": [2.0], "ke": [60.0],
               "rest_length": [0.35], "damping": [1.0, 0.05], "gravity": 9.81}  # fmt: skip
    (tmp_path / "params.json").write_text(json.dumps(earlier))
    job = tmp_path / "job.toml"
    job.write_text('free = ["kb", "ke", "rest_length", "damping"]\n[init]\nkb = 9.0\n[fit]\nmax_iter = 1\n')
    out = tmp_path / "run"
    args = ["identify", str(tmp_path / "arm.csv"), "--config", str(job), "--out", str(out), "--no-plots"]
    assert main([*args, "--init", str(tmp_path / "params.json")]) == 0
    start = json.loads((out / "metrics.json").read_text())["initial_estimate"]
    assert start["kb"] == [2.0]  # over the job's [init]
    np.testing.assert_allclose(start["ke"], TRUE.ke, rtol=0.05)
    two = earlier | {"n_sections": 2, "mass": [0.4] * 2, "kb": [2.0] * 2, "ke": [60.0] * 2,
                     "rest_length": [0.35] * 2, "damping": [1.0] * 4}  # fmt: skip
    (tmp_path / "two.json").write_text(json.dumps(two))
    assert main([*args, "--force", "--init", str(tmp_path / "two.json")]) != 0
    assert "two.json is a fit of 2 sections" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text(json.dumps(earlier | {"free": ["kb[1"]}))
    assert main([*args, "--force", "--init", str(tmp_path / "bad.json")]) != 0
    assert "holds an entry that is not 'field' or 'field[i]'" in capsys.readouterr().err


def test_mismatched_model_converges_and_reports_misfit():
    """Data with an unmodelled hardening bending law, fitted with PCC from the equation-error start."""
    t, q, tau = clean_log(hidden_stiffening=0.02)
    sigma = 0.01 * np.std(q, axis=0)
    log = Log(
        t=t,
        q=q + np.random.default_rng(5).normal(size=q.shape) * sigma,
        tau=tau,
        qd=None,
        meta={**MASS, "noise_std": sigma.tolist()},
        source="paper2007",
    )
    result = fit(log, model=MODEL, free=("kb", "ke", "rest_length", "damping"))
    assert result.converged, result.message
    assert result.metrics["chi2_per_dof"] > 2.0  # the misfit is reported, not hidden
    prediction = result.metrics["predictions"][0]
    assert prediction["ok"] and np.all(np.isfinite(prediction["nrmse"]))
    assert np.all(np.isfinite(result.std_error["kb"]))


def test_cli_end_to_end(tmp_path, clean):
    log = noisy(clean, 7)
    write_log(tmp_path / "arm.csv", log.t, log.q, log.tau, metadata=log.meta)
    job = tmp_path / "job.toml"
    job.write_text('free = ["kb", "ke", "rest_length", "damping"]\n[fit]\nsegment_s = 0.5\n')
    before = (tmp_path / "arm.csv").read_bytes()
    out = tmp_path / "run"
    assert main(["identify", str(tmp_path / "arm.csv"), "--config", str(job), "--out", str(out)]) == 0
    params = json.loads((out / "params.json").read_text())
    restored = Params(**{k: params[k] for k in ("mass", "kb", "ke", "rest_length", "damping", "gravity")})
    np.testing.assert_allclose(restored.kb, TRUE.kb, rtol=0.02)
    assert params["free"] == ["kb[1]", "ke[1]", "rest_length[1]", "damping[1]", "damping[2]"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["converged"] and metrics["predictions"][0]["kind"] == "open_loop"
    assert {p.name for p in out.glob("*.png")} == {
        "loss.png",
        "fit_0.png",
        "residuals_0.png",
        "open_loop_1.png",
    }
    assert (tmp_path / "arm.csv").read_bytes() == before
    assert (
        main(["identify", str(tmp_path / "arm.csv"), "--out", str(out)]) == 2
    )  # no overwrite without --force
