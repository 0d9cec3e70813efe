"""Per-class survival (the session's allocation) keeps every class unbiased.

The full tracer with survival probabilities q_j at the first vertex of each class must
agree, class by class, with the plain full tracer (q = 1), including H when the classes
it passes through are not recorded at all.  Image means over 16 seeds; the bound is 4
standard errors of the replicate differences (t with 15 degrees of freedom).
"""
import numpy as np
import pytest

from tracer import load_scene
from tracer.camera import camera_basis
from tracer.estimators import Estimator
from tracer.film import Film
from tracer.integrator import Integrator
from tracer import lobes as L

SEEDS = range(16)
RES = (48, 48)
SPP = 16
COMPS = ("D", "ID", "IG", "IS", "H")


def run(records, keep, seed, integ, cam):
    est = Estimator("full", records, L.ALL_LOBES, 5)
    film = Film.empty(records, *RES)
    n = RES[0] * RES[1]
    pix = np.tile(np.arange(n), SPP)
    smp = np.repeat(np.arange(SPP), n)
    integ.trace(est, cam, pix, smp, film, seed=seed, class_keep=np.array(keep, float))
    return {c: film.mean(c).mean(axis=(0, 1)) for c in records}


@pytest.fixture(scope="module")
def setup():
    scene = load_scene("cornell-glossy")
    view = scene.view("main").with_resolution(*RES)
    return Integrator(scene), camera_basis(view)


def agree(a, b):
    diff = np.array(a) - np.array(b)
    mean = diff.mean(axis=0)
    se = diff.std(axis=0, ddof=1) / np.sqrt(len(diff))
    assert np.all(np.abs(mean) <= 4.0 * se), (mean, se)
    return mean, se


def test_survival_probabilities_leave_every_class_unbiased(setup):
    integ, cam = setup
    keep = (1.0, 0.3, 0.5, 0.25, 0.4)
    base = [run(COMPS, (1, 1, 1, 1, 1), s, integ, cam) for s in SEEDS]
    kept = [run(COMPS, keep, 100 + s, integ, cam) for s in SEEDS]
    for c in COMPS:
        agree([k[c] for k in kept], [b[c] for b in base])
        assert np.all(np.mean([b[c] for b in base], axis=0) > 0)
    # D is untouched by the survival probabilities: same seeds give the same D exactly.
    same = run(COMPS, keep, 0, integ, cam)
    np.testing.assert_allclose(same["D"], base[0]["D"], rtol=1e-12)


def test_h_stays_unbiased_when_the_classes_it_passes_are_not_recorded(setup):
    integ, cam = setup
    base = [run(COMPS, (1, 1, 1, 1, 1), s, integ, cam) for s in SEEDS]
    only_h = [run(("D", "H"), (1, 0.2, 0.3, 0.4, 0.5), 200 + s, integ, cam) for s in SEEDS]
    agree([k["H"] for k in only_h], [b["H"] for b in base])


def test_a_recorded_class_with_probability_zero_is_refused(setup):
    integ, cam = setup
    with pytest.raises(ValueError, match="probability 0"):
        run(COMPS, (1, 0, 1, 1, 1), 0, integ, cam)
    with pytest.raises(ValueError, match="H biased"):  # ID's paths are H's too
        run(("D", "H"), (1, 0, 0.5, 0.5, 1), 0, integ, cam)
