"""Denoising by component (app.denoise): the OIDN wrapper, each component's guides (the
demodulation by albedo, what a mirror shows), `pic render --denoise`, and that the denoised
composite is closer to a converged reference than the raw one at a low sample count."""
from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main
from app.denoise import components as dc
from app.denoise.oidn_filter import OIDN
from app.files.imageio import read_exr
from cli_checks import file_tree, pic_refuses
from scene_builders import make_scene, material, quad
from tracer import lobes as L
from tracer.camera import camera_basis
from tracer.gbuffer import render_gbuffer_with
from tracer.scene import View


@pytest.fixture(scope="module")
def oidn():
    return OIDN()


def test_oidn_removes_noise_from_a_flat_image_and_keeps_its_level(oidn):
    rng = np.random.default_rng(1)
    clean = np.full((32, 40, 3), 0.6)
    noisy = clean * rng.gamma(4.0, 0.25, clean.shape)  # mean 1: unbiased noise, std 0.5 of the level
    out = oidn.run(noisy, quality="fast")
    assert out.shape == noisy.shape and out.dtype == np.float32
    assert np.std(out - clean) < 0.25 * np.std(noisy - clean)
    assert abs(float(out.mean()) - 0.6) < 0.05


def test_oidn_refuses_bad_shapes_and_cleans_non_finite_input(oidn):
    with pytest.raises(ValueError):
        oidn.run(np.zeros((4, 4)))
    with pytest.raises(ValueError):
        oidn.run(np.zeros((4, 4, 3)), normal=np.zeros((4, 4, 3)))  # a normal needs an albedo
    with pytest.raises(ValueError):
        oidn.run(np.zeros((4, 4, 3)), quality="best")
    x = np.full((8, 8, 3), 0.5)
    x[2, 3] = np.nan
    x[4, 4] = np.inf
    assert np.all(np.isfinite(oidn.run(x)))


def _checker_scene():
    """A textured-looking floor: two materials in stripes, lit by a grey environment."""
    tris, mats = [], []
    for k in range(8):
        tris += quad((-4 + k, -4, 0), (1, 0, 0), (0, 8, 0))
        mats += [k % 2, k % 2]
    view = View("v", np.array([0.0, 0.0, 5.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]), 50.0, 48, 40)
    return make_scene(tris, [material(rho_d=(0.8, 0.2, 0.1)), material(rho_d=(0.1, 0.3, 0.9))], mats,
                      {"v": view}, environment=(1.0, 1.0, 1.0))


def test_demodulated_components_keep_the_texture_the_denoiser_never_sees(oidn):
    # An ID image that is albedo x (smooth irradiance), noise-free: demodulated it is smooth,
    # and after the denoiser and remodulation it comes back unchanged, stripes and all.
    scene = _checker_scene()
    cam = camera_basis(scene.views["v"])
    gb = render_gbuffer_with(scene, cam)
    assert (gb.material_id >= 0).all()
    h, w = gb.material_id.shape
    irradiance = np.linspace(0.5, 1.5, w)[None, :, None] * np.ones((h, w, 3))
    image = gb.rho_d * irradiance
    g = dc.component_guides("ID", scene, cam, gb)
    np.testing.assert_allclose(g.demodulate, gb.rho_d)
    out = dc.denoise_image(image, g, gb, "fast", oidn)
    rel = np.abs(out - image) / image
    # Measured: 0.7 % mean, 4.6 % at most inside a 2-pixel border (OIDN's borders reach 25 %);
    # a texture that went through the denoiser would be blurred across the 8:1 stripes
    assert rel.mean() < 0.02 and rel[2:-2, 2:-2].max() < 0.1
    # the same image denoised as it is, guided by the albedo: also close (a control that the
    # tolerance is not loose: noise added is removed only with the guides)
    rng = np.random.default_rng(2)
    noisy = image * rng.gamma(8.0, 1 / 8.0, image.shape)
    err_raw = np.mean(np.abs(noisy - image) / image)
    err_dn = np.mean(np.abs(dc.denoise_image(noisy, g, gb, "fast", oidn) - image) / image)
    assert err_dn < 0.35 * err_raw


