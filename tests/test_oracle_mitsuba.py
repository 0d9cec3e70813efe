"""Independent oracle: our gold image against Mitsuba 3 on the same scenes (docs/design.md, section 1).

Both renderers integrate the same thing (see ``oracle_mitsuba`` for the
conventions), so their means may differ by noise only.  The statistic, per
colour channel: the image mean and the means of 8x8-pixel regions.  Standard
errors come from independent replicates of both renderers (different seeds):
the per-pixel variance across replicates, divided by the replicate count and
summed over the region's pixels (pixels are independent within a render,
which gives the estimate many more degrees of freedom than the spread of a
few region means would).  Pass: every |z| < Z_MAX (4.27: a family-wise
false-alarm rate of 1e-3 over a case's 51 z-scores) and, per channel, the
chi-square of the region z-scores has p > 1e-3.  A power check shows the same
statistic rejects a one-vertex depth error and a mirrored image.

Before that, both cameras are checked against exact geometry: the directly
seen light of the Cornell box, whose expected pixel values are its emission
times the area of the pixel it covers (polygon clipping), which pins down
the field-of-view axis, the image orientation and the box pixel filter.

Skipped, with the reason, only when mitsuba is not importable (it is in the test extra).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2, norm

from tracer import load_scene
from tracer import lobes as L
from tracer.camera import camera_basis
from tracer.render import render

try:
    from oracle_mitsuba import import_mitsuba, render_mitsuba

    MITSUBA = import_mitsuba()
except ImportError as exc:  # the one optional dependency of the test suite
    pytest.skip(f"mitsuba not importable ({exc}); install with pip install -e '.[test]'",
                allow_module_level=True)

pytestmark = pytest.mark.slow

RESOLUTION = (32, 32)
BLOCK = 8  # region side in pixels
MAX_BOUNCES = 4
# A case has 3 image z-scores and 3 per region: the bound keeps the chance that any one of
# them exceeds it by noise alone at FAMILY_ALPHA (Bonferroni): 4.27.
FAMILY_ALPHA = 1e-3
Z_PER_CASE = 3 * (1 + (RESOLUTION[0] // BLOCK) * (RESOLUTION[1] // BLOCK))
Z_MAX = float(norm.isf(FAMILY_ALPHA / (2 * Z_PER_CASE)))
CHI2_P_MIN = 1e-3
OUR_REPLICATES = 8
MITSUBA_REPLICATES = 8


def _clip(polygon, axis, value, keep_above):
    """Sutherland-Hodgman: the part of a convex polygon (list of (2,) points) on one side of a line."""
    out = []
    for i, a in enumerate(polygon):
        b = polygon[(i + 1) % len(polygon)]
        a_in = a[axis] >= value if keep_above else a[axis] <= value
        b_in = b[axis] >= value if keep_above else b[axis] <= value
        if a_in:
            out.append(a)
        if a_in != b_in:
            out.append(a + (value - a[axis]) / (b[axis] - a[axis]) * (b - a))
    return out


def _area(polygon):
    if len(polygon) < 3:
        return 0.0
    p = np.array(polygon)
    return 0.5 * abs(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1)))


def pixel_coverage(scene, triangles, width, height):
    """(H, W) area of each pixel covered by the projection of unoccluded triangles (row 0 = top)."""
    cam = camera_basis(scene.view("main").with_resolution(width, height))
    right = cam.right / np.dot(cam.right, cam.right)
    up = cam.up / np.dot(cam.up, cam.up)
    coverage = np.zeros((height, width))
    for tri in triangles:
        d = tri - cam.eye
        depth = d @ cam.forward
        assert np.all(depth > 0)
        sx, sy = (d @ right) / depth, (d @ up) / depth  # film coordinates in [-1, 1], sy = +1 at the top
        corners = [np.array(p) for p in zip((sx + 1) / 2 * width, (1 - sy) / 2 * height)]
        for y in range(height):
            for x in range(width):
                poly = corners
                for axis, value, above in ((0, x, True), (0, x + 1, False), (1, y, True), (1, y + 1, False)):
                    poly = _clip(poly, axis, value, above) if poly else poly
                coverage[y, x] += _area(poly)
    return coverage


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


def glass_variant():
    """The Cornell box with a smooth glass short block (ior 1.5) and a diffuse tall block.

    Built from cornell-glossy: the mirror short block becomes a pure dielectric,
    the tall block keeps only its Lambert base.  Refraction, Fresnel, total
    internal reflection, the 1/eta^2 radiance factor and caustics on the floor
    under the block are all in play.
    """
    base = load_scene("cornell-glossy")
    m = base.materials.copy()
    short = base.material_names.index("short_block")
    m[short, L.RHO_D:L.RHO_D + 3] = 0.0
    m[short, L.SPECULAR_MODEL] = L.DIELECTRIC
    m[short, L.RHO_S:L.RHO_S + 3] = 1.0
    m[short, L.IOR] = 1.5
    tall = base.material_names.index("tall_block")
    m[tall, L.GLOSSY_MODEL] = L.GlossyModel.NONE
    m[tall, L.RHO_G:L.RHO_G + 3] = 0.0
    return dataclasses.replace(base, name="cornell-glass", materials=m, _bvh=None).finalize()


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
    z_image = _z(diff.sum(axis=(0, 1)), var.sum(axis=(0, 1)), mean_b.sum(axis=(0, 1)))
    z_region = _z(regions(diff, block), regions(var, block), regions(mean_b, block))
    return {
        "z_image": z_image,
        "rel_image": diff.sum(axis=(0, 1)) / n_pix / image_b,
        "rel_se_image": np.sqrt(var.sum(axis=(0, 1))) / n_pix / image_b,
        "z_region": z_region,
        "chi2_p": chi2.sf(np.sum(z_region**2, axis=(0, 1)), z_region.shape[0] * z_region.shape[1]),
    }


def _z(diff, var, scale):
    """diff / sqrt(var).  A region without noise in either renderer (a uniform background seen
    directly: its standard error below float32 resolution of its ``scale``) must agree to the
    rounding of a few float32 operations (1e-4 relative; Mitsuba's envmap lookup is float32):
    z = 0 if it does, inf if not."""
    quiet = np.sqrt(np.maximum(var, 0.0)) <= 1e-6 * np.abs(scale)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(~quiet, diff / np.sqrt(np.where(quiet, 1.0, var)),
                        np.where(np.abs(diff) <= 1e-4 * np.abs(scale), 0.0, np.inf))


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
    "cornell": (lambda: load_scene("cornell"), 384, 2048),
    "cornell-mirror-ggx": (glossy_variant, 288, 1536),
    "cornell-glass": (glass_variant, 288, 1536),
}


POSTER_TEXELS = np.array([  # sRGB8 quadrants (top row of the image first); mid grey tests the decoding
    [[230, 60, 40], [40, 200, 60]],
    [[50, 70, 220], [128, 128, 128]],
], np.uint8).repeat(4, axis=0).repeat(4, axis=1)


def write_poster_scene(folder):
    """The Cornell box with an OBJ poster (map_Kd texture) on the back wall; returns (toml, obj, png)."""
    from PIL import Image

    png = folder / "poster.png"
    Image.fromarray(POSTER_TEXELS).save(png)
    (folder / "poster.mtl").write_text("newmtl poster\nKd 1 1 1\nmap_Kd poster.png\n")
    obj = folder / "poster.obj"
    obj.write_text("mtllib poster.mtl\n"
                   "v 500 200 550\nv 60 200 550\nv 60 520 550\nv 500 520 550\n"
                   "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
                   "usemtl poster\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    toml = folder / "cornell-poster.toml"
    base = (Path(__file__).parent.parent / "assets" / "scenes" / "cornell.toml").read_text()
    toml.write_text(base.replace('name = "cornell"', 'name = "cornell-poster"') +
                    '\n[[meshes]]\npath = "poster.obj"\n')
    return toml, obj, png


def poster_shape(obj, png, flip_tex_coords=True, raw=False):
    """The poster for Mitsuba: the same OBJ through Mitsuba's own loader, the PNG as its bitmap
    (``raw=True`` skips the sRGB decoding)."""
    return {"type": "obj", "filename": str(obj), "face_normals": True, "flip_tex_coords": flip_tex_coords,
            "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {
                "type": "bitmap", "filename": str(png), "filter_type": "bilinear", "wrap_mode": "repeat",
                "raw": raw}}}}


@pytest.fixture(scope="module")
def poster(tmp_path_factory):
    toml, obj, png = write_poster_scene(tmp_path_factory.mktemp("poster"))
    scene = load_scene(toml)
    assert "poster/poster" in scene.material_names
    a = ours(scene, POSTER_SPP[0], range(1000, 1000 + OUR_REPLICATES))
    b = render_mitsuba(scene, "main", spp=POSTER_SPP[1], max_bounces=MAX_BOUNCES, resolution=RESOLUTION,
                       seeds=range(MITSUBA_REPLICATES), external={"poster/poster": poster_shape(obj, png)})
    return scene, obj, png, a, b


POSTER_SPP = (288, 1536)


def test_textured_obj_matches_mitsuba(poster):
    """OBJ uv parsing, the texture's orientation, sRGB decoding and bilinear lookup, against
    Mitsuba reading the very same OBJ and PNG with its own loaders."""
    _, _, _, a, b = poster
    stats = compare(a, b)
    print(report("cornell-poster", stats))
    assert agrees(stats), report("cornell-poster", stats)


@pytest.mark.parametrize("slip", ["upside down", "not sRGB-decoded"])
def test_textured_comparison_has_power(poster, slip):
    """A texture upside down (Mitsuba told not to flip OBJ's v) or read as linear must be rejected."""
    scene, obj, png, a, _ = poster
    shape = poster_shape(obj, png, flip_tex_coords=False) if slip == "upside down" \
        else poster_shape(obj, png, raw=True)
    wrong = render_mitsuba(scene, "main", spp=POSTER_SPP[1], max_bounces=MAX_BOUNCES, resolution=RESOLUTION,
                           seeds=range(MITSUBA_REPLICATES), external={"poster/poster": shape})
    stats = compare(a, wrong)
    print(report(f"cornell-poster vs Mitsuba with the texture {slip}", stats))
    assert np.abs(stats["z_region"]).max() > Z_MAX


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


def test_both_cameras_see_the_light_where_geometry_puts_it():
    """Emission seen directly = E x pixel coverage, for our camera and Mitsuba's (no other light).

    With every reflectance zero a sample is E when its jittered ray hits the
    light and 0 otherwise, so the pixel mean / E is a binomial proportion with
    the exact variance c (1 - c) / n: no estimated standard error needed.
    """
    scene = load_scene("cornell")
    light = scene.material_names.index("light")
    emission = scene.materials[light, L.EMIT:L.EMIT + 3]
    coverage = pixel_coverage(scene, scene.tri_vertices[scene.tri_material == light], *RESOLUTION)
    assert 0 < np.count_nonzero(coverage) < coverage.size // 10
    black = scene.materials.copy()
    black[:, L.RHO_D:L.RHO_D + 3] = 0.0  # no reflection: only the emitter seen directly is left
    black_scene = dataclasses.replace(scene, materials=black, _bvh=None).finalize()
    spp, reps = 1024, 2
    a = np.stack([render(black_scene, "main", spp=spp, seed=s, max_bounces=0, resolution=RESOLUTION)
                  .image("gold") for s in range(reps)])
    b = render_mitsuba(scene, "main", spp=spp, max_bounces=-1, resolution=RESOLUTION, seeds=range(reps))
    n = spp * reps
    var = coverage * (1.0 - coverage) / n
    for name, x, exact in (("ours", a, 1e-12), ("mitsuba", b, 1e-4)):  # Mitsuba sums in float32
        hit_fraction = x.mean(axis=0) / emission  # (H, W, 3), the same proportion in every channel
        assert np.allclose(hit_fraction, hit_fraction[..., :1], rtol=exact, atol=exact), name
        hit_fraction = hit_fraction[..., 0]
        constant = var == 0  # pixels wholly inside or outside the light
        assert np.all(np.abs(hit_fraction - coverage)[constant] <= exact), name
        z_pixel = (hit_fraction - coverage)[~constant] / np.sqrt(var[~constant])
        z_sum = (hit_fraction - coverage).sum() / np.sqrt(var.sum())
        print(f"{name}: light coverage sum {hit_fraction.sum():.5f} vs exact {coverage.sum():.5f}, "
              f"z {z_sum:.2f}, max pixel |z| {np.abs(z_pixel).max():.2f} over {z_pixel.size} edge pixels")
        assert abs(z_sum) < Z_MAX and np.all(np.abs(z_pixel) < Z_MAX), name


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


# ---------------------------------------------------------------- image-based lighting
ENV_SPP = (256, 1024)


def env_texels():
    """A 256x128 equirectangular map: a blue-grey sky brighter towards the zenith, a dim ground,
    and a bright sun (a Gaussian a few texels wide) off the centre column, so any flip or
    rotation moves its light.  Smooth at the texel scale: the two renderers place texel centres
    by conventions that may differ by a fraction of a texel (Mitsuba pads a wrap column), which a
    one-texel sun would turn into a difference of percents."""
    h, w = 128, 256
    theta = (np.arange(h) + 0.5) / h * np.pi  # row 0 looks up
    up = np.cos(theta)[:, None, None] * np.ones((1, w, 1))
    sky = np.where(up > 0, 0.3 + 0.9 * up, 0.08) * np.array([0.7, 0.85, 1.0])
    j, i = np.mgrid[0:h, 0:w]
    sun = np.exp(-((j - 30.0) ** 2 + (i - 170.0) ** 2) / (2 * 3.0 ** 2))
    return sky + 40.0 * sun[..., None] * np.array([1.0, 0.92, 0.75])


def env_scene(folder):
    from scene_builders import make_scene, material, quad
    from app.files.imageio import write_exr
    from tracer.environment import Environment
    from tracer.scene import View

    def box_out(lo, hi):
        from scene_builders import box_inward

        return [[t[0], t[2], t[1]] for t in box_inward(lo, hi)]  # reversed winding: facing out

    mats = [material(rho_d=(0.5, 0.5, 0.5)),  # floor
            material(rho_d=(0.25, 0.05, 0.05), rho_g=(0.6, 0.6, 0.6), glossy=L.GGX, alpha=0.2),  # glossy box
            material(rho_d=(0.1, 0.6, 0.15))]  # diffuse box
    tris, tri_mat = [], []
    for i, group in enumerate((quad((-2, 0, -2), (0, 0, 4), (4, 0, 0)),
                               box_out((-1.1, 0.0, -0.5), (-0.1, 1.0, 0.5)),
                               box_out((0.3, 0.0, -0.1), (1.1, 0.8, 0.7)))):
        tris += group
        tri_mat += [i] * len(group)
    view = View("main", np.array([0.3, 2.2, -4.0]), np.array([0.0, 0.4, 0.0]), np.array([0.0, 1.0, 0.0]),
                40.0, *RESOLUTION)
    scene = make_scene(tris, mats, tri_mat, {"main": view}, name="env-oracle")
    path = folder / "sky.exr"
    write_exr(path, env_texels())
    scene.set_environment(Environment.from_map(path))
    return scene, folder / "sky-for-mitsuba.exr"


@pytest.fixture(scope="module")
def env_renders(tmp_path_factory):
    scene, env_file = env_scene(tmp_path_factory.mktemp("env"))
    a = ours(scene, ENV_SPP[0], range(3000, 3000 + OUR_REPLICATES))
    b = render_mitsuba(scene, "main", spp=ENV_SPP[1], max_bounces=MAX_BOUNCES, resolution=RESOLUTION,
                       seeds=range(MITSUBA_REPLICATES), env_file=env_file)
    return scene, a, b


def test_environment_map_matches_mitsuba(env_renders):
    """An equirectangular map with a sharp sun lighting a glossy (GGX) and a diffuse box on a
    floor: importance sampling, MIS, the map's orientation and lookup, against Mitsuba's envmap."""
    _, a, b = env_renders
    assert np.all(np.isfinite(a)) and a.mean() > 0
    stats = compare(a, b)
    assert agrees(stats), report("env-map", stats)


def test_environment_map_comparison_has_power(env_renders, tmp_path):
    """The same statistic rejects Mitsuba's render under the map mirrored left-right (the sun on
    the other side of the scene)."""
    from app.files.imageio import write_exr
    from tracer.environment import Environment

    scene, a, _ = env_renders
    mirrored = tmp_path / "mirrored.exr"
    write_exr(mirrored, env_texels()[:, ::-1])
    flipped = dataclasses.replace(scene, _bvh=None).finalize()
    flipped.set_environment(Environment.from_map(mirrored))
    c = render_mitsuba(flipped, "main", spp=ENV_SPP[1] // 2, max_bounces=MAX_BOUNCES, resolution=RESOLUTION,
                       seeds=range(4), env_file=tmp_path / "mirrored-for-mitsuba.exr")
    assert not agrees(compare(a, c))
