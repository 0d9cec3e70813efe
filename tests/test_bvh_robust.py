"""Embree's default triangle test against its watertight (``robust``) one, on real path rays.

The renderer builds its Embree scenes without the robust flag, as Mitsuba 3 does
(``tracer.bvh``).  The two tests may differ only for rays through a shared edge or vertex
(a ray slipping through a closed surface would be a light leak) and for coplanar triangles
hit at the same distance (either answer is right).  These tests replay the closest-hit and
shadow rays that the paths of the shipped scenes actually trace and bound how often the
answers differ, and how.
"""
import numpy as np
import pytest

from tracer.bvh import Bvh, robust_default
from tracer.camera import camera_basis
from tracer.estimators import make_estimator, scene_components
from tracer.film import Film
from tracer.integrator import Integrator
from tracer.scene_file import load_scene

# Bounds on the fraction of rays whose answer changes (measured at 256x256, one sample:
# no hit/miss change in 1.0 M closest-hit rays, 0-1.8e-4 changed triangle at the same
# distance, 0-1.6e-5 of 0.67 M shadow rays changed).  A hit/miss change is the leak that
# matters; the bound is one in ten thousand rays.
LEAK_RATE = 1e-4
SAME_T_TRIANGLE_RATE = 1e-3
SHADOW_RATE = 1e-4


def _path_rays(scene, size):
    view = scene.view(None).with_resolution(size, size)
    est = make_estimator("full", scene_components(scene.lobes_present()))
    integ = Integrator(scene, max_bounces=4)
    integ.ray_log = []  # the wavefront loop keeps a copy of every batch of rays it traces
    n = size * size
    integ.trace(est, camera_basis(view), np.arange(n), np.zeros(n, np.int64),
                Film.empty(est.records, size, size), seed=11)
    return integ.ray_log


def _hits(bvh, o, d):
    m = o.shape[0]
    out = [np.zeros(m, np.float32), np.zeros(m, np.int32), np.zeros(m, np.float32), np.zeros(m, np.float32)]
    bvh.intersect(o, d, *out)
    return out


def test_the_default_is_embrees_fast_triangle_test(monkeypatch):
    monkeypatch.delenv("PIC_EMBREE_ROBUST", raising=False)
    assert not robust_default() and not load_scene("cornell").bvh.robust
    monkeypatch.setenv("PIC_EMBREE_ROBUST", "1")
    assert robust_default() and load_scene("cornell").bvh.robust


@pytest.mark.parametrize("name", ["cornell", "cornell-glossy", "office", "kitchen"])
def test_fast_and_robust_triangle_tests_agree_on_path_rays(name):
    scene = load_scene(name)
    log = _path_rays(scene, 128)
    fast = Bvh(scene.tri_vertices, robust=False)
    robust = Bvh(scene.tri_vertices, robust=True)
    n_hit = n_shadow = leaks = other_triangle = shadow_changed = 0
    for batch in log:
        o, d, tmax = batch.origins, batch.dirs, batch.tmax
        if not batch.shadow:
            tf, pf, _, _ = _hits(fast, o, d)
            tr, pr, _, _ = _hits(robust, o, d)
            n_hit += o.shape[0]
            leaks += int(np.sum((pf < 0) != (pr < 0)))
            both = (pf >= 0) & (pr >= 0) & (pf != pr)
            other_triangle += int(both.sum())
            # A changed triangle is a tie: the same distance to float32 rounding.
            np.testing.assert_allclose(tf[both], tr[both], rtol=1e-5)
        else:
            bf, br = np.zeros(o.shape[0], np.bool_), np.zeros(o.shape[0], np.bool_)
            fast.occluded(o, d, tmax, bf)
            robust.occluded(o, d, tmax, br)
            n_shadow += o.shape[0]
            shadow_changed += int(np.sum(bf != br))
    assert n_hit > 20000 and n_shadow > 5000
    assert leaks <= LEAK_RATE * n_hit
    assert other_triangle <= SAME_T_TRIANGLE_RATE * n_hit
    assert shadow_changed <= SHADOW_RATE * n_shadow