def _mirror_scene():
    """A mirror floor (z = 0) below the camera and, above it, a red diffuse ceiling (z = 2):
    looking down at the mirror the camera sees the ceiling reflected."""
    floor = quad((-50, -50, 0), (100, 0, 0), (0, 100, 0))
    ceiling = quad((-50, -50, 2), (0, 100, 0), (100, 0, 0))  # normal -z, facing the floor
    mats = [material(rho_s=(0.9, 0.9, 0.9), specular=L.MIRROR), material(rho_d=(0.7, 0.1, 0.1))]
    view = View("v", np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), 40.0, 16, 12)
    return make_scene(floor + ceiling, mats, [0, 0, 1, 1], {"v": view})


def test_the_mirror_guides_are_the_reflected_surface_times_rho_s():
    scene = _mirror_scene()
    cam = camera_basis(scene.views["v"])
    gb = render_gbuffer_with(scene, cam)
    assert (gb.material_id == 0).all()  # every pixel sees the mirror
    albedo, normal = dc.mirror_guides(scene, cam, gb)
    np.testing.assert_allclose(albedo, np.broadcast_to(0.9 * np.array([0.7, 0.1, 0.1]), albedo.shape), rtol=1e-6)
    np.testing.assert_allclose(normal, np.broadcast_to([0.0, 0.0, -1.0], normal.shape), atol=1e-6)
    # the other components keep the visible surface's guides
    assert np.allclose(dc.component_guides("H", scene, cam, gb).albedo, 0.9)


def test_render_denoise_writes_denoised_beside_unchanged_raw_outputs(tmp_path):
    plain, dn = tmp_path / "plain", tmp_path / "dn"
    args = ["render", "--scene", "cornell-glossy", "--spp", "2", "--res", "24x16", "--seed", "3", "--quiet"]
    assert main([*args, "--out", str(plain)]) == 0
    assert main([*args, "--out", str(dn), "--denoise"]) == 0
    for name in ("D", "ID", "IG", "IS", "H", "gold", "silver"):
        np.testing.assert_array_equal(read_exr(dn / f"{name}.exr"), read_exr(plain / f"{name}.exr"))
    folder = dn / "denoised"
    for name in ("D", "ID", "IG", "IS", "H", "gold", "gold-whole"):
        assert (folder / f"{name}.exr").is_file() and (folder / f"{name}.png").is_file()
    parts = sum(read_exr(folder / f"{c}.exr").astype(np.float64) for c in ("D", "ID", "IG", "IS", "H"))
    np.testing.assert_allclose(read_exr(folder / "gold.exr"), parts, rtol=1e-5, atol=1e-6)
    doc = json.loads((folder / "summary.json").read_text())
    assert doc["quality"] == "fast" and doc["clean_aux"] is True
    assert set(doc["seconds"]) == {"D", "ID", "IG", "IS", "H", "gold-whole"}
    summary = json.loads((dn / "summary.json").read_text())
    assert summary["denoise"]["quality"] == "fast" and summary["denoise"]["seconds"] > 0


def test_render_denoise_bad_quality_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "x"
    pic_refuses(capsys, ["render", "--scene", "cornell-glossy", "--spp", "1", "--res", "8x8", "--out", str(out),
                         "--denoise", "best"], "--denoise", "fast")
    assert not out.exists()
    keep = tmp_path / "keep"
    keep.mkdir()
    (keep / "mine.txt").write_text("x")
    before = file_tree(keep)
    pic_refuses(capsys, ["render", "--scene", "cornell-glossy", "--out", str(keep), "--denoise", "slow"], "--denoise")
    assert file_tree(keep) == before


