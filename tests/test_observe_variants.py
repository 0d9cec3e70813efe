"""Material variants of a scene (app.observe.variants): deterministic, physical, and spread over
the metric's indicators."""
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import tracer
from app.errors import UsageError
from app.observe.variants import ENERGY_BOUND, Variant, editable_materials, lobe_sum, variant_scene, variants
from metric.indicators import gbuffer_indicators
from tracer import lobes as L
from tracer.render import render, render_gbuffer

ROOT = Path(__file__).resolve().parents[1]
SCENES = ("office", "kitchen", "cornell-glossy", "cornell")


@pytest.fixture(scope="module")
def shipped():
    """Each shipped scene loaded once; tests must not change them (test_parent_unmutated checks)."""
    return {name: tracer.load_scene(name) for name in SCENES}


def table_bytes(scene) -> bytes:
    return np.ascontiguousarray(scene.materials, dtype=np.float64).tobytes()


def test_same_arguments_give_identical_tables(shipped):
    office = shipped["office"]
    for index in range(1, 8):
        a, va = variant_scene(office, index, seed=0)
        b, vb = variant_scene(office, index, seed=0)
        assert table_bytes(a) == table_bytes(b)
        assert va == vb


def test_variant_does_not_depend_on_what_was_drawn_before(shipped):
    office = shipped["office"]
    alone, v_alone = variant_scene(office, 3, seed=0)
    drawn = variants(office, 6, seed=0)
    assert [v.index for _, v in drawn] == list(range(6))
    assert table_bytes(drawn[3][0]) == table_bytes(alone)
    assert drawn[3][1] == v_alone


def test_another_seed_gives_other_tables(shipped):
    office = shipped["office"]
    for index in range(1, 8):
        assert table_bytes(variant_scene(office, index, 0)[0]) != table_bytes(variant_scene(office, index, 1)[0])
    # The scene name is part of the seed: two scenes do not get the same draws.
    a = variant_scene(shipped["cornell"], 2, 0)[1].params
    b = variant_scene(shipped["cornell-glossy"], 2, 0)[1].params
    assert a["glossy_share"] != b["glossy_share"]


def test_same_table_in_another_process(shipped):
    """No per-process state (Python's salted hash(), global RNGs) leaks into a variant."""
    code = ("import hashlib, tracer\n"
            "from app.observe.variants import variant_scene\n"
            "s = tracer.load_scene('cornell-glossy')\n"
            "print(hashlib.sha256(variant_scene(s, 5, seed=7)[0].materials.tobytes()).hexdigest())\n")
    env = dict(os.environ, PYTHONHASHSEED="12345")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         check=True, timeout=60).stdout.strip()
    here = hashlib.sha256(variant_scene(shipped["cornell-glossy"], 5, seed=7)[0].materials.tobytes()).hexdigest()
    assert out == here


def test_index_zero_is_the_shipped_table(shipped):
    for name, scene in shipped.items():
        s0, v0 = variant_scene(scene, 0, seed=3)
        assert v0 == Variant(0, "shipped materials", {})
        assert table_bytes(s0) == table_bytes(scene)
        assert variants(scene, 1)[0][1].index == 0


def test_every_variant_is_physical(shipped):
    """Per material and channel rho_d + rho_g + rho_s (textures as 1) <= 1, and <= ENERGY_BOUND on
    every row a variant changed; parameters finite, non-negative, glossy widths positive."""
    for name, scene in shipped.items():
        for seed in (0, 1, 2):
            for vs, var in variants(scene, 8, seed=seed):
                m = vs.materials
                assert m.shape == scene.materials.shape and m.dtype == np.float64
                assert np.all(np.isfinite(m)) and np.all(m[:, L.RHO_D:L.EMIT + 3] >= 0)
                total = lobe_sum(m)
                assert np.all(total <= 1.0 + 1e-12), (name, var.index)
                changed = np.any(m != scene.materials, axis=1)
                assert np.all(total[changed] <= ENERGY_BOUND + 1e-12), (name, seed, var.index)
                glossy = m[:, L.GLOSSY_MODEL] > 0
                ward_ggx = glossy & (m[:, L.GLOSSY_MODEL] != L.PHONG)
                assert np.all(m[ward_ggx, L.ALPHA_X] > 0) and np.all(m[ward_ggx, L.ALPHA_Y] > 0)
                assert np.all(m[glossy & ~ward_ggx, L.PHONG_N] >= 1)
                vs._check_materials(f"{name} variant {var.index}")  # what finalize() checks


