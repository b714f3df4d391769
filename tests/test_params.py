"""Parameter sets: presets, replace, validation of bad input before any computation."""

import math

import jax
import numpy as np
import pytest

import wormjax
import wormjax._model.assembly
from wormjax._model import params as params_mod
from wormjax._model.params import ARCMINUTE, DEGREE, RPM


def test_paper_preset_keeps_table_2_verbatim():
    p = wormjax.paper_preset()
    assert p.module == 3e-3 and p.worm_starts == 1 and p.wheel_teeth == 50
    assert p.worm_pitch_radius == 8e-3 and p.wheel_pitch_radius == 25e-3
    assert p.worm_speed == pytest.approx(1500 * RPM)
    assert (p.k_x1, p.k_z1, p.k_y1) == (1e8, 1e8, 2.5e8)
    assert (p.k_y2, p.k_z2, p.k_x2) == (1e8, 1e8, 2.5e8)
    assert (p.k_wx, p.k_wz, p.k_gy, p.k_gz) == (4e7,) * 4
    assert (p.k_wy, p.k_gx) == (8.4e5, 8.4e5)
    assert (p.k_w, p.k_g) == (1e8, 0.5e8)
    assert p.pressure_angle == pytest.approx(20 * DEGREE)
    assert p.lead_angle == pytest.approx(3 * DEGREE + 58 * ARCMINUTE)
    assert p.normal_pressure_angle == pytest.approx(14 * DEGREE + 33 * ARCMINUTE)
    assert p.lead == 9.4e-3
    assert wormjax.paper_preset(wheel="cast_iron").k_g == 0.35e8


def test_mesh_frequency_is_25_hz_for_table_2():
    p = wormjax.paper_preset()
    assert float(wormjax._model.assembly.mesh_frequency(p)) == pytest.approx(25.0, rel=1e-12)


@pytest.mark.slow
def test_every_leaf_is_a_float_reachable_by_grad_and_vmap():
    p = wormjax.paper_preset()
    leaves = jax.tree_util.tree_leaves(p)
    assert len(leaves) == len(params_mod.SCALAR_FIELDS) + 1  # + the contact ratio
    assert all(np.asarray(x).dtype.kind == "f" for x in leaves)

    def trace_of_M(p):
        return jax.numpy.trace(wormjax.assemble(p).M)
    g = jax.grad(trace_of_M)(p)
    assert g.m1 == 3.0 and g.I_R == 1.0 and g.k_w == 0.0
    batch = jax.tree_util.tree_map(lambda x: jax.numpy.stack([x, x]), p)
    out = jax.vmap(trace_of_M)(batch)
    assert out.shape == (2,)


def test_replace_returns_a_new_validated_set():
    p = wormjax.paper_preset()
    q = p.replace(mu=0.07, k_w=2e8, k_g=3e7)
    assert (q.mu, q.k_w, q.k_g) == (0.07, 2e8, 3e7)
    assert p.mu == 0.05
    with pytest.raises(ValueError, match="no field 'k_gg'"):
        p.replace(k_gg=1.0)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("k_x1", -1e8, "k_x1 must be > 0"),
        ("k_g", 0.0, "k_g must be > 0"),
        ("k_wy", -5.0, "k_wy must be > 0"),
        ("m1", 0.0, "m1 must be > 0"),
        ("m2", -1.0, "m2 must be > 0"),
        ("I_R", -1.0, "I_R must be > 0"),
        ("I_wy", 0.0, "I_wy must be > 0"),
        ("k_w", math.nan, "k_w must be finite"),
        ("mu", -0.01, "mu must be >= 0"),
        ("mu", math.inf, "mu must be finite"),
        ("lead_angle", 0.0, "lead_angle must be an angle"),
        ("mesh_damping_ratio", -0.1, "mesh_damping_ratio must be >= 0"),
    ],
)
def test_bad_values_name_the_field_and_the_value(field, value, message):
    with pytest.raises(ValueError) as err:
        wormjax.paper_preset().replace(**{field: value})
    assert message in str(err.value)
    assert repr(float(value)) in str(err.value)


@pytest.mark.parametrize("field", wormjax._model.params.SCALAR_FIELDS)
@pytest.mark.parametrize("value", [-1.0, 0.0, math.nan, 0.5 * math.pi, 1e-3])
def test_one_value_is_checked_as_a_whole_set_is(field, value):
    """check_value (what a sweep checks per point) accepts and refuses what replace does."""
    try:
        wormjax.paper_preset().replace(**{field: value})
    except ValueError as err:
        with pytest.raises(ValueError) as one:
            wormjax._model.params.check_value(field, value)
        assert str(one.value) == str(err)
    else:
        assert wormjax._model.params.check_value(field, value) == value


def test_contact_ratio_below_one_is_refused():
    with pytest.raises(ValueError, match=r"contact_ratio must be >= 1.*0\.8"):
        wormjax.paper_preset().replace(fluctuation=wormjax._model.fluctuation.Rectangular(0.8))
    with pytest.raises(ValueError, match=r"contact_ratio must be >= 1.*0\.5"):
        wormjax._model.fluctuation.from_config("smoothed", contact_ratio=0.5, width=0.01)


def test_unknown_preset_is_refused():
    with pytest.raises(ValueError, match="unknown preset 'papr'"):
        wormjax.preset("papr")
    with pytest.raises(ValueError, match="unknown material 'brass'"):
        wormjax.paper_preset(wheel="brass")


def test_bad_input_is_refused_before_any_computation(monkeypatch):
    """assemble validates first: a bad set never reaches the matrices."""
    calls = []
    monkeypatch.setattr(wormjax._model.assembly, "mass_matrix", lambda p: calls.append(p))
    bad = params_mod.Params(**{**{n: getattr(wormjax.paper_preset(), n) for n in params_mod.FIELD_NAMES},
                               "k_g": -1.0})
    with pytest.raises(ValueError, match="k_g must be > 0"):
        wormjax.assemble(bad)
    assert calls == []


def test_every_field_is_documented_with_a_unit():
    for info in params_mod.field_info():
        assert info["unit"] and info["doc"], info["name"]
