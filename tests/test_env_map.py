"""Equirectangular environment maps: reading (.hdr, .exr), the sampling
distribution (chi-square, the pdf's integral), image-based lighting against analytic answers,
the decomposition under a map, degenerate maps and bad input."""
import json
import math

import numpy as np
import pytest
import trimesh
from scipy import integrate

from app.cli import main
from app.files.imageio import write_exr
from tracer.environment import Environment, read_env_map
from tracer.errors import SceneError
from tracer.integrator import Integrator
from tracer.render import render
from tracer.scene import View
from tracer.scene_file import load_scene

from chi2 import P_MIN, chi2_test, integrate_sphere
from scene_builders import make_scene, material, quad
from cli_checks import one_line_error


# ---------------------------------------------------------------- files
def float_to_rgbe(img):
    img = np.asarray(img, np.float64)
    m = img.max(axis=2)
    mant, exp = np.frexp(m)
    scale = np.where(m > 1e-32, mant * 256.0 / np.where(m > 0, m, 1.0), 0.0)
    out = np.zeros(img.shape[:2] + (4,), np.uint8)
    out[..., :3] = np.clip(img * scale[..., None], 0, 255).astype(np.uint8)
    out[..., 3] = np.where(m > 1e-32, exp + 128, 0).astype(np.uint8)
    return out


def _rle_channel(values):
    out, i, n = bytearray(), 0, len(values)
    while i < n:
        run = 1
        while i + run < n and run < 127 and values[i + run] == values[i]:
            run += 1
        if run >= 3:
            out += bytes([128 + run, values[i]])
            i += run
            continue
        start = i
        while i < n and i - start < 128 and not (i + 2 < n and values[i] == values[i + 1] == values[i + 2]):
            i += 1
        out += bytes([i - start]) + bytes(values[start:i])
    return bytes(out)


def write_rgbe(path, img, rle=True, exposure=None):
    rgbe = float_to_rgbe(img)
    h, w = rgbe.shape[:2]
    head = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n" + (f"EXPOSURE={exposure}\n".encode() if exposure else b"")
    body = bytearray(head + f"\n-Y {h} +X {w}\n".encode())
    for y in range(h):
        if rle:
            body += bytes([2, 2, w >> 8, w & 255])
            for c in range(4):
                body += _rle_channel(list(rgbe[y, :, c]))
        else:
            body += rgbe[y].tobytes()
    path.write_bytes(bytes(body))


def write_raw_exr(path, img):
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": np.ascontiguousarray(img)}).write(str(path))


def sun_and_sky(h=32, sun=(6, 40), sun_value=400.0):
    """A smooth sky (brighter towards the top) plus one very bright texel."""
    w = 2 * h
    v = (np.arange(h) + 0.5) / h
    sky = (0.2 + np.cos(np.pi * v).clip(0)[:, None] * np.array([0.4, 0.6, 1.0]))[:, None, :]
    img = np.broadcast_to(sky, (h, w, 3)).copy()
    img[sun[0] % h, sun[1] % w] = sun_value
    return img


@pytest.mark.parametrize("rle", [True, False])
def test_rgbe_reader_reads_flat_and_run_length_encoded_scanlines(tmp_path, rle):
    img = np.zeros((8, 16, 3))
    img[:, :8] = [1.0, 0.5, 0.25]
    img[3, 3:12] = [4.0, 2.0, 0.0]
    img[5, 15] = [0.125, 0.125, 0.125]
    write_rgbe(tmp_path / "a.hdr", img, rle=rle)
    np.testing.assert_array_equal(read_env_map(tmp_path / "a.hdr", "a.hdr"), img)  # exactly representable
    write_rgbe(tmp_path / "b.hdr", img, rle=rle, exposure=2.0)
    np.testing.assert_array_equal(read_env_map(tmp_path / "b.hdr", "b.hdr"), img / 2.0)


def test_rgbe_reader_agrees_with_mitsuba(tmp_path):
    mi = pytest.importorskip("mitsuba")
    before = mi.variant()
    mi.set_variant("scalar_rgb")
    try:
        _compare_rgbe_with_mitsuba(mi, tmp_path)
    finally:
        if before is not None:
            mi.set_variant(before)