@pytest.mark.slow
def test_the_denoised_composite_is_closer_to_the_reference_than_the_raw_one(oidn):
    # cornell-glossy at 4 spp against 256 spp, by HDR-FLIP (fixed seeds: measured 0.207 raw,
    # 0.147 denoised by component, 0.152 denoised as one image); the margins leave room for
    # OIDN's builds, not for a denoiser that does nothing.
    from app.measure.bench import hdr_flip
    from tracer import load_scene
    from tracer.render import render

    scene = load_scene("cornell-glossy", resolution=(96, 72))
    view = scene.view(None)
    low = render(scene, view, spp=4, seed=5)
    ref = render(scene, view, spp=256, seed=6)
    dn = dc.denoise_components({c: low.image(c) for c in low.components}, scene, camera_basis(view), low.gbuffer,
                               "fast", oidn)
    gold = ref.image("gold")
    raw = hdr_flip(low.image("gold"), gold)
    by_component = hdr_flip(dn.images["gold"], gold)
    whole = hdr_flip(dc.denoise_gold(low.image("gold"), low.gbuffer, "fast", oidn, scene=scene), gold)
    assert by_component < 0.8 * raw, (by_component, raw)
    assert whole < 0.85 * raw, (whole, raw)


def test_a_still_session_publishes_its_snapshot_denoised_and_a_move_shows_raw_first():
    from app.interactive.session import Session, Settings
    from tracer import load_scene

    scene = load_scene("office", resolution=(32, 24))
    view = scene.view("3")
    with Session(scene, view, Settings(fps=20.0, denoise="fast"), seed=2) as s:
        s.step(0.3)
        snap = s.denoised(timeout=60.0)
        assert snap is not None and snap.denoised.view is view and snap.denoised.frame == snap.frame
        d = snap.denoised
        assert set(d.images) == {*snap.components, "gold"} and d.seconds > 0 and d.quality == "fast"
        for c in snap.components:
            assert d.images[c].shape == snap.mean[c].shape and np.all(np.isfinite(d.images[c]))
        np.testing.assert_allclose(d.images["gold"], sum(d.images[c].astype(np.float64) for c in snap.components),
                                   rtol=1e-5, atol=1e-6)
        # the raw films are untouched: the snapshot's means are the films' own
        mean, _, _ = s.films.stats()
        for c in snap.components:
            np.testing.assert_array_equal(snap.mean[c], mean[c])
        import dataclasses

        moved = dataclasses.replace(view, eye=np.asarray(view.eye) + np.array([0.05, 0.0, 0.0]))
        s.set_view(moved)
        first = s.step(0.05)
        assert first.view is moved and (first.denoised is None or first.denoised.view is moved)
        s.update(denoise=None)
        off = s.step(0.05)
        assert off.denoised is None and s.denoised(timeout=0.1) is None


def test_a_bad_denoise_setting_is_a_usage_error():
    from app.errors import UsageError
    from app.interactive.session import Settings

    with pytest.raises(UsageError, match="denoise"):
        Settings(denoise="best").validate()


def test_the_denoise_curve_measures_raw_and_denoised_error_per_component():
    from app.measure.denoise_curve import denoise_curves, slope
    from tracer import load_scene

    scene = load_scene("cornell-glossy", resolution=(24, 18))
    res = denoise_curves(scene, scene.view(None), [1, 4], reference_spp=16)
    assert res["spp"] == [1, 4] and set(res["components"]) == set(scene_components_of(scene))
    for d in res["components"].values():
        assert len(d["raw"]) == len(d["denoised"]) == 2 and all(np.isfinite(d["raw"] + d["denoised"]))
    assert slope([1, 2, 4], [1.0, 0.5, 0.25]) == pytest.approx(-1.0)


def scene_components_of(scene):
    from tracer.estimators import scene_components

    return scene_components(scene.lobes_present(), "pure")
