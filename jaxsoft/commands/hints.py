"""What the commands tell a user about a failed rollout: a hint at a smaller step."""

from __future__ import annotations

# RK4 is stable for omega dt below about 2.8; 0.5 keeps it accurate.
_UNSTABLE_OMEGA_DT = 2.0
_ACCURATE_OMEGA_DT = 0.5


def dt_hint(model, params, q0, dt, nonfinite, where="at q0"):
    """`"; the fastest mode ... try a smaller dt (<= ... s)"` when the step `dt` (s) is too
    large for the fastest mode or damping rate of `params` linearised at `q0` `(2N,)`, or
    when a rollout diverged (`nonfinite`); else `""`. `where` names the state in the hint."""
    import jax.numpy as jnp

    from jaxsoft.models.analysis import fastest_mode_and_rate

    omega = max(float(r) for r in fastest_mode_and_rate(model, params, jnp.asarray(q0)))
    if dt * omega <= _UNSTABLE_OMEGA_DT and not nonfinite:
        return ""
    return (
        f"; the fastest mode (or damping rate) {where} is omega = {omega:.4g} 1/s, omega dt = {dt * omega:.3g}: "
        f"try a smaller dt (<= {_ACCURATE_OMEGA_DT / omega:.3g} s)"
    )