def test_lights_geometry_and_parent_untouched():
    scene = tracer.load_scene("kitchen")  # its own copy: this test looks for writes to the parent
    before = scene.materials.copy()
    names = list(scene.material_names)
    keep = ~editable_materials(scene.materials)  # emissive and dielectric rows
    assert keep.sum() >= 4  # sun, pendant, spot light, oven glass
    for vs, var in variants(scene, 8, seed=0)[1:]:
        assert vs is not scene
        assert np.array_equal(vs.materials[keep], before[keep])
        assert np.array_equal(vs.materials[:, L.EMIT:L.EMIT + 3], before[:, L.EMIT:L.EMIT + 3])
        assert np.array_equal(vs.materials[:, L.TEX_D], before[:, L.TEX_D])
        assert np.any(vs.materials != before), var.description
        assert vs.material_names == names and vs.name == scene.name
        for field in ("tri_vertices", "tri_normals", "tri_uvs", "tri_material", "tri_geo_normal", "tri_area",
                      "emitter_tri", "emitter_cdf", "emitter_tri_power"):
            assert np.array_equal(getattr(vs, field), getattr(scene, field)), field
        assert vs.emitter_power == scene.emitter_power and vs.env_select == scene.env_select
        assert vs.env is scene.env and vs.textures is scene.textures
        assert vs.views == scene.views and vs.views is not scene.views
        assert vs.bvh is scene.bvh  # the parent's BVH is reused, not rebuilt
    assert np.array_equal(scene.materials, before) and scene.material_names == names


def test_descriptions_and_params():
    scene = tracer.load_scene("cornell-glossy")
    seen = set()
    for vs, var in variants(scene, 8, seed=0)[1:]:
        assert var.description and "\n" not in var.description
        assert json.loads(json.dumps(var.params)) == var.params
        seen.add(var.params["emphasis"])
        for mirror in var.params["changed"]["mirrors"]:
            i = vs.material_names.index(mirror)
            assert vs.materials[i, L.SPECULAR_MODEL] == L.MIRROR and vs.materials[i, L.RHO_S] > 0
    assert seen == {"high gloss", "low gloss", "specular", "diffuse"}


def _high_gloss(row) -> bool:
    if row[L.GLOSSY_MODEL] == L.PHONG:
        return row[L.PHONG_N] >= L.HIGH_GLOSS_MIN_PHONG_N
    return np.sqrt(row[L.ALPHA_X] * row[L.ALPHA_Y]) <= L.HIGH_GLOSS_MAX_ALPHA


def test_gloss_level_moves_every_glossy_lobe_across_the_split(shipped):
    found = set()
    for name, scene in shipped.items():
        for vs, var in variants(scene, 8, seed=0):
            level = var.params.get("gloss")
            if level not in ("high", "low"):
                continue
            rows = [r for r in vs.materials if r[L.GLOSSY_MODEL] > 0 and np.any(r[L.RHO_G:L.RHO_G + 3] > 0)]
            assert rows
            assert all(_high_gloss(r) == (level == "high") for r in rows), (name, var.description)
            found.add(level)
    assert found == {"high", "low"}


def test_variants_spread_the_indicators(shipped):
    """Over 8 variants of the office views (32x32 G-buffers, no tracing) every indicator moves a lot."""
    office = shipped["office"]
    xs, view1 = [], []
    for vs, var in variants(office, 8, seed=0):
        for view in vs.views:
            x = gbuffer_indicators(render_gbuffer(vs, view, resolution=(32, 32))).as_array()
            xs.append(x)
            if view == "1":
                view1.append(x)
    xs, view1 = np.array(xs), np.array(view1)
    spread = xs.max(0) - xs.min(0)
    assert spread[0] > 0.5, spread  # x_d
    assert np.all(spread[1:] > 0.3), spread  # x_hg, x_lg, x_s
    spread1 = view1.max(0) - view1.min(0)
    assert spread1[1] > 0.3 and spread1[2] > 0.3 and spread1[3] > 0.05, spread1
    assert np.all(xs[:, 0] > 0.1)  # never all specular: the diffuse lobe stays visible


def test_a_variant_with_mirrors_and_gloss_renders_finite(shipped):
    scene = shipped["cornell-glossy"]
    vs, var = variant_scene(scene, 7, seed=0)
    assert var.params["changed"]["mirrors"] and var.params["changed"]["to_glossy"], var.description
    result = render(vs, "main", spp=2, components=("D", "ID", "IG", "IS", "H"), resolution=(24, 24))
    for c in ("D", "ID", "IG", "IS", "H"):
        assert np.all(np.isfinite(result.image(c))), c
    assert result.image("D").mean() > 0
    assert result.image("IS").mean() > 0 and result.image("IG").mean() > 0


@pytest.mark.parametrize("call", [lambda s: variants(s, 0), lambda s: variant_scene(s, -1),
                                  lambda s: variant_scene(s, 1, seed=-2), lambda s: variant_scene(s, 1.5)])
def test_bad_arguments_are_usage_errors(shipped, call):
    with pytest.raises(UsageError, match="variants: "):
        call(shipped["cornell"])
