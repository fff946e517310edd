"""The seed paper's section V runs, checked against its claims and MODEL.md section 4."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft import Paper2007, paper, simulate
from jaxsoft.control import tracking_error
from jaxsoft.integrate import NONPOSITIVE_LENGTH


def test_run1_without_gravity_length_change_under_5mm():
    """Paper V-A: 'changes in the section lengths ... less than 5 mm' (MODEL.md: about
    2.7, 1.7, 1.1 mm over 30 s with gravity off), and the input's effect on the
    curvatures decreases from kappa3 to kappa2 to kappa1."""
    model, params = Paper2007(3), paper.paper_params(gravity=0.0)
    q0, qd0 = paper.initial_state()
    tau6 = paper.run1_input()

    def rollout(scale):  # scale 1: the paper's run; scale 0: the unforced arm
        return simulate(model, params, q0, qd0, lambda t, q, qd: scale * tau6(t), dt=2e-2, t1=30.0).q

    forced, free = jax.vmap(rollout)(jnp.array([1.0, 0.0]))
    d = np.asarray(forced[:, :3])
    change_mm = 1e3 * np.max(np.abs(d - d[0]), axis=0)
    np.testing.assert_allclose(change_mm, [2.695, 1.723, 1.081], atol=0.01)
    assert np.all(change_mm < 5.0)
    effect = np.max(np.abs(np.asarray(forced - free)[:, 3:]), axis=0)
    assert effect[2] > effect[1] > effect[0] > 0.01
    # The curvatures themselves are dominated by the bending pre-stress (MODEL.md 3):
    # kappa1 swings to ~54 1/m without any input.
    assert np.max(np.asarray(free[:, 3])) > 50.0


def test_run1_with_gravity_collapses():
    """MODEL.md section 4: with m = 1 kg and g = 9.81, kb = 0.001 cannot hold the arm."""
    traj = paper.run1(gravity=9.81, dt=2e-3, t1=10.0, save_every=10)
    assert int(traj.status.code) == NONPOSITIVE_LENGTH
    assert 5.0 < float(traj.status.time) < 7.0
    d = np.asarray(traj.q[:, :3])
    assert np.nanmax(np.abs(d - d[0])) > 1.0  # lengths change by about 1 m before collapse
    assert np.all(np.isnan(d[-1]))


def test_run2_error_matches_closed_form():
    """Computed torque with the plant's model: e'' + e' + 100 e = 0 exactly, whatever M
    and N are; the simulated error must match the closed form to ~1e-8 (MODEL.md 4)."""
    traj = paper.run2(gravity=0.0, dt=1e-3, t1=0.5, save_every=10)
    assert traj.message() == "ok"
    e, _ = tracking_error(paper.run2_desired, traj)
    q0, qd0 = paper.initial_state()
    e0 = paper.run2_desired(0.0) - q0
    edot0 = jax.jvp(paper.run2_desired, (0.0,), (1.0,))[1] - qd0
    exact = paper.exact_error(traj.t, e0, edot0)
    assert float(jnp.max(jnp.abs(e - exact))) < 1e-8
    norms = np.max(np.abs(np.asarray(e)), axis=1)
    np.testing.assert_allclose(norms[0], 2.99, atol=1e-12)


def test_exact_error_at_paper_times():
    """The closed form gives ||e||_inf ~ 2.99, 1.58, 0.52, 0.23, 0.015 at 0, 1, 2, 5, 10 s."""
    q0, qd0 = paper.initial_state()
    e0 = paper.run2_desired(0.0) - q0
    edot0 = jax.jvp(paper.run2_desired, (0.0,), (1.0,))[1] - qd0
    e = paper.exact_error(jnp.array([0.0, 1.0, 2.0, 5.0, 10.0]), e0, edot0)
    np.testing.assert_allclose(np.max(np.abs(e), axis=1), [2.99, 1.582, 0.5235, 0.2284, 0.01535], rtol=2e-3)