def _compare_rgbe_with_mitsuba(mi, tmp_path):
    rng = np.random.default_rng(1)
    img = (rng.random((16, 32, 3)) * 10.0 ** rng.uniform(-3, 3, (16, 32, 1))).astype(np.float32)
    mi.Bitmap(img).write(str(tmp_path / "m.hdr"))
    ours = read_env_map(tmp_path / "m.hdr", "m.hdr")
    np.testing.assert_allclose(ours, np.asarray(mi.Bitmap(str(tmp_path / "m.hdr"))), rtol=1e-6)
    # RGBE keeps 8 bits of mantissa for the largest channel of a pixel; the others share its exponent.
    assert np.all(np.abs(ours - img) <= 2 ** -7 * img.max(axis=2, keepdims=True))


def test_exr_reader(tmp_path):
    img = sun_and_sky(8)
    write_exr(tmp_path / "s.exr", img)
    np.testing.assert_allclose(read_env_map(tmp_path / "s.exr", "s.exr"), img.astype(np.float32))


@pytest.mark.parametrize("make,needle", [
    (lambda p: write_rgbe(p.with_suffix(".hdr"), np.ones((8, 8, 3))), "twice as wide"),
    (lambda p: p.with_suffix(".hdr").write_bytes(b"not an image"), "not a Radiance HDR"),
    (lambda p: p.with_suffix(".hdr").write_bytes(b"#?RADIANCE\n\n-Y 4 +X 8\n\x02\x02"), "truncated"),
    (lambda p: p.with_suffix(".exr").write_bytes(b"garbage"), "cannot read OpenEXR"),
    (lambda p: write_raw_exr(p.with_suffix(".exr"), np.full((4, 8, 3), np.inf, np.float32)), "non-finite"),
    (lambda p: write_exr(p.with_suffix(".exr"), np.full((4, 8, 3), -1.0)), "negative"),
    (lambda p: p.with_suffix(".png").write_bytes(b""), "unsupported"),
])
def test_bad_maps_are_one_line_errors_naming_the_file(tmp_path, capsys, make, needle):
    base = tmp_path / "envmap"
    make(base)
    path = next(tmp_path.glob("envmap.*"))
    with pytest.raises(SceneError, match=needle):
        read_env_map(path, path.name)
    out = tmp_path / "never"
    assert main(["render", "--scene", "cornell", "--env-map", str(path), "--out", str(out), "--quiet"]) == 2
    err = one_line_error(capsys)
    assert path.name in err and needle in err, err
    assert not out.exists()


def test_negative_scale_and_missing_map(tmp_path, capsys):
    write_rgbe(tmp_path / "ok.hdr", np.ones((4, 8, 3)))
    for argv, needle in ((["--env-map", str(tmp_path / "ok.hdr"), "--env-scale=-1"], "--env-scale"),
                         (["--env-map", str(tmp_path / "missing.hdr")], "not found")):
        assert main(["render", "--scene", "cornell", *argv, "--out", str(tmp_path / "o"), "--quiet"]) == 2
        assert needle in one_line_error(capsys)
    toml = tmp_path / "s.toml"
    toml.write_text('environment_map = { path = "ok.hdr", scale = -2 }\n[materials.m]\nrho_d = 0.5\n'
                    '[[quads]]\ncorners = [[0,0,0],[1,0,0],[1,0,1],[0,0,1]]\nmaterial = "m"\n')
    with pytest.raises(SceneError, match="environment_map.scale: negative value"):
        load_scene(toml)


def test_scene_file_environment_map_and_overrides(tmp_path):
    write_rgbe(tmp_path / "sky.hdr", sun_and_sky(8))
    toml = tmp_path / "s.toml"
    toml.write_text('environment_map = { path = "sky.hdr", scale = 2, rotate = 90 }\n[materials.m]\nrho_d = 0.5\n'
                    '[[quads]]\ncorners = [[0,0,0],[1,0,0],[1,0,1],[0,0,1]]\nmaterial = "m"\n')
    scene = load_scene(toml)
    assert scene.env.kind == "map" and scene.env.scale == 2 and scene.env.rotate_deg == 90
    assert scene.env_select == 1.0 and "light" not in scene.notices
    np.testing.assert_allclose(scene.env.texels, 2 * read_env_map(tmp_path / "sky.hdr", "x"))
    assert load_scene(toml, env_rotate=-30, env_scale=0.5).env.rotate_deg == -30
    assert load_scene(toml, env=(1, 1, 1)).env.kind == "constant"
    toml.write_text('environment = 1\nenvironment_map = "sky.hdr"\n[materials.m]\nrho_d = 0.5\n'
                    '[[quads]]\ncorners = [[0,0,0],[1,0,0],[1,0,1],[0,0,1]]\nmaterial = "m"\n')
    with pytest.raises(SceneError, match="not both"):
        load_scene(toml)


