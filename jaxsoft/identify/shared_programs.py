"""One set of compiled Gauss-Newton programs for fits that free different fields.

`select_damping` fits several dissipation candidates to the same logs. Their free sets
differ only in the dissipation fields, yet each would trace and compile its own
Gauss-Newton blocks and trial cost (7-9 s each on the 2-core CPU; the rollout, prediction
and initial-state programs take `Params` and are shared already). `SharedPrograms` lays the
device-side problem out for the union of the candidates' free fields instead: the union's
entries a fit does not free are `held` at its fixed values (runtime data, not part of the
program), and the Jacobian differentiates `n_columns` directions, the largest candidate's
count. A smaller fit's extra columns point at a held entry, come out zero and are cut on
the host. The blocks are those of the fit's own layout, in its own order.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.identify.parameterization import FITTABLE, FreeSet


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Layout:
    """A fit's place in a union layout (runtime arrays): `held` `(U,)` bool, the union's
    entries the fit does not free; `columns` `(K,)` int32, the union entries its Jacobian's
    parameter columns differentiate (its own entries first, in its order, then held ones)."""

    held: jax.Array
    columns: jax.Array


@dataclasses.dataclass(frozen=True)
class SharedPrograms:
    """The free sets (tuples of `Params` field names) one set of programs serves."""

    free_sets: tuple

    def union(self, n_sections):
        """The `FreeSet` of every field some set frees, in `FITTABLE` order."""
        names = {name for names in self.free_sets for name in names}
        return FreeSet(tuple(name for name in FITTABLE if name in names), n_sections)

    def n_columns(self, n_sections):
        """Parameter columns of the shared Jacobian: the largest set's entry count."""
        return max(FreeSet(tuple(names), n_sections).size for names in self.free_sets)


def lay_out(spread, programs):
    """The device-side problem `spread` laid out for `programs`. The host-side pieces the
    programs do not read (priors, bounds) become union-sized placeholders, so that every
    fit passes arrays of the same shapes."""
    n = spread.free.n_sections
    if set(spread.free.names) not in [set(names) for names in programs.free_sets]:
        raise ValueError(
            f"the shared programs serve the free sets {programs.free_sets}, not {spread.free.names}"
        )
    union = programs.union(n)
    labels = union.labels()
    own = np.array([labels.index(label) for label in spread.free.labels()], dtype=np.int32)
    held = np.ones(union.size, dtype=bool)
    held[own] = False
    padding = np.flatnonzero(held)[:1].repeat(programs.n_columns(n) - own.size).astype(np.int32)
    nan, inf = np.full(union.size, np.nan), np.full(union.size, np.inf)
    return dataclasses.replace(
        spread, free=union, layout=Layout(jnp.asarray(held), jnp.asarray(np.concatenate([own, padding]))),
        prior_mean=jnp.asarray(nan), prior_std=jnp.asarray(nan), lower=jnp.asarray(-inf), upper=jnp.asarray(inf),
    )  # fmt: skip


def lifter(spread, n_params):
    """`lift(log_params (n_params,)) -> jax.Array`: a fit's log-parameters in the layout of
    `spread` (the union's vector, held entries 0; without a layout, as they are)."""
    if spread.layout is None:
        return jnp.asarray
    own, size = np.asarray(spread.layout.columns)[:n_params], spread.free.size

    def lift(log_params):
        out = np.zeros(size, dtype=np.result_type(np.asarray(log_params).dtype, np.float32))
        out[own] = np.asarray(log_params)
        return jnp.asarray(out)

    return lift
