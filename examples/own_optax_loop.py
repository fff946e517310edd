"""README's example: a user's own optax loop over jaxsoft.identify.loss (run from the project root)."""

import dataclasses

import jax
import jax.numpy as jnp
import optax

import jaxsoft
from jaxsoft.identify import loss, make_problem

jax.config.update("jax_enable_x64", True)
log = jaxsoft.load_log("data/synthetic_pcc.csv")
known = jaxsoft.Params(mass=log.mass, kb=1.0, ke=[3000.0, 2000.0, 1500.0], rest_length=[0.35, 0.35, 0.4],
                       damping=[3.0, 3.0, 3.0, 0.05, 0.05, 0.02])
problem = make_problem([log], free=("kb",), fixed=known, free_states=False, segment_s=0.2)
theta = problem.variables()  # kb = 1 N m^2 to start


def objective(log_kb):  # the data, plus a log-normal prior around 1.5 N m^2
    data = loss(dataclasses.replace(theta, log_params=log_kb), problem)
    return data + jnp.sum(((log_kb - jnp.log(1.5)) / 0.5) ** 2)


opt = optax.adam(0.05)


@jax.jit
def step(log_kb, state):
    value, grad = jax.value_and_grad(objective)(log_kb)
    updates, state = opt.update(grad, state)
    return optax.apply_updates(log_kb, updates), state, value


log_kb, state = theta.log_params, opt.init(theta.log_params)
for _ in range(300):
    log_kb, state, value = step(log_kb, state)
print(jnp.exp(log_kb))  # close to the truth, [2.0, 1.2, 0.6]
