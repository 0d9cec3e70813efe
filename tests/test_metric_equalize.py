"""Appendix A: Peli contrast pyramid, binary search on the albedo scale, hue shift; stimuli."""
import numpy as np
import pytest

from metric import MetricInputError
from metric.equalize import (
    albedo_scale,
    contrast_pyramid,
    downsample,
    equalise,
    hue_shift,
    summary_contrast,
    upsample_bilinear,
)
from metric.indicators import LUMINANCE_709
from metric.model import COMPOSITES
from metric.stimuli import build_stimuli, compose, display_exposure, to_srgb8


def scene_like(h=64, w=48, seed=0):
    """A high-contrast direct image (lit disc, dark surround, texture) and a smooth albedo."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    lit = ((xx - 0.3) ** 2 + (yy - 0.4) ** 2) < 0.05
    direct = np.where(lit[..., None], 1.0, 0.02) * (0.6 + 0.4 * rng.random((h, w, 1))) * [1.0, 0.9, 0.8]
    albedo = np.stack([0.5 + 0.1 * xx, 0.4 + 0.05 * yy, 0.3 + 0 * xx], -1)
    return direct, albedo


def test_constant_image_has_zero_contrast():
    for shape in ((32, 32, 3), (17, 5, 3), (1, 9, 3)):
        assert summary_contrast(np.full(shape, 0.37)) == 0.0
    assert summary_contrast(np.zeros((8, 8, 3))) == 0.0
    assert summary_contrast(np.zeros((0, 0, 3))) == 0.0


def test_contrast_is_scale_invariant_and_counts_each_level():
    direct, _ = scene_like()
    assert summary_contrast(5.0 * direct) == pytest.approx(summary_contrast(direct), rel=1e-12)
    # A checkerboard of period 2: only level 0 has contrast, |C| = |m - v| / m at every pixel.
    board = np.indices((16, 16)).sum(0) % 2 * 0.5 + 0.25
    levels = contrast_pyramid(board)
    assert len(levels) == 4
    assert np.abs(levels[0]) == pytest.approx(np.full((16, 16), 0.25 / 0.5))
    assert all(np.allclose(c, 0.0) for c in levels[1:])
    assert summary_contrast(board) == pytest.approx(0.5)


def test_pyramid_resampling():
    img = np.arange(12.0).reshape(3, 4)
    small = downsample(img)
    assert small.shape == (2, 2)
    assert small[0, 0] == pytest.approx(np.mean([0, 1, 4, 5]))
    assert small[1, 1] == pytest.approx(np.mean([10, 11, 10, 11]))  # odd row repeated
    # Bilinear upsampling reproduces a linear ramp away from the borders.
    ramp = np.add.outer(np.arange(8.0), 2 * np.arange(8.0))
    up = upsample_bilinear(downsample(ramp), ramp.shape)
    assert up[1:-1, 1:-1] == pytest.approx(ramp[1:-1, 1:-1])


def test_binary_search_recovers_known_ambient_scale():
    direct, albedo = scene_like()
    for s_true in (0.05, 0.7, 3.0):
        gold = direct + s_true * albedo
        target = summary_contrast(gold)
        result = equalise(direct, albedo, target)
        assert result.reached
        assert result.contrast_after == pytest.approx(target, rel=1e-5)
        assert result.scale == pytest.approx(s_true, rel=1e-4)
        assert result.contrast_before > target


def test_search_edge_cases():
    direct, albedo = scene_like()
    # Already below the target: no ambient.
    s, c, ok = albedo_scale(direct + albedo, albedo, summary_contrast(direct))
    assert s == 0.0 and ok
    # Target below what the albedo alone can reach: the closest, flagged.
    s, c, ok = albedo_scale(direct, albedo, 0.0)
    assert not ok and s > 0 and c < summary_contrast(direct)
    with pytest.raises(MetricInputError):
        albedo_scale(direct, albedo[:10], 0.5)


def test_hue_shift_matches_mean_hue_and_keeps_luminance():
    _, albedo = scene_like()
    indirect = np.ones_like(albedo) * [0.6, 0.3, 0.1] * np.linspace(0.5, 1.5, albedo.shape[1])[None, :, None]
    shifted = hue_shift(albedo, indirect)
    mean_s = shifted.reshape(-1, 3).mean(0)
    mean_i = indirect.reshape(-1, 3).mean(0)
    assert mean_s / (mean_s @ LUMINANCE_709) == pytest.approx(mean_i / (mean_i @ LUMINANCE_709), rel=1e-12)
    assert mean_s @ LUMINANCE_709 == pytest.approx(albedo.reshape(-1, 3).mean(0) @ LUMINANCE_709, rel=1e-12)
    assert np.array_equal(hue_shift(albedo, np.zeros_like(albedo)), albedo)


def synthetic_components(seed=0):
    direct, albedo = scene_like(seed=seed)
    rng = np.random.default_rng(seed + 1)
    comps = {"D": direct}
    for k, name in enumerate(("ID", "IG", "IS")):
        comps[name] = albedo * (0.3 / (k + 1)) * (0.8 + 0.4 * rng.random(albedo.shape[:2]))[..., None]
    comps["H"] = 0.01 * albedo
    return comps, albedo


def test_compose_and_build_stimuli():
    comps, albedo = synthetic_components()
    images = compose(comps)
    assert list(images) == list(COMPOSITES)
    assert images["D+ID+IS"] == pytest.approx(comps["D"] + comps["ID"] + comps["IS"])
    assert images["gold"] == pytest.approx(images["D+ID+IG+IS"] + comps["H"])
    stimuli, manifest = build_stimuli(comps, albedo)
    target = manifest["target_contrast"]
    assert np.array_equal(stimuli["gold"], images["gold"])
    for name, entry in manifest["images"].items():
        assert np.all(np.isfinite(stimuli[name]))
        if entry["albedo_scale"] > 0:
            assert entry["reached"] and entry["contrast_after"] == pytest.approx(target, rel=1e-5)
        else:
            assert entry["contrast_before"] <= target
    assert manifest["images"]["D"]["albedo_scale"] > manifest["images"]["D+ID"]["albedo_scale"]
    with pytest.raises(MetricInputError, match="missing component image IG"):
        compose({"D": comps["D"], "ID": comps["ID"], "IS": comps["IS"]})


def test_display_mapping():
    comps, _ = synthetic_components()
    gold = compose(comps)["gold"]
    exposure = display_exposure(gold)
    out = to_srgb8(gold, exposure)
    assert out.dtype == np.uint8 and out.shape == gold.shape
    assert display_exposure(np.zeros((4, 4, 3))) == 1.0
    assert to_srgb8(np.array([[[0.0, 0.0031308, 1.0]]]), 1.0).tolist() == [[[0, 10, 255]]]
