"""Random parameters for the model tests (shared by several test files)."""

import jaxsoft


def random_params(rng, n):
    """`Params` for n sections with masses, stiffnesses, rest lengths and damping drawn
    from ranges around the paper's arm (`rng`: a numpy Generator)."""
    return jaxsoft.Params(
        mass=rng.uniform(0.1, 1.0, n),
        kb=rng.uniform(1e-3, 0.1, n),
        ke=rng.uniform(1.0, 20.0, n),
        rest_length=rng.uniform(0.2, 0.5, n),
        damping=rng.uniform(0.0, 0.5, 2 * n),
        gravity=9.81,
    )
