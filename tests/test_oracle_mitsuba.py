"""Independent oracle: our gold image against Mitsuba 3 on the same scenes (DESIGN.md section 3).

Both renderers integrate the same thing (see ``oracle_mitsuba`` for the
conventions), so their means may differ by noise only.  The statistic, per
colour channel: the image mean and the means of 8x8-pixel regions.  Standard
errors come from independent replicates of both renderers (different seeds):
the per-pixel variance across replicates, divided by the replicate count and
summed over the region's pixels (pixels are independent within a render,
which gives the estimate many more degrees of freedom than the spread of a
few region means would).  Pass: every |z| < 4 and, per channel, the
chi-square of the region z-scores has p > 1e-3.  A power check shows the same
statistic rejects a one-vertex depth error and a mirrored image.

Optional: skipped when mitsuba is not installed (``pip install -e '.[oracle]'``).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from tracer import load_scene
from tracer import lobes as L
from tracer.render import render

try:
    from oracle_mitsuba import import_mitsuba, render_mitsuba

    MITSUBA = import_mitsuba()
except ImportError as exc:  # the one optional dependency of the test suite
    pytest.skip(f"mitsuba not importable ({exc}); install with pip install -e '.[oracle]'",
                allow_module_level=True)

pytestmark = pytest.mark.slow

RESOLUTION = (32, 32)
BLOCK = 8  # region side in pixels
MAX_BOUNCES = 4
Z_MAX = 4.0
CHI2_P_MIN = 1e-3
OUR_REPLICATES = 6
MITSUBA_REPLICATES = 8


def glossy_variant():
    """The Cornell box with a mirror short block and a GGX (alpha 0.2) over Lambert tall block.

    Built from the shipped cornell-glossy (mirror rho_s 0.9; Phong over a
    dimmed white base) by swapping the Phong lobe for GGX: Mitsuba has no Phong.
    """
    base = load_scene("cornell-glossy")
    m = base.materials.copy()
    tall = base.material_names.index("tall_block")
    m[tall, L.GLOSSY_MODEL] = L.GGX
    m[tall, L.ALPHA_X] = m[tall, L.ALPHA_Y] = 0.2
    assert m[base.material_names.index("short_block"), L.SPECULAR_MODEL] == L.MIRROR
    return dataclasses.replace(base, name="cornell-mirror-ggx", materials=m, _bvh=None).finalize()


def ours(scene, spp, seeds):
    """(R, H, W, 3) gold images, one independent render per seed."""
    images = []
    for seed in seeds:
        result = render(scene, "main", spp=spp, seed=seed, max_bounces=MAX_BOUNCES, resolution=RESOLUTION)
        assert result.discarded == 0
        images.append(result.image("gold"))
    return np.stack(images)


def regions(image, block=BLOCK):
    """(H, W, 3) -> (H/block, W/block, 3) sums over block x block pixels."""
    h, w, c = image.shape
    return image.reshape(h // block, block, w // block, block, c).sum(axis=(1, 3))


def compare(a, b, block=BLOCK):
    """z-scores of mean(a) - mean(b) for the image and each region; a, b : (R, H, W, 3) replicates."""
    def mean_and_var(x):
        return x.mean(axis=0), x.var(axis=0, ddof=1) / x.shape[0]

    mean_a, var_a = mean_and_var(a)
    mean_b, var_b = mean_and_var(b)
    diff, var = mean_a - mean_b, var_a + var_b
    n_pix = diff.shape[0] * diff.shape[1]
    image_b = mean_b.sum(axis=(0, 1)) / n_pix
    z_image = diff.sum(axis=(0, 1)) / np.sqrt(var.sum(axis=(0, 1)))
    z_region = regions(diff, block) / np.sqrt(regions(var, block))
    return {
        "z_image": z_image,
        "rel_image": diff.sum(axis=(0, 1)) / n_pix / image_b,
        "rel_se_image": np.sqrt(var.sum(axis=(0, 1))) / n_pix / image_b,
        "z_region": z_region,
        "chi2_p": chi2.sf(np.sum(z_region**2, axis=(0, 1)), z_region.shape[0] * z_region.shape[1]),
    }


def report(name, stats):
    return (f"{name}: image rel diff {np.array2string(stats['rel_image'], precision=5)} "
            f"(rel se {np.array2string(stats['rel_se_image'], precision=5)}), "
            f"z {np.array2string(stats['z_image'], precision=2)}; "
            f"regions max |z| {np.abs(stats['z_region']).max():.2f}, "
            f"chi2 p {np.array2string(stats['chi2_p'], precision=3)}")


def agrees(stats):
    return (np.all(np.abs(stats["z_image"]) < Z_MAX) and np.all(np.abs(stats["z_region"]) < Z_MAX)
            and np.all(stats["chi2_p"] > CHI2_P_MIN))


# spp per replicate: Mitsuba is several times faster, so it gets more samples and its
# share of the standard error stays small.
CASES = {
    "cornell": (lambda: load_scene("cornell"), 384, 1024),
    "cornell-mirror-ggx": (glossy_variant, 256, 1024),
}


@pytest.fixture(scope="module")
def renders():
    out = {}
    for name, (make, our_spp, mi_spp) in CASES.items():
        scene = make()
        a = ours(scene, our_spp, range(1000, 1000 + OUR_REPLICATES))
        b = render_mitsuba(scene, "main", spp=mi_spp, max_bounces=MAX_BOUNCES, resolution=RESOLUTION,
                           seeds=range(MITSUBA_REPLICATES))
        out[name] = (scene, a, b)
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_gold_matches_mitsuba(renders, name):
    _, a, b = renders[name]
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
    stats = compare(a, b)
    print(report(name, stats))
    assert agrees(stats), report(name, stats)


def test_comparison_has_power(renders):
    """The statistic must reject what a convention slip would give: one vertex too few, a flipped image."""
    scene, a, b = renders["cornell"]
    shallow = render_mitsuba(scene, "main", spp=CASES["cornell"][2], max_bounces=MAX_BOUNCES - 1,
                             resolution=RESOLUTION, seeds=range(MITSUBA_REPLICATES))
    depth_off = compare(a, shallow)
    print(report("cornell vs Mitsuba one vertex short", depth_off))
    assert not agrees(depth_off)
    # Ours has the extra vertex, so is brighter; the red channel (most interreflection) shows it clearly.
    assert depth_off["z_image"][0] > Z_MAX
    assert np.sum(depth_off["z_region"] > Z_MAX) >= depth_off["z_region"].size // 4
    mirrored = compare(a, b[:, :, ::-1, :])
    print(report("cornell vs mirrored Mitsuba", mirrored))
    assert np.abs(mirrored["z_region"]).max() > Z_MAX
