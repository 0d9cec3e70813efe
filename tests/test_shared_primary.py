"""Primary-hit sharing (``render(estimators="shared-primary")``).

D and the dedicated ID/IG/IS estimators (and the full tracer for H) share one camera ray and
first hit per pixel sample; beyond it every estimator draws its own random numbers.  The
results must agree with the independent ``separate`` estimators within the measured standard
errors, every pixel must get all its samples (the ones not traced are exact zeros), fewer
rays must be traced, and the correlation that the shared position in the pixel introduces is
measured against replicates (the variance of gold that the summed component variances miss).
"""
import numpy as np
import pytest

from tracer.integrator import Integrator
from tracer.render import render
from tracer.scene_file import load_scene

COMPONENTS = ("D", "ID", "IG", "IS", "H")


@pytest.fixture(scope="module")
def glossy():
    return load_scene("cornell-glossy")


def _image_mean_and_se(result, name):
    """Mean over the image (luminance-free: all channels) and its standard error from the
    per-pixel variances of the mean (pixels are independent)."""
    img = result.image(name)
    var = result.mean_variance(name)
    return img.mean(), np.sqrt(var.sum()) / img.size


def test_shared_primary_agrees_with_separate_estimators(glossy):
    spp = {"D": 24, "ID": 16, "IG": 16, "IS": 12, "H": 8}  # unequal: the later samples are not shared
    a = render(glossy, spp=spp, resolution=(32, 24), seed=1, estimators="separate")
    b = render(glossy, spp=spp, resolution=(32, 24), seed=2, estimators="shared-primary")
    assert b.estimators == "shared-primary" and set(b.films) == {"D", "ID", "IG", "IS", "full"}
    for name in COMPONENTS:
        ma, sa = _image_mean_and_se(a, name)
        mb, sb = _image_mean_and_se(b, name)
        assert ma > 0.0 and mb > 0.0
        z = (ma - mb) / np.hypot(sa, sb)
        assert abs(z) < 4.0, (name, ma, mb, z)
        # Per pixel: the z scores spread like a unit normal (no pixel region lost or doubled).
        va, vb = a.mean_variance(name), b.mean_variance(name)
        ok = (va + vb) > 0
        zp = (a.image(name) - b.image(name))[ok] / np.sqrt((va + vb)[ok])
        assert np.mean(np.abs(zp) > 4.0) < 0.01, name


def test_every_pixel_gets_every_sample_and_fewer_rays_are_traced(glossy):
    spp = 8
    a = render(glossy, spp=spp, resolution=(32, 24), seed=3, estimators="separate")
    b = render(glossy, spp=spp, resolution=(32, 24), seed=3, estimators="shared-primary")
    for name, film in b.films.items():
        assert np.all(film.count == spp), name  # dedicated: untraced samples are counted as zeros
    rays_a = sum(st.rays + st.shadow_rays for st in a.stats.values())
    rays_b = sum(st.rays + st.shadow_rays for st in b.stats.values())
    # One camera ray per pixel sample instead of one per estimator (five here), minus the
    # probes and skipped samples of the dedicated estimators.
    n = 32 * 24 * spp
    assert b.stats["D"].rays >= n  # the shared camera rays are counted once, with D
    assert rays_b < rays_a - 2 * n, (rays_a, rays_b)
    # The dedicated estimators trace only samples whose first hit has their lobe.
    assert b.stats["IS"].paths < n and b.stats["D"].paths == n and b.stats["full"].paths == n


def _replicate_over_estimate(scene, mode, sampler):
    """(replicate variance / estimated variance of gold, its standard error) at 32x24, 4 spp,
    96 replicates (distinct seeds).

    The standard error is a bootstrap over the replicates: gold's per-pixel values are
    heavy-tailed here (rare bright paths off the glossy box), so a delta-method error over
    pixels, which treats each pixel's replicate variance as well estimated, came out 2-3x too
    small (24 replicates: ratios 0.74-1.21 over four seed sets, each quoted +- 0.04-0.08)."""
    reps = 96
    res = (32, 24)
    integ = Integrator(scene, sampler=sampler)
    golds, est_var = [], []
    for r in range(reps):
        out = render(scene, spp=4, resolution=res, seed=100 + r, estimators=mode, integrator=integ)
        golds.append(out.image("gold"))
        est_var.append(out.mean_variance("gold"))
    golds, est_var = np.array(golds), np.array(est_var)

    def ratio_of(idx):
        emp = golds[idx].var(axis=0, ddof=1)  # per pixel and channel, from the replicates
        est = est_var[idx].mean(axis=0)
        ok = est > 0
        return emp[ok].sum() / est[ok].sum()  # a ratio of sums: one of noisy per-pixel values is biased

    rng = np.random.default_rng(0)
    ratio = ratio_of(np.arange(reps))
    se = np.std([ratio_of(rng.integers(0, reps, reps)) for _ in range(400)], ddof=1)
    print(f"{mode}, {sampler}: replicate / estimated variance of gold = {ratio:.3f} +- {se:.3f}")
    return ratio, se


@pytest.mark.parametrize("mode", ["separate", "shared-primary"])
def test_gold_variance_estimate_against_replicates(glossy, mode):
    """Replicates measure the true variance of gold; the estimate sums the components'.

    With independent samples (``sampler="independent"``, which the per-sample variance
    estimate assumes): independent estimators agree with the replicates (ratio 1 within its
    standard error).  Shared primary: the components are correlated through the common
    position in the pixel (edges, the glossy highlight), which the sum leaves out.  Measured
    (32x24, 4 spp, 96 replicates, four seed sets): replicate / estimate = 0.93-1.02 +- 0.05
    for ``separate`` and 0.89-1.03 +- 0.05 for ``shared-primary``: the covariance the sharing
    adds is below what this resolves, so the summed variances stay a usable estimate of gold's.
    """
    ratio, se = _replicate_over_estimate(glossy, mode, "independent")
    assert abs(ratio - 1.0) < 4 * se


@pytest.mark.parametrize("mode", ["separate", "shared-primary"])
def test_stratified_sampler_variance_below_the_estimate(glossy, mode):
    """The default sampler (Owen-scrambled Sobol, ``tracer.rng``) stratifies a pixel's samples,
    so its true variance is below the independent-sample estimate the films compute: that
    estimate is an upper bound (conservative) then.  Measured here: replicate / estimate
    about 0.5 for both modes; the test asserts it is below 1 by more than 4 standard errors
    (it fails if the samples are not stratified)."""
    ratio, se = _replicate_over_estimate(glossy, mode, "sobol")
    assert ratio + 4 * se < 1.0
