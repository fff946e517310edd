"""Dissipation models: joint viscous, Rayleigh (`rayleigh M qd`) and Kelvin-Voigt (`loss_time`).

Each is checked against its definition (docs/dissipation.md): the equations of motion
against the nested-autodiff Lagrangian with the dissipation written out independently, the
dissipated power against `qd^T D qd` and the energy a damped rollout loses, and each model's
fit against synthetic truth.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from random_arms import random_params
from test_identify import DT, DURATION, MASS, MODEL, inputs

from jaxsoft import PCC, InputTable, Paper2007, Params, simulate
from jaxsoft.dynamics import acceleration_autodiff, node_acceleration
from jaxsoft.identify import fit
from jaxsoft.io import Log

jax.config.update("jax_enable_x64", True)


def dissipative(rng, n):
    """Random params with all three dissipation models switched on."""
    return random_params(rng, n).replace(
        rayleigh=rng.uniform(0.1, 3.0), loss_time=rng.uniform(1e-3, 0.05, 2 * n)
    )


def states(rng, n):
    q = jnp.asarray(np.concatenate([rng.uniform(0.2, 0.5, n), rng.uniform(-4.0, 4.0, n)]))
    qd = jnp.asarray(rng.normal(size=2 * n))
    return q, qd, jnp.asarray(rng.normal(size=2 * n))


# N = 3 has every cross-section term (PCC(2) was dropped for the suite's time: 19 s cold).
@pytest.mark.parametrize("model", [PCC(3), Paper2007(3)], ids=["pcc3", "paper3"])
def test_acceleration_with_every_dissipation_matches_the_lagrangian_oracle(model):
    rng = np.random.default_rng(7)
    oracle, closed, nodes = (jax.jit(f, static_argnums=0) for f in (acceleration_autodiff, type(model).acceleration,
                                                                    node_acceleration))  # fmt: skip
    parts = jax.jit(lambda p, *x: jnp.stack(model.acceleration_parts(p, *(list(v) for v in x))))
    for _ in range(3):
        params = dissipative(rng, model.n_sections)
        q, qd, tau = states(rng, model.n_sections)
        reference = oracle(model, params, q, qd, tau)
        scale = float(jnp.max(jnp.abs(reference)))
        for qdd in (
            closed(model, params, q, qd, tau),
            nodes(model, params, q, qd, tau),
            parts(params, q, qd, tau),
        ):
            np.testing.assert_allclose(qdd, reference, rtol=1e-10, atol=1e-10 * scale)
        # Without the dissipation the oracle differs: the terms are not lost on the way.
        plain = params.replace(rayleigh=0.0, loss_time=0.0)
        assert float(jnp.max(jnp.abs(closed(model, plain, q, qd, tau) - reference))) > 1e-6 * scale


def test_dissipated_power_is_the_damping_force_times_the_rate_and_never_negative():
    model = PCC(3)

    @jax.jit
    def quantities(params, q, qd):
        # The damping force is what the dissipation adds to N(q, qd).
        plain = params.replace(damping=0.0, rayleigh=0.0, loss_time=0.0)
        force = model.dynamics_terms(params, q, qd)[1] - model.dynamics_terms(plain, q, qd)[1]
        generic = super(PCC, model).strain_stiffness(params, q)
        return qd @ force, model.dissipated_power(params, q, qd), model.strain_stiffness(params, q), generic, \
            model.damping_matrix(params, q)  # fmt: skip

    rng = np.random.default_rng(3)
    for _ in range(10):
        params = dissipative(rng, 3)
        q, qd, _ = states(rng, 3)
        work_rate, power, strain, generic, D = quantities(params, q, qd)
        np.testing.assert_allclose(float(work_rate), float(power), rtol=1e-11)
        assert float(power) >= 0.0
        # Kelvin-Voigt weights: [ke, kb d] in closed form, the elastic Hessian's diagonal.
        np.testing.assert_allclose(strain, jnp.concatenate([params.ke, params.kb * q[:3]]), rtol=1e-14)
        np.testing.assert_allclose(strain, generic, rtol=1e-12)
        # D(q) is symmetric positive semidefinite (so every rate loses energy).
        np.testing.assert_allclose(D, D.T, rtol=0, atol=1e-13 * float(jnp.max(jnp.abs(D))))
        assert float(jnp.min(jnp.linalg.eigvalsh(D))) >= 0.0


def test_energy_a_damped_free_rollout_loses_is_the_dissipated_work():
    """Power balance `d/dt (K + P) = -qd^T D qd` (no input), integrated along the rollout."""
    model = PCC(2)
    params = Params(mass=[0.3, 0.2], kb=[0.05, 0.03], ke=[20.0, 15.0], rest_length=[0.3, 0.25],
                    damping=[0.1, 0.2, 0.002, 0.001], rayleigh=0.8, loss_time=[0.01, 0.02, 0.03, 0.05])  # fmt: skip
    q0 = jnp.asarray([0.33, 0.22, 2.0, -3.0])
    dt, t1 = 1e-4, 1.0
    traj = simulate(model, params, q0, jnp.asarray([0.2, -0.1, 1.0, 0.5]), dt=dt, t1=t1)
    assert bool(traj.ok)
    energy = jax.jit(jax.vmap(lambda q, qd: model.total_energy(params, q, qd)))(traj.q, traj.qd)
    power = jax.jit(jax.vmap(lambda q, qd: model.dissipated_power(params, q, qd)))(traj.q, traj.qd)
    # Simpson's rule on the saved steps (an even number of intervals).
    work = dt / 3 * (power[0] + power[-1] + 4 * jnp.sum(power[1:-1:2]) + 2 * jnp.sum(power[2:-1:2]))
    lost = energy[0] - energy[-1]
    assert float(lost) > 0.5 * float(model.kinetic_energy(params, traj.q[0], traj.qd[0]))  # damped a lot
    np.testing.assert_allclose(float(lost), float(work), rtol=1e-7)


def test_params_check_and_broadcast_the_new_fields():
    p = Params(mass=[0.3, 0.2], kb=0.1, ke=10.0, rest_length=0.3, rayleigh=0.5, loss_time=0.01)
    assert p.rayleigh.shape == () and p.loss_time.shape == (4,)
    assert float(Params(mass=[0.3], kb=0.1, ke=10.0, rest_length=0.3).rayleigh) == 0.0
    with pytest.raises(ValueError, match="rayleigh must be non-negative"):
        p.replace(rayleigh=-1.0)
    with pytest.raises(ValueError, match=r"loss_time: expected shape \(4,\)"):
        p.replace(loss_time=[0.1, 0.2, 0.3])


# -- identification of each model ----------------------------------------------------------

BASE = Params(mass=[0.4], kb=2.0, ke=600.0, rest_length=0.35, damping=0.0)
TRUTHS = {
    "damping": BASE.replace(damping=[1.0, 0.05]),
    "rayleigh": BASE.replace(rayleigh=3.0),
    "loss_time": BASE.replace(loss_time=[2e-3, 0.07]),
}


def damped_log(truth, seed):
    q0 = jnp.concatenate([truth.rest_length, jnp.zeros(1)])
    t = jnp.arange(round(DURATION / DT) + 1) * DT
    table = InputTable(t, jax.vmap(inputs(), (0, None, None))(t, q0, q0))
    traj = simulate(MODEL, truth, q0, jnp.zeros(2), table, dt=1e-3, t1=DURATION, save_every=int(DT / 1e-3))
    assert bool(traj.ok), traj.message()
    q = np.asarray(traj.q)
    sigma = 0.01 * np.std(q, axis=0)
    q = q + np.random.default_rng(seed).normal(size=q.shape) * sigma
    tau = np.asarray(jax.vmap(table)(traj.t))
    meta = {**MASS, "noise_std": sigma.tolist()}
    return Log(t=np.asarray(traj.t), q=q, tau=tau, qd=None, meta=meta, source=f"seed{seed}")


@pytest.mark.parametrize("field", list(TRUTHS))
def test_each_dissipation_model_is_recovered_within_its_intervals(field):
    truth = TRUTHS[field]
    fixed = {"damping": [0.0, 0.0]} if field != "damping" else None
    result = fit(damped_log(truth, 1), model=MODEL, free=("kb", "ke", "rest_length", field), fixed=fixed,
                 open_loop=False, omega_dt=0.25)  # fmt: skip
    assert result.converged, result.message
    # Within 3 standard errors (in log space, as the fit's intervals): 12 entries over the three
    # fits would miss a 95 % interval about half the time by chance. The sub-steps are finer than
    # the default (omega_dt 0.25): at 1 % noise the intervals are so narrow (ke to 1e-4) that the
    # default's RK4 error would show as a bias.
    for name in ("kb", "ke", "rest_length", field):
        value = np.ravel(getattr(truth, name))
        estimate, std = np.ravel(getattr(result.params, name)), result.std_error[name]
        z = np.log(value / estimate) / (std / estimate)
        assert np.all(np.abs(z) < 3.0), (name, estimate, value, std)
        assert np.all(std < 0.1 * value), (name, std)  # the interval is informative


def test_a_dissipation_the_data_push_to_zero_stops_at_its_floor_by_bounded_steps():
    from jaxsoft.identify.problem import DISSIPATION_FLOORS, make_problem
    from jaxsoft.identify.solvers import MAX_LOG_STEP

    log = damped_log(TRUTHS["rayleigh"], 1)  # no material damping in the truth
    free = ("kb", "ke", "rest_length", "rayleigh", "loss_time")
    steps = []
    result = fit(log, model=MODEL, free=free, fixed={"damping": [0.0, 0.0]}, open_loop=False,
                 callback=lambda iteration, cost, lam, step: steps.append(step))  # fmt: skip
    assert result.converged, result.message
    # It gets there by steps of at most a factor e (MAX_LOG_STEP), not in one Gauss-Newton leap.
    assert len(steps) > 3 and max(steps) <= MAX_LOG_STEP * (1 + 1e-12), steps
    floor = DISSIPATION_FLOORS["loss_time"]
    # Without the floor the extension loss time ran off towards 0 in log space (1e-47 s on a
    # Cosserat log), with an interval of 0 to inf; at the floor it is held and said to be there.
    assert float(result.params.loss_time[0]) == pytest.approx(floor, rel=1e-12)
    assert np.isnan(result.std_error["loss_time"][0])
    assert any(w.startswith(f"loss_time[1] is at a bound ({floor:g})") for w in result.warnings), result.warnings
    assert abs(float(result.params.rayleigh) / 3.0 - 1) < 3 * result.std_error["rayleigh"][0] / 3.0
    # A bound the user gives replaces the floor; fields without a floor stay unbounded.
    problem = make_problem(log, model=MODEL, free=("kb", "damping", "rayleigh", "loss_time"),
                           bounds={"rayleigh": (0.5, 5.0)}, n_sub=1)  # fmt: skip
    parts = problem.free.slices()
    lower = np.exp(np.asarray(problem.lower))
    assert np.allclose(lower[parts["loss_time"]], floor) and lower[parts["rayleigh"]] == pytest.approx(0.5)
    assert np.all(lower[parts["kb"]] == 0) and np.all(lower[parts["damping"]] == 0)


# -- model selection -------------------------------------------------------------------------


def test_candidates_parse_and_set_the_dissipation_fields():
    from jaxsoft.identify.selection import AUTO, apply_candidate, only_free, parse_candidates

    assert parse_candidates("material+rayleigh, auto") == [("rayleigh", "material")] + [
        tuple(name.split("+")) for name in AUTO if name != "rayleigh+material"
    ]
    free, fixed = apply_candidate(("rayleigh",), ("kb", "damping", "ke"), {"loss_time": 0.01})
    assert free == ("kb", "ke", "rayleigh") and fixed == {"loss_time": 0.01, "damping": 0.0}
    # A job's bounds on a dissipation field the candidate does not fit are dropped, others kept.
    bounds = {"damping": (1e-6, 1.0), "kb": (1.0, 2.0), "rayleigh": (0.0, 5.0)}
    assert only_free(bounds, free) == {"kb": (1.0, 2.0), "rayleigh": (0.0, 5.0)}
    with pytest.raises(ValueError, match="damping model 'voigt'"):
        parse_candidates("viscous,voigt")
    with pytest.raises(ValueError, match=r"fits \['loss_time'\], which fixed also gives"):
        apply_candidate(("material",), ("kb",), {"loss_time": 0.01})


def test_identify_damping_picks_the_true_model_by_hold_out_error(tmp_path):
    import json

    from jaxsoft.cli import main
    from jaxsoft.io import write_log

    log = damped_log(TRUTHS["rayleigh"], 2)
    write_log(tmp_path / "arm.csv", log.t, log.q, log.tau, metadata=log.meta)
    out = tmp_path / "run"
    args = ["identify", str(tmp_path / "arm.csv"), "--free", "kb,ke,rest_length", "--damping", "viscous,rayleigh",
            "--holdout", "0.3", "--out", str(out), "--no-plots"]  # fmt: skip
    assert main(args) == 0
    selection = json.loads((out / "model_selection.json").read_text())
    params = json.loads((out / "params.json").read_text())
    rows = {row["damping"]: row for row in selection["candidates"]}
    assert selection["chosen"] == "rayleigh", rows
    assert rows["rayleigh"]["holdout_nrmse"] < rows["viscous"]["holdout_nrmse"]
    assert rows["rayleigh"]["aic"] < rows["viscous"]["aic"] and rows["rayleigh"]["chi2_per_dof"] < 1.5
    assert params["damping"] == [0.0, 0.0] and abs(params["rayleigh"] / 3.0 - 1) < 0.05