# ---------------------------------------------------------------- convention and sampling
def uv_direction(u, v):
    """Mitsuba 3's envmap direction of map coordinates (v = 0: the top row)."""
    theta, phi = np.pi * v, 2 * np.pi * u
    return np.array([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)])


def test_mitsuba_convention_top_row_up_centre_along_plus_z_and_rotation():
    img = np.zeros((8, 16, 3))
    img[0] = [1, 0, 0]  # top row: up
    img[:, 8] += [0, 1, 0]
    img[:, 4] += [0, 0, 1]
    env = Environment("map", texels=img)
    np.testing.assert_allclose(uv_direction(0.5, 0.5), [0, 0, 1], atol=1e-12)  # centre: +z
    np.testing.assert_allclose(uv_direction(0.25, 0.5), [1, 0, 0], atol=1e-12)  # u = 1/4: +x
    np.testing.assert_allclose(uv_direction(0.0, 0.5), [0, 0, -1], atol=1e-12)  # left edge: -z
    d = np.array([[0, 1.0, 0], uv_direction(8.5 / 16, 0.5), uv_direction(4.5 / 16, 0.45)])
    r = env.radiance_of(d)
    assert r[0, 0] == pytest.approx(1.0) and r[1, 1] == pytest.approx(1.0) and r[2, 2] == pytest.approx(1.0)
    turned = Environment("map", texels=img, rotate_deg=90.0)  # the map's +z now looks along +x
    a = np.radians(90.0)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    np.testing.assert_allclose(rot @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    assert turned.radiance_of((rot @ uv_direction(8.5 / 16, 0.5))[None])[0, 1] == pytest.approx(1.0)


def map_uv_of(directions, rotate_deg):
    """The inverse of the map's direction mapping, written independently of the kernels."""
    a = np.radians(rotate_deg)
    x, y, z = directions.T
    lx, lz = np.cos(a) * x - np.sin(a) * z, np.sin(a) * x + np.cos(a) * z
    u = np.mod(np.arctan2(lx, -lz) / (2 * np.pi), 1.0)
    v = np.arccos(np.clip(y, -1, 1)) / np.pi
    return u, v


@pytest.mark.parametrize("rotate", [0.0, 37.0])
def test_map_sampling_chi_square_on_the_texels_and_the_solid_angle_pdf(rotate):
    """Sampled directions, mapped back to texels, against the distribution's texel probabilities
    (luminance of the 3x3 neighbourhood's brightest texel x sin theta); the solid-angle pdf is
    p(u, v) / (2 pi^2 sin theta) and integrates to 1."""
    from scipy import stats

    h, w = 16, 32
    img = sun_and_sky(h, sun=(3, 5), sun_value=50.0)
    env = Environment("map", texels=img, rotate_deg=rotate)
    rng = np.random.default_rng(7)
    n = 400_000
    dirs, pdf = env.sample_map(rng.random(n), rng.random(n))
    assert np.all(pdf > 0)
    u, v = map_uv_of(dirs, rotate)
    i, j = np.minimum((u * w).astype(int), w - 1), np.minimum((v * h).astype(int), h - 1)
    counts = np.bincount(j * w + i, minlength=h * w).astype(float)
    lum = img @ np.array([0.2126, 0.7152, 0.0722])
    pad = np.pad(lum, ((1, 1), (0, 0)), mode="edge")
    pad = np.concatenate([pad[:, -1:], pad, pad[:, :1]], axis=1)
    dilated = np.max([pad[a:a + h, b:b + w] for a in range(3) for b in range(3)], axis=0)
    weights = dilated * np.sin((np.arange(h) + 0.5) / h * np.pi)[:, None]
    p = (weights / weights.sum()).ravel()
    expected = n * p
    keep = expected >= 5
    observed = np.append(counts[keep], counts[~keep].sum())
    exp_all = np.append(expected[keep], expected[~keep].sum())
    chi2 = float(((observed - exp_all) ** 2 / np.maximum(exp_all, 1e-300)).sum())
    p_value = stats.chi2.sf(chi2, len(observed) - 1)
    assert p_value > P_MIN, (chi2, len(observed), p_value)
    # The solid-angle density, written out independently.
    np.testing.assert_allclose(pdf, p[j * w + i] * w * h / (2 * np.pi ** 2 * np.sin(np.pi * v)), rtol=1e-6)
    np.testing.assert_allclose(pdf, env.map_pdf(dirs), rtol=1e-6)
    # Its integral over the sphere, by Monte Carlo with uniform directions: 1.
    d = rng.normal(size=(200_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    est = 4 * np.pi * env.map_pdf(d)
    assert abs(est.mean() - 1.0) <= 4 * est.std() / np.sqrt(est.size)


def test_map_pdf_integrates_to_one_and_covers_the_bilinear_radiance():
    env = Environment("map", texels=sun_and_sky(16, sun=(5, 9)))
    rng = np.random.default_rng(3)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    lum = env.radiance_of(d) @ np.array([0.2126, 0.7152, 0.0722])
    assert np.all(env.map_pdf(d)[lum > 0] > 0)  # wherever the map gives light, NEE can find it
    # A chi-square test in solid angle (the shared helper) on a smooth map, where its quadrature is exact enough.
    smooth = Environment("map", texels=sun_and_sky(32, sun_value=1.0))
    dirs, pdf = smooth.sample_map(rng.random(200_000), rng.random(200_000))
    result = chi2_test(dirs, pdf <= 0, smooth.map_pdf, axis=(0.0, 1.0, 0.0), n_theta=16, n_phi=16)
    assert result.p_value > P_MIN, str(result)
    assert integrate_sphere(smooth.map_pdf, axis=(0.0, 1.0, 0.0), n_theta=64, n_phi=64) == pytest.approx(1.0, abs=2e-3)


# ---------------------------------------------------------------- image-based lighting
DOWN = View("top", np.array([0.0, 3.0, 0.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]), 30.0, 16, 16)


def floor(rho=0.5):
    tris = quad((-50, 0, 50), (100, 0, 0), (0, 0, -100))  # normal +y
    return make_scene(tris, [material(rho_d=(rho,) * 3)], [0, 0], {"top": DOWN})


def sphere(rho=1.0):
    ico = trimesh.creation.icosphere(subdivisions=2)
    tris = np.asarray(ico.vertices)[np.asarray(ico.faces)]
    view = View("v", np.array([0.0, 0.0, 4.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]), 40.0, 12, 12)
    return make_scene(tris, [material(rho_d=(rho,) * 3)], [0] * len(tris), {"v": view})


def mean_and_se(r, name="D"):
    img = r.image(name)
    n = img.shape[0] * img.shape[1]
    return img.mean(axis=(0, 1)), np.sqrt(r.mean_variance(name).sum(axis=(0, 1))) / n


def test_white_map_furnace_albedo_one_sphere():
    """A white map (radiance 1 everywhere) and an albedo-1 Lambert sphere: the image is 1."""
    scene = sphere(1.0)
    scene.set_environment(Environment("map", texels=np.ones((16, 32, 3))))
    r = render(scene, "v", spp=64, components=("D",), seed=2, replicated=True)
    mean, se = mean_and_se(r)
    assert np.all(np.abs(mean - 1.0) <= 4 * se + 1e-12) and np.all(se < 0.01), (mean, se)
    assert r.discarded == 0


def test_a_constant_map_equals_the_constant_environment():
    value = np.array([0.5, 1.0, 2.0])
    m = Environment("map", texels=np.broadcast_to(value, (8, 16, 3)).copy())
    rng = np.random.default_rng(0)
    d = rng.normal(size=(1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(m.radiance_of(d), np.broadcast_to(value, d.shape), rtol=1e-12)
    a, b = floor(0.5), floor(0.5)
    a.set_environment(m)
    b.set_environment(Environment.constant(value))
    ra = render(a, "top", spp=64, components=("D",), seed=5, replicated=True)
    rb = render(b, "top", spp=64, components=("D",), seed=6, replicated=True)
    (ma, sa), (mb, sb) = mean_and_se(ra), mean_and_se(rb)
    assert np.all(np.abs(ma - mb) <= 4 * np.hypot(sa, sb)), (ma, mb)
    np.testing.assert_allclose(mb, 0.5 * value, rtol=1e-9)  # the constant is exact (white furnace)


@pytest.mark.parametrize("texel", [(5, 13), (2, 40)])
def test_one_bright_texel_against_the_analytic_irradiance(texel):
    """A floor lit by a map that is black but for one texel: L = rho / pi * integral of the bilinear
    radiance times cos(theta), which separates: (1 / w) in u, and a tent in v."""
    h, w = 16, 32
    j0, i0 = texel[0] % h, texel[1] % w
    img = np.zeros((h, w, 3))
    img[j0, i0] = [300.0, 200.0, 100.0]
    scene = floor(0.5)
    scene.set_environment(Environment("map", texels=img, rotate_deg=20.0))

    def tent(v):
        return max(0.0, 1.0 - abs(v * h - 0.5 - j0))

    lo, hi = j0 / h - 0.5 / h, (j0 + 1.5) / h
    v_integral = integrate.quad(lambda v: tent(v) * math.sin(math.pi * v) * math.cos(math.pi * v), lo, hi,
                                points=[(j0 + 0.5) / h])[0]
    irradiance = img[j0, i0] * (1.0 / w) * 2.0 * math.pi * math.pi * v_integral
    expected = 0.5 / math.pi * irradiance
    r = render(scene, "top", spp=64, components=("D",), seed=4, replicated=True)
    mean, se = mean_and_se(r)
    assert np.all(np.abs(mean - expected) <= 4 * se), (mean, expected, se)
    assert np.all(se < 0.02 * expected)
    assert r.discarded == 0


@pytest.mark.parametrize("case", ["black", "zero rows", "pole texel"])
def test_degenerate_maps_give_finite_images(case):
    img = np.zeros((8, 16, 3))
    if case == "zero rows":
        img[3] = 2.0
    elif case == "pole texel":
        img[0, 5] = 1e4
        img[-1, :] = 1.0
    scene = sphere(0.8)
    scene.set_environment(Environment("map", texels=img))
    r = render(scene, "v", spp=16, components=("D", "ID"))
    gold = r.image("gold")
    assert np.all(np.isfinite(gold)) and r.discarded == 0
    if case == "black":
        assert scene.env_select == 0.0 and gold.max() == 0.0
    else:
        assert gold.max() > 0


def test_components_under_a_map_dedicated_agree_with_routed():
    """D, ID, IG, IS of the dedicated estimators against the full tracer's routed classes under a
    sun-and-sky map (fixed seeds; 4 measured standard errors of the replicate means)."""
    floor_tris = quad((-3, 0, 3), (6, 0, 0), (0, 0, -6))
    ico = trimesh.creation.icosphere(subdivisions=2)
    ball = np.asarray(ico.vertices)[np.asarray(ico.faces)] * 0.6 + np.array([-0.7, 0.6, 0.0])
    mirror = quad((0.4, 0.0, -0.8), (0, 1.2, 0), (0, 0, 1.6))  # a mirror beside the ball (reflects on both sides)
    tris = list(floor_tris) + list(ball) + list(mirror)
    mats = [material(rho_d=(0.6, 0.5, 0.4)), material(rho_d=(0.3,) * 3, rho_g=(0.4,) * 3, glossy=1, alpha=0.2),
            material(rho_s=(0.9,) * 3, specular=1)]
    tri_mat = [0] * len(floor_tris) + [1] * len(ball) + [2] * len(mirror)
    view = View("v", np.array([-2.5, 2.0, 2.5]), np.array([0.0, 0.4, 0.0]), np.array([0.0, 1.0, 0.0]), 50.0, 20, 20)
    scene = make_scene(tris, mats, tri_mat, {"v": view})
    scene.set_environment(Environment("map", texels=sun_and_sky(16, sun=(4, 20), sun_value=200.0), rotate_deg=10))
    integ = Integrator(scene)
    rows = []
    for seed in range(12):
        r = render(scene, "v", spp=8, seed=seed, integrator=integ, routed=True)
        rows.append({c: (r.image(c).mean(axis=(0, 1)), r.routed(c).mean(axis=(0, 1))) for c in r.components})
    assert {"D", "ID", "IG", "IS"} <= set(r.components)
    for c in ("D", "ID", "IG", "IS"):
        diff = np.array([row[c][0] - row[c][1] for row in rows])
        se = diff.std(axis=0, ddof=1) / np.sqrt(len(rows))
        assert np.all(np.abs(diff.mean(axis=0)) <= 4 * se + 1e-12), (c, diff.mean(axis=0), se)
        vals = np.array([row[c][1] for row in rows])
        assert np.all(vals.mean(axis=0) > 5 * vals.std(axis=0, ddof=1) / np.sqrt(len(rows))), c


def test_render_with_env_map_flag_writes_the_environment_in_the_summary(tmp_path):
    write_rgbe(tmp_path / "sky.hdr", sun_and_sky(8))
    obj = tmp_path / "tri.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 0 -1\nf 1 2 3\n")
    out = tmp_path / "o"
    assert main(["render", "--scene", str(obj), "--env-map", str(tmp_path / "sky.hdr"), "--env-rotate", "-45",
                 "--env-scale", "2", "--spp", "2", "--res", "16x8", "--out", str(out), "--quiet"]) == 0
    env = json.loads((out / "summary.json").read_text())["environment"]
    assert env["kind"] == "map" and env["rotate_deg"] == -45 and env["scale"] == 2 and env["size"] == [16, 8]
