"""MIS weights at extreme densities: no inf / inf = NaN, in the helper and in shade()."""
import math

import numpy as np
import pytest

from scene_builders import make_scene, material, quad
from tracer import lobes as L
from tracer.integrator import Integrator
from tracer.path_classes import CLASS_ID
from tracer.shading import mis_power
from tracer.wavefront import shade
from tracer.scene import View

EXTREME = [0.0, 1e-320, 1e-300, 1e-200, 1e-3, 1.0, 7.5, 1e150, 1e200, 1e300, 1.7e308, math.inf]


@pytest.mark.parametrize("p", EXTREME)
@pytest.mark.parametrize("q", EXTREME)
def test_mis_power_is_finite_in_unit_range_and_complementary(p, q):
    w, w_other = mis_power(p, q), mis_power(q, p)
    assert 0.0 <= w <= 1.0 and 0.0 <= w_other <= 1.0
    assert w + w_other == pytest.approx(1.0, abs=1e-15)
    if p == q:
        assert w == 0.5  # both 0 and both inf included
    if 0.0 < p < math.inf and 0.0 < q < math.inf:
        # The ratio form equals p^2 / (p^2 + q^2) evaluated without overflow (in log space).
        expected = 1.0 / (1.0 + math.exp(min(2.0 * (math.log(q) - math.log(p)), 700.0)))
        assert w == pytest.approx(expected, rel=1e-12, abs=1e-300)


def test_mis_power_limits():
    assert mis_power(1e300, 1.0) == 1.0 and mis_power(1.0, 1e300) == 0.0
    assert mis_power(math.inf, 1e300) == 1.0 and mis_power(1e300, math.inf) == 0.0
    assert mis_power(1.0, 0.0) == 1.0 and mis_power(0.0, 1.0) == 0.0
    assert mis_power(2e300, 1e300) == pytest.approx(0.8)  # squares would overflow: inf / inf
    assert mis_power(2e-300, 1e-300) == pytest.approx(0.8)  # squares would underflow: 0 / 0
    assert mis_power(math.nan, 1.0) == 0.0 and mis_power(1.0, math.nan) == 0.0
    assert mis_power(-1.0, 1.0) == 0.0


def _one_emitter_hit(prev_pdf):
    """Run shade() once for a path whose second vertex (previous pdf ``prev_pdf``) hits a lamp."""
    lamp = quad((-1, -1, 1), (0, 2, 0), (2, 0, 0))  # normal -z, facing the origin
    view = View("v", np.zeros(3), np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]), 40.0, 1, 1)
    scene = make_scene(lamp, [material(emit=(2.0, 3.0, 4.0))], [0, 0], {"v": view})
    integ = Integrator(scene, batch_size=1)
    sc = scene
    key = np.zeros(1, np.uint64)
    throughput = np.ones((1, 3))
    label = np.full(1, CLASS_ID, np.int32)
    emit_class = np.full(1, CLASS_ID, np.int32)
    prev = np.full(1, prev_pdf)
    prev_delta = np.zeros(1, np.bool_)
    vertex = np.full(1, 2, np.int32)
    acc = np.zeros((1, 5, 3))
    active = np.zeros(1, np.int32)
    ray_d64 = np.array([[0.0, 0.0, 1.0]])
    hit_t = np.ones(1, np.float32)
    hit_prim = np.zeros(1, np.int32)
    hit_u = np.full(1, 0.25, np.float32)
    hit_v = np.full(1, 0.25, np.float32)
    outs = (np.zeros((1, 3)), np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32), np.zeros(1, np.bool_),
            np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32), np.zeros(1, np.float32),
            np.zeros(1, np.bool_), np.zeros((1, 3)), np.zeros(1, np.int32))
    tx = sc.textures
    shade(sc.tri_vertices, sc.tri_normals, sc.tri_uvs, sc.tri_geo_normal, sc.tri_material, sc.tri_area,
          integ.tri_light_pdf, sc.materials, tx.data, tx.offset, tx.width, tx.height, sc.emitter_tri,
          sc.emitter_cdf, *sc.env_arrays, sc.epsilon, *integ.light_grid.kernel_arrays(),
          0b11111, L.ALL_LOBES, 5, False, 4, integ.sobol_vertices, np.ones(5),
          key, throughput, label, emit_class, prev, np.zeros(1), prev_delta, vertex, acc, np.zeros(1, np.int64),
          active, ray_d64, hit_t, hit_prim, hit_u, hit_v, *outs)
    return acc[0, CLASS_ID]


@pytest.mark.parametrize("prev_pdf, weight", [(1e300, 1.0), (1.7e308, 1.0), (math.inf, 1.0), (1e-300, 0.0)])
def test_emission_hit_weight_is_finite_at_extreme_bsdf_pdfs(prev_pdf, weight):
    """A BSDF pdf of 1e300 (a grazing Ward/GGX peak) must give weight 1, not inf / inf = NaN."""
    got = _one_emitter_hit(prev_pdf)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, np.array([2.0, 3.0, 4.0]) * weight, atol=1e-12)
