"""`Params` validation and its behaviour as a pytree, and the models' section checks.

Protects: a clear `ValueError` naming the field for non-positive masses, stiffnesses and
lengths, negative damping, NaN, wrong shapes and mismatched section counts; scalar
broadcasting; jit / vmap / grad over `Params` (vmap with a Params-shaped `in_axes`);
`check_params` and the section-count checks of the models.
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxsoft
from jaxsoft import Params
from jaxsoft.params import _FIELDS

REST = [0.35, 0.35, 0.40]
VALID = {"mass": [0.3, 0.3, 0.4], "kb": [0.01, 0.02, 0.03], "ke": [10.0, 11.0, 12.0], "rest_length": REST}
POSITIVE = ("mass", "kb", "ke", "rest_length")


def make(**changes):
    return Params(**{**VALID, **changes})


def raises_naming(field):
    return pytest.raises(ValueError, match=rf"\b{re.escape(field)}\b")


@pytest.mark.parametrize("field", POSITIVE)
@pytest.mark.parametrize("bad", [0.0, -1.0])
def test_non_positive_values_rejected(field, bad):
    value = np.array(VALID[field], float)
    value[1] = bad
    with raises_naming(field):
        make(**{field: value})
    with raises_naming(field):  # a scalar broadcast to every section
        make(**{field: bad})


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(POSITIVE), st.floats(max_value=0.0, allow_nan=False), st.integers(0, 2))
def test_non_positive_values_rejected_property(field, bad, index):
    value = np.array(VALID[field], float)
    value[index] = bad
    with raises_naming(field):
        make(**{field: value})


def test_negative_damping_rejected_zero_allowed():
    with raises_naming("damping"):
        make(damping=[0.0, 0.1, 0.0, -1e-3, 0.0, 0.0])
    with raises_naming("damping"):
        make(damping=-0.5)
    assert np.all(make(damping=0.0).damping == 0.0)


@pytest.mark.parametrize("field", POSITIVE + ("damping", "gravity"))
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_rejected(field, bad):
    with raises_naming(field):
        make(**{field: bad})


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"mass": [[0.3, 0.3, 0.4]] * 2}, "mass"),  # (2, 3) for (3,)
        ({"damping": [0.1] * 5}, "damping"),  # (5,) for (2N,) = (6,)
        ({"damping": [0.1] * 3}, "damping"),  # per section instead of per joint
        ({"gravity": [0.0, 0.0, -9.81]}, "gravity"),  # a vector for the scalar g
    ],
)
def test_wrong_shapes_rejected(changes, field):
    with raises_naming(field):
        make(**changes)


def test_mismatched_section_counts_rejected():
    with pytest.raises(ValueError, match="number of sections") as info:
        make(kb=[0.01, 0.02])
    assert "kb" in str(info.value) and "mass" in str(info.value)


def test_all_scalar_rejected():
    with pytest.raises(ValueError, match="number of sections"):
        Params(mass=1.0, kb=0.1, ke=10.0, rest_length=0.3)


def test_scalars_broadcast():
    p = Params(mass=0.5, kb=0.1, ke=10.0, rest_length=REST, damping=0.2)
    assert p.n_sections == 3
    for name in POSITIVE:
        assert getattr(p, name).shape == (3,)
    np.testing.assert_array_equal(p.mass, [0.5] * 3)
    np.testing.assert_array_equal(p.damping, [0.2] * 6)
    assert p.gravity.shape == () and float(p.gravity) == 9.81
    assert p.mass.dtype == jnp.float64


def test_replace_validates_and_astype():
    p = make()
    np.testing.assert_array_equal(p.replace(ke=5.0).ke, [5.0] * 3)
    np.testing.assert_array_equal(p.replace(ke=5.0).kb, p.kb)
    with raises_naming("ke"):
        p.replace(ke=-5.0)
    p32 = p.astype(jnp.float32)
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree_util.tree_leaves(p32))


def test_class_method_defaults():
    p = Params.paper2007()
    assert p.n_sections == 3
    np.testing.assert_allclose(float(jnp.sum(p.mass)), 1.0, rtol=1e-15)
    np.testing.assert_array_equal(p.kb, [1e-3] * 3)
    np.testing.assert_array_equal(p.ke, [10.0] * 3)
    np.testing.assert_array_equal(p.rest_length, REST)
    assert Params.paper2007(n_sections=5).n_sections == 5
    assert Params.soft_arm().n_sections == 3


def test_jit_vmap_grad_over_params():
    model = jaxsoft.PCC(n_sections=3)
    q = jnp.asarray([0.3, 0.4, 0.35, 1.0, -0.5, 2.0])
    p = make()

    @jax.jit
    def energy(params):
        return model.potential_energy(params, q)

    # jit: same value as eager; construction inside jit works with tracers
    np.testing.assert_allclose(energy(p), model.potential_energy(p, q), rtol=1e-14)
    built = jax.jit(lambda kb: Params(mass=1.0, kb=kb, ke=10.0, rest_length=REST).kb)(
        jnp.asarray([1.0, 2.0, 3.0])
    )
    np.testing.assert_array_equal(built, [1.0, 2.0, 3.0])
    # grad: a Params of gradients; the extension energy's d/d ke is 1/2 (d - d*)^2
    g = jax.grad(energy)(p)
    assert isinstance(g, Params)
    np.testing.assert_allclose(g.ke, 0.5 * (q[:3] - p.rest_length) ** 2, rtol=1e-14)
    # vmap over a batch of Params (every leaf batched)
    batch = [make(ke=[k, 11.0, 12.0]) for k in (1.0, 5.0, 9.0)]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *batch)
    np.testing.assert_allclose(jax.vmap(energy)(stacked), [energy(b) for b in batch], rtol=1e-14)
    # vmap with a Params-shaped in_axes: only kb batched
    treedef = jax.tree_util.tree_structure(p)
    kbs = jnp.asarray([[0.01, 0.02, 0.03], [0.1, 0.2, 0.3]])
    leaves = [
        kbs if name == "kb" else getattr(p, name)
        for name in _FIELDS
    ]
    kb_batched = jax.tree_util.tree_unflatten(treedef, leaves)
    spec = jax.tree_util.tree_unflatten(treedef, [0 if name == "kb" else None for name in _FIELDS])
    out = jax.vmap(energy, in_axes=(spec,))(kb_batched)
    np.testing.assert_allclose(out, [energy(p.replace(kb=k)) for k in kbs], rtol=1e-14)


@pytest.mark.parametrize("model_cls", [jaxsoft.PCC, jaxsoft.Paper2007])
def test_models_check_section_count(model_cls):
    model = model_cls(n_sections=3)
    model.check_params(make())
    wrong = Params.paper2007(n_sections=2)
    with pytest.raises(ValueError, match="sections"):
        model.check_params(wrong)
    q = jnp.asarray([0.3, 0.4, 0.35, 1.0, -0.5, 2.0])
    with pytest.raises(ValueError, match="sections"):
        jaxsoft.simulate(model, wrong, q, jnp.zeros(6), dt=0.01, t1=0.01)


@pytest.mark.parametrize("model_cls", [jaxsoft.PCC, jaxsoft.Paper2007])
@pytest.mark.parametrize("n", [0, -1])
def test_models_need_a_section(model_cls, n):
    with pytest.raises(ValueError, match="n_sections"):
        model_cls(n_sections=n)


def test_model_methods_reject_params_and_states_of_the_wrong_size():
    """Calling a model method directly with 2-section Params or a wrong-length q gives a
    ValueError naming the sizes, not a broadcasting error from deep inside JAX."""
    model = jaxsoft.PCC(n_sections=3)
    q = jnp.array([0.35, 0.35, 0.40, 0.1, 0.2, 0.3])
    small = jaxsoft.Params.soft_arm(n_sections=2)
    for call in (
        lambda: model.acceleration(small, q, q, q),
        lambda: model.energy_terms(small, q),
        lambda: jaxsoft.Paper2007().mass_matrix(small, q),
    ):
        with pytest.raises(ValueError, match="Params for 2 sections"):
            call()
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        model.acceleration(jaxsoft.Params.soft_arm(), q[:4], q[:4], q[:4])
