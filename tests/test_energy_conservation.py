"""Energy conservation of the PCC arm under `jaxsoft.simulate` (RK4), and dissipation.

Protects: the dynamics being conservative (a wrong Coriolis term, or forces that are
not the gradient of the energy, make the drift independent of dt), the integrator's
order, and energy non-increase with viscous damping.
"""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxsoft
from jaxsoft.models.analysis import fastest_mode

T1 = 10.0
MODEL = jaxsoft.PCC(n_sections=3)
# Heavy and soft, so that the fastest mode is slow (about 11 rad/s) and 10 s takes a few
# thousand steps. Gravity off: the total energy is then the oscillation energy (>= 0,
# zero at rest), a meaningful denominator for a relative drift.
CONSERVATIVE = jaxsoft.Params(
    mass=1.0, kb=0.05, ke=5.0, rest_length=[0.35, 0.35, 0.40], damping=0.0, gravity=0.0
)
Q0 = jnp.asarray([0.37, 0.35, 0.40, 0.8, 0.0, 0.0])  # base section bent and stretched, released at rest


def energy_drift(params, q0, qd0, n_steps):
    """`max_t |E(t) - E(0)| / |E(0)|` over `T1` s with `n_steps` RK4 steps, and the trajectory."""
    traj = jaxsoft.simulate(MODEL, params, q0, qd0, dt=T1 / n_steps, t1=T1)
    assert traj.message() == "ok"
    energy = jax.jit(jax.vmap(lambda q, qd: MODEL.total_energy(params, q, qd)))(traj.q, traj.qd)
    return float(jnp.max(jnp.abs(energy - energy[0])) / jnp.abs(energy[0])), traj


def test_energy_drift_fourth_order_and_small():
    """Two step sizes: the fine one has omega_max dt <= 0.05 along the whole trajectory
    and a drift <= 1e-7; halving the step shrinks the drift as dt^p with 3.5 <= p <= 5.5.

    RK4's energy error has a bounded O(dt^4) part and a secular O(t dt^5) part (its
    numerical damping of the fast modes, |R(i omega dt)|^2 = 1 - (omega dt)^6 / 72);
    with ~100 periods of the fastest mode in 10 s the two are comparable, so the
    measured order lies between 4 and 5 (about 4.85 here). Non-conservative dynamics
    give p near 0."""
    qd0 = jnp.zeros(6)
    n_fine = 2500  # omega_max ~ 11.7 rad/s along the motion: omega_max dt ~ 0.047
    fine, traj = energy_drift(CONSERVATIVE, Q0, qd0, n_fine)
    coarse, _ = energy_drift(CONSERVATIVE, Q0, qd0, n_fine // 2)
    omega_max = float(
        jnp.max(jax.jit(jax.vmap(lambda q: fastest_mode(MODEL, CONSERVATIVE, q)))(traj.q[::10]))
    )
    assert omega_max * T1 / n_fine <= 0.05, f"omega_max dt = {omega_max * T1 / n_fine:.3g}"
    assert fine <= 1e-7, f"relative energy drift {fine:.3g} at omega_max dt = {omega_max * T1 / n_fine:.3g}"
    order = np.log2(coarse / fine)
    assert 3.5 <= order <= 5.5, f"drift {coarse:.3g} -> {fine:.3g} when halving dt: order {order:.2f}"
    # The arm really moved: the test is not trivially satisfied by a state at rest.
    assert float(jnp.max(jnp.abs(traj.q[:, 3] - Q0[3]))) > 1.0


# Lighter and stiffer, with gravity: the damped case (1 s, omega_max dt ~ 0.1).
DAMPED = jaxsoft.Params(mass=0.12, kb=0.15, ke=10.0, rest_length=[0.35, 0.35, 0.40], gravity=2.0)


@jax.jit
def _damped_energy(damping):
    params = DAMPED.replace(damping=damping)  # validation skips tracers
    q0 = jnp.asarray([0.37, 0.34, 0.42, 1.0, -0.6, 1.5])
    qd0 = jnp.asarray([0.1, -0.1, 0.05, 0.5, -0.3, 0.8])
    traj = jaxsoft.simulate(MODEL, params, q0, qd0, dt=1.0 / 600, t1=1.0)
    return jax.vmap(lambda q, qd: MODEL.total_energy(params, q, qd))(traj.q, traj.qd), traj.status.code


@settings(max_examples=6, deadline=None)
@given(
    st.lists(st.floats(0.01, 1.0), min_size=3, max_size=3),  # lengths, N s/m
    # curvatures, N m^2 s: the curvature inertias are ~1e-4 kg m^3, so more would make
    # the damping too stiff for this dt
    st.lists(st.floats(1e-4, 0.02), min_size=3, max_size=3),
)
def test_energy_non_increasing_with_damping(length_damping, curvature_damping):
    damping = length_damping + curvature_damping
    energy, code = _damped_energy(jnp.asarray(damping))
    assert int(code) == 0
    increase = np.max(np.diff(np.asarray(energy)))
    assert increase <= 1e-9 * abs(float(energy[0])), f"energy rose by {increase:.3g} J with damping {damping}"
    assert float(energy[-1]) < float(energy[0]) - 1e-4 * abs(float(energy[0]))
