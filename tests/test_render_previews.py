"""pic render's per-component PNGs share gold's exposure (for comparison), so IG and
IS look black to a newcomer; each component also gets a preview exposed on its own."""
import json

import numpy as np
import pytest
from PIL import Image

from app.cli import main
from app.cli.commands.render import write_previews
from app.files.imageio import preview_exposure, tonemap
from metric.colour import LUMINANCE_709

COMPONENTS = ("D", "ID", "IG", "IS", "H")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("previews") / "o"
    assert main(["render", "--scene", "cornell-glossy", "--res", "32x32", "--spp", "4", "--out", str(out),
                 "--quiet"]) == 0
    return out, json.loads((out / "summary.json").read_text())


def png_luminance(path):
    return np.asarray(Image.open(path), np.float64) @ LUMINANCE_709


def lit_p97(lum):
    lit = lum[lum > 0]
    return float(np.percentile(lit, 97)) if lit.size else 0.0


def test_every_component_has_a_preview_named_in_summary(rendered):
    out, summary = rendered
    png = summary["png"]
    assert png["shared"]["files"] == [f"{n}.png" for n in summary["images"]]
    assert png["shared"]["scale"] == summary["png_scale"]
    assert set(png["preview"]["files"]) == set(summary["components"]) == set(COMPONENTS)
    for c, name in png["preview"]["files"].items():
        assert name == f"preview/{c}.png" and (out / name).is_file()
        assert png["preview"]["scale"][c] > 0
    assert png["preview"]["all_zero"] == []


def test_previews_show_the_dim_components_the_shared_exposure_leaves_dark(rendered):
    out, summary = rendered
    scales = summary["png"]["preview"]["scale"]
    for c in ("IG", "IS"):
        assert scales[c] > summary["png_scale"]  # dimmer than gold: exposed up
        shared, preview = png_luminance(out / f"{c}.png"), png_luminance(out / "preview" / f"{c}.png")
        # The preview's bright end sits near the target (0.85 -> sRGB 237); the shared PNG's is far below.
        assert lit_p97(preview) > 200
        assert lit_p97(preview) > lit_p97(shared) + 20


def test_the_shared_pngs_keep_one_exposure(rendered):
    from app.files.imageio import read_exr

    out, summary = rendered
    scale = summary["png_scale"]
    for c in COMPONENTS:
        expected = tonemap(read_exr(out / f"{c}.exr"), scale)
        assert np.array_equal(np.asarray(Image.open(out / f"{c}.png")), expected)


def test_an_all_zero_component_gets_a_black_preview_and_a_null_scale(tmp_path):
    images = {"D": np.full((4, 4, 3), 0.5), "IS": np.zeros((4, 4, 3)), "H": np.full((4, 4, 3), np.nan)}
    scales = write_previews(tmp_path, images)
    assert scales["IS"] is None and scales["H"] is None
    assert not np.asarray(Image.open(tmp_path / "IS.png")).any()
    assert scales["D"] == pytest.approx(0.85 / 0.5)


def test_preview_exposure_ignores_unlit_pixels_and_a_few_fireflies():
    img = np.zeros((100, 100, 3))
    img[:2, :] = 0.01  # a small mirror: 2 % of the pixels, below the 97th percentile of the whole image
    img[0, :3] = 1e6  # fireflies
    assert preview_exposure(img) == pytest.approx(0.85 / 0.01)
    assert preview_exposure(np.zeros((3, 3, 3))) is None
    assert preview_exposure(np.full((3, 3, 3), np.inf)) is None
