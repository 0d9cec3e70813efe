"""Textures: exact sRGB decoding, packing, and the bilinear wrap-around lookup kernel."""
import numpy as np
import pytest
from PIL import Image

from tracer.errors import SceneError
from tracer.texture_kernels import sample_texture
from tracer.textures import load_texture, pack_textures, srgb_to_linear


def test_srgb_decoding_matches_the_iec_formula():
    assert srgb_to_linear(0.0) == 0.0
    assert srgb_to_linear(1.0) == pytest.approx(1.0, abs=1e-15)
    assert srgb_to_linear(0.04) == pytest.approx(0.04 / 12.92, rel=1e-15)  # linear segment
    assert srgb_to_linear(0.5) == pytest.approx(((0.5 + 0.055) / 1.055) ** 2.4, rel=1e-15)
    # The two pieces meet at the knee (continuity to 1e-7 is what the standard's constants give).
    knee = 0.04045
    assert abs(knee / 12.92 - ((knee + 0.055) / 1.055) ** 2.4) < 1e-7
    values = np.linspace(0, 1, 1001)
    assert np.all(np.diff(srgb_to_linear(values)) > 0)


def test_png_is_decoded_to_linear_at_load(tmp_path):
    encoded = np.array([[[0, 10, 128], [255, 200, 64]]], dtype=np.uint8)  # 1 x 2 image
    Image.fromarray(encoded, "RGB").save(tmp_path / "t.png")
    texels = load_texture(tmp_path / "t.png", "test")
    assert texels.shape == (1, 2, 3) and texels.dtype == np.float64
    np.testing.assert_allclose(texels, srgb_to_linear(encoded / 255.0), rtol=0, atol=1e-15)


def test_missing_or_broken_image_raises_scene_error(tmp_path):
    with pytest.raises(SceneError, match="x.toml: materials.m.diffuse_texture: file not found"):
        load_texture(tmp_path / "none.png", "x.toml: materials.m.diffuse_texture")
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(SceneError, match="cannot read image"):
        load_texture(tmp_path / "bad.png", "x.toml: materials.m.diffuse_texture")


def _two_by_two():
    # Image rows from the top: row 0 = (a, b), row 1 = (c, d).
    a, b, c, d = [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 1.0]
    image = np.array([[a, b], [c, d]])
    return pack_textures([image]), np.array(a), np.array(b), np.array(c), np.array(d)


def _sample(tex, k, u, v):
    return np.array(sample_texture(tex.data, tex.offset, tex.width, tex.height, k, u, v))


def test_texel_centres_and_orientation():
    tex, a, b, c, d = _two_by_two()
    # v = 0 is the bottom of the image, so the top row (a, b) sits at v = 0.75.
    np.testing.assert_allclose(_sample(tex, 0, 0.25, 0.75), a, atol=1e-15)
    np.testing.assert_allclose(_sample(tex, 0, 0.75, 0.75), b, atol=1e-15)
    np.testing.assert_allclose(_sample(tex, 0, 0.25, 0.25), c, atol=1e-15)
    np.testing.assert_allclose(_sample(tex, 0, 0.75, 0.25), d, atol=1e-15)


def test_bilinear_mix_at_known_points():
    tex, a, b, c, d = _two_by_two()
    np.testing.assert_allclose(_sample(tex, 0, 0.5, 0.5), (a + b + c + d) / 4, atol=1e-15)
    # Between a and b on the top row, a quarter of the way: x = 0.25 * 2 - 0.5 + 0.25 ...
    u = 0.25 + 0.5 * 0.3  # 30 % of the way from a's centre to b's centre
    np.testing.assert_allclose(_sample(tex, 0, u, 0.75), 0.7 * a + 0.3 * b, atol=1e-15)
    v = 0.25 + 0.5 * 0.6  # 60 % of the way from c (bottom) up to a (top)
    np.testing.assert_allclose(_sample(tex, 0, 0.25, v), 0.4 * c + 0.6 * a, atol=1e-15)


def test_wrap_addressing():
    tex, a, b, c, d = _two_by_two()
    # At u = 0 the lookup sits halfway between the last and the first column.
    np.testing.assert_allclose(_sample(tex, 0, 0.0, 0.75), 0.5 * a + 0.5 * b, atol=1e-15)
    np.testing.assert_allclose(_sample(tex, 0, 0.0, 0.0), (a + b + c + d) / 4, atol=1e-15)
    for du, dv in ((1, 0), (-3, 2), (7, -5)):
        np.testing.assert_allclose(_sample(tex, 0, 0.3 + du, 0.65 + dv), _sample(tex, 0, 0.3, 0.65), atol=1e-12)


def _reference_bilinear(image, u, v):
    """Independent numpy bilinear lookup with repeat addressing (row 0 = top = v 1)."""
    h, w, _ = image.shape
    x, y = u * w - 0.5, v * h - 0.5
    i0, j0 = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - i0, y - j0

    def texel(i, j):
        return image[h - 1 - (j % h), i % w]

    return ((1 - fx) * (1 - fy) * texel(i0, j0) + fx * (1 - fy) * texel(i0 + 1, j0)
            + (1 - fx) * fy * texel(i0, j0 + 1) + fx * fy * texel(i0 + 1, j0 + 1))


def test_random_lookups_match_reference_on_packed_textures():
    rng = np.random.default_rng(7)
    images = [rng.uniform(size=(3, 5, 3)), rng.uniform(size=(4, 2, 3)), rng.uniform(size=(1, 1, 3))]
    tex = pack_textures(images)
    assert tex.count == 3 and tex.offset.tolist() == [0, 15, 23]
    for k, image in enumerate(images):
        for u, v in rng.uniform(-2, 3, size=(50, 2)):
            np.testing.assert_allclose(_sample(tex, k, u, v), _reference_bilinear(image, u, v), atol=1e-12)


def test_non_finite_uv_gives_a_finite_texel():
    tex, *_ = _two_by_two()
    for u, v in ((np.nan, 0.5), (np.inf, 0.2), (0.1, -np.inf)):
        assert np.all(np.isfinite(_sample(tex, 0, u, v)))
    assert np.all(np.isfinite(_sample(tex, 0, 1e300, -1e300)))
