"""The seed paper's two simulations (section V), set up as MODEL.md section 4 says.

The paper gives `kb = 0.001`, `ke = 10`, initial curvatures 0.01 1/m, but not the mass,
rest lengths or initial lengths: here `d(0) = d* = [0.35, 0.35, 0.40]` m, `qd(0) = 0`,
total mass `total_mass` kg (default 1) split over the sections by length, no damping.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsoft.control import ComputedTorque, on_joint, sinusoid
from jaxsoft.integrate import simulate
from jaxsoft.models import Paper2007
from jaxsoft.params import PAPER_REST_LENGTH, Params

INITIAL_CURVATURE = 0.01  # 1/m, both runs
RUN1_DURATION = 30.0  # s
RUN2_DURATION = 10.0  # s
RUN2_KP, RUN2_KV = 100.0, 1.0  # eq. (38): Kp = 100 I, Kv = I


def initial_state(dtype=float):
    """`(q0, qd0)` of both runs, shape `(6,)` each."""
    q0 = jnp.asarray(list(PAPER_REST_LENGTH) + [INITIAL_CURVATURE] * 3, dtype)
    return q0, jnp.zeros(6, dtype)


def paper_params(total_mass=1.0, gravity=0.0):
    """`Params.paper2007` with the given total mass (kg) and gravity (m/s^2)."""
    return Params.paper2007(3, total_mass=total_mass, gravity=gravity)


def run1_input():
    """`tau_6 = 1e-4 sin(2 pi t / 10)` N m^2, the other entries zero."""
    return on_joint(sinusoid(1e-4, 10.0), 5, 6)


def run1(total_mass=1.0, gravity=0.0, *, dt=1e-3, t1=RUN1_DURATION, save_every=10):
    """The open-loop run of section V-A on `Paper2007`. Returns a `Trajectory`.

    With gravity the soft arm (kb = 0.001) collapses: see docs/paper_runs.md.
    """
    q0, qd0 = initial_state()
    return simulate(
        Paper2007(3),
        paper_params(total_mass, gravity),
        q0,
        qd0,
        run1_input(),
        dt=dt,
        t1=t1,
        save_every=save_every,
    )


def run2_desired(t):
    """The desired joint trajectory of eq. (37), shape `(6,)` (m and 1/m)."""
    s = jnp.sin(2 * jnp.pi * t)
    zero = jnp.zeros_like(s)
    return jnp.stack([0.35 + 0.01 * s, 0.35 + zero, 0.40 + 0.01 * s, 1 + 0.2 * s, 2 + 0.2 * s, 3 + zero])


def run2_controller(total_mass=1.0, gravity=0.0):
    """Computed torque (36) with the gains (38), its model equal to the plant."""
    return ComputedTorque(Paper2007(3), paper_params(total_mass, gravity), run2_desired, RUN2_KP, RUN2_KV)


def run2(total_mass=1.0, gravity=0.0, *, dt=1e-3, t1=RUN2_DURATION, save_every=10):
    """The computed-torque run of section V-B on `Paper2007`. Returns a `Trajectory`
    (its `tau` is the control input)."""
    q0, qd0 = initial_state()
    controller = run2_controller(total_mass, gravity)
    return simulate(Paper2007(3), controller.params, q0, qd0, controller, dt=dt, t1=t1, save_every=save_every)


def exact_error(t, e0, edot0, kp=RUN2_KP, kv=RUN2_KV):
    """Closed-form solution of `e'' + kv e' + kp e = 0` (underdamped), shape `(T, 2N)`:
    `exp(-kv t/2)[e0 cos(w t) + (edot0 + kv e0/2)/w sin(w t)]`, `w = sqrt(kp - kv^2/4)`."""
    w = jnp.sqrt(kp - kv * kv / 4)
    t = jnp.asarray(t)[:, None]
    e0, edot0 = jnp.asarray(e0)[None], jnp.asarray(edot0)[None]
    return jnp.exp(-kv * t / 2) * (e0 * jnp.cos(w * t) + (edot0 + kv * e0 / 2) / w * jnp.sin(w * t))
