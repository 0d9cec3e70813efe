"""Indicators (eqs 5, 6, lobe counts) on synthetic G-buffers with known answers."""
import numpy as np
import pytest

from metric import MetricInputError
from metric.indicators import (
    EMPTY_VIEW,
    Indicators,
    gbuffer_indicators,
    image_reflectivities,
    indicators,
    indicators_from_flag,
    is_high_gloss,
    lobe_counts,
    luminance,
    pixel_reflectivities,
    split_gloss,
)

GREY = np.ones(3)


def two_material_gbuffer(h=4, w=6):
    """Left half: diffuse grey 0.5; right half: low-gloss grey 0.25 plus mirror 0.25."""
    rho = {k: np.zeros((h, w, 3)) for k in ("rho_d", "rho_hg", "rho_lg", "rho_s")}
    rho["rho_d"][:, : w // 2] = 0.5
    rho["rho_lg"][:, w // 2:] = 0.25
    rho["rho_s"][:, w // 2:] = 0.25
    rho["material_id"] = np.zeros((h, w), np.int32)
    rho["material_id"][:, w // 2:] = 1
    return rho


def lobes(gb):
    return gb["rho_d"], gb["rho_hg"], gb["rho_lg"], gb["rho_s"]


def test_image_reflectivities_known_answer():
    x = image_reflectivities(*lobes(two_material_gbuffer()))
    # Each half holds the same total reflectance 0.5 per pixel.
    assert x.as_array() == pytest.approx([0.5, 0.0, 0.25, 0.25], abs=1e-15)
    assert not x.empty


def test_pixel_reflectivities_and_counts_differ_from_eq5_as_defined():
    gb = two_material_gbuffer()
    gb["rho_d"][:, :3] = 0.1  # diffuse half darker: eq 5 shifts, eq 6 does not
    x5 = image_reflectivities(*lobes(gb))
    x6 = pixel_reflectivities(*lobes(gb))
    xc = lobe_counts(*lobes(gb))
    assert x5.as_array() == pytest.approx([0.1 / 0.6, 0, 0.25 / 0.6, 0.25 / 0.6])
    assert x6.as_array() == pytest.approx([0.5, 0, 0.25, 0.25])
    # Pixels with a lobe: diffuse 12, low gloss 12, specular 12 -> normalised by 36.
    assert xc.as_array() == pytest.approx([1 / 3, 0, 1 / 3, 1 / 3])


def test_luminance_weights_colour():
    rho = np.zeros((1, 2, 3))
    rho[0, 0] = [1, 0, 0]
    zero = np.zeros_like(rho)
    spec = np.zeros_like(rho)
    spec[0, 1] = [0, 0, 1]
    x = image_reflectivities(rho, zero, zero, spec)
    assert x.x_d == pytest.approx(0.2126 / (0.2126 + 0.0722))
    assert luminance(np.array([1.0, 1.0, 1.0])) == pytest.approx(1.0)
    mean = image_reflectivities(rho, zero, zero, spec, colour_weights=np.full(3, 1 / 3))
    assert mean.x_d == pytest.approx(0.5)


def test_random_gbuffer_matches_per_pixel_definition():
    rng = np.random.default_rng(1)
    arrays = [rng.random((7, 5, 3)) * s for s in (0.5, 0.1, 0.2, 0.1)]
    mask = rng.random((7, 5)) < 0.7
    weights = rng.random((7, 5))
    lum = [a @ np.array([0.2126, 0.7152, 0.0722]) for a in arrays]
    wm = weights * mask
    expected5 = np.array([np.sum(wm * l) for l in lum])
    expected5 /= expected5.sum()
    total = sum(lum)
    expected6 = np.array([np.sum(wm * l / total) for l in lum]) / wm.sum()
    x5 = image_reflectivities(*arrays, mask=mask, weights=weights)
    x6 = pixel_reflectivities(*arrays, mask=mask, weights=weights)
    assert x5.as_array() == pytest.approx(expected5, rel=1e-12)
    assert x6.as_array() == pytest.approx(expected6, rel=1e-12)
    for x in (x5, x6, lobe_counts(*arrays, mask=mask)):
        assert x.as_array().sum() == pytest.approx(1.0, abs=1e-12)
    # Scalar (already-luminance) lobe arrays give the same answer as RGB ones.
    assert image_reflectivities(*lum, mask=mask, weights=weights).as_array() == pytest.approx(expected5)


def test_gbuffer_form_masks_misses_and_flag_form_agrees():
    gb = two_material_gbuffer()
    gb["material_id"][0, :] = -1
    gb["rho_d"][0, :] = 7.0  # garbage where nothing was hit must not count
    x = gbuffer_indicators(gb)
    assert x.as_array() == pytest.approx([0.5, 0.0, 0.25, 0.25])
    high = np.zeros(gb["material_id"].shape, bool)
    high[:, -1] = True
    rho_g = gb["rho_lg"]
    rho_hg, rho_lg = split_gloss(rho_g, high)
    assert np.all(rho_hg[:, :-1] == 0) and np.all(rho_lg[:, -1] == 0)
    for method in ("image", "pixel", "counts"):
        a = indicators_from_flag(gb["rho_d"], rho_g, high, gb["rho_s"], method=method,
                                 mask=gb["material_id"] >= 0)
        b = indicators(gb["rho_d"], rho_hg, rho_lg, gb["rho_s"], method=method,
                       mask=gb["material_id"] >= 0)
        assert a == b
        assert a.x_hg > 0


def test_empty_and_black_views_fall_back():
    zero = np.zeros((3, 3, 3))
    for fn in (image_reflectivities, pixel_reflectivities, lobe_counts):
        assert fn(zero, zero, zero, zero) == EMPTY_VIEW
        assert fn(np.zeros((0, 0, 3)), *(np.zeros((0, 0, 3)),) * 3) == EMPTY_VIEW
    gb = two_material_gbuffer()
    gb["material_id"][:] = -1
    assert gbuffer_indicators(gb).empty


def test_gloss_split_thresholds():
    assert is_high_gloss(ward_alpha=np.array([0.04, 0.05, 0.0500001])).tolist() == [True, True, False]
    assert is_high_gloss(phong_n=np.array([319.9, 320, 1e5])).tolist() == [False, True, True]
    assert bool(is_high_gloss(ggx_alpha=0.05))
    with pytest.raises(MetricInputError):
        is_high_gloss()


def test_bad_input_raises_metric_error():
    good = np.zeros((2, 2, 3))
    with pytest.raises(MetricInputError, match="rho_hg"):
        image_reflectivities(good, np.zeros((3, 2, 3)), good, good)
    with pytest.raises(MetricInputError, match="rho_d"):
        pixel_reflectivities(np.full((2, 2, 3), np.nan), good, good, good)
    with pytest.raises(MetricInputError, match="finite"):
        image_reflectivities(np.full((2, 2, 3), np.inf), good, good, good)
    with pytest.raises(MetricInputError, match="mask"):
        image_reflectivities(good, good, good, good, mask=np.ones(3, bool))
    with pytest.raises(MetricInputError, match="method"):
        indicators(good, good, good, good, method="bogus")
    with pytest.raises(MetricInputError, match="x_s"):
        Indicators.from_values(0.5, 0.2, 0.2, 0.3)
    with pytest.raises(MetricInputError, match="exceeds 1"):
        Indicators.from_values(0.7, 0.2, 0.2)
    with pytest.raises(MetricInputError, match="x_hg"):
        Indicators.from_values(0.5, float("nan"), 0.2)
    assert Indicators.from_values(0.5, 0.2, 0.2).x_s == pytest.approx(0.1)
