"""``render(estimators="shared")``: one camera path per sample serving every component.

Shared and separate sampling must agree within the measured standard errors, per component
and per image region, also when per-component spp become survival probabilities.  In shared
mode the components of one pixel come from the same paths and are correlated; the
decomposition tests (tests/test_decomposition.py) compare independent estimators and
therefore use ``separate``, which stays render()'s default.
"""
import numpy as np
import pytest
from scipy.stats import norm

from tracer import load_scene
from tracer.estimators import scene_components
from tracer.render import render, shared_plan, spp_per_component

COMPONENTS = ("D", "ID", "IG", "IS", "H", "gold")
RES = (24, 24)
REPLICATES = 16
REGION = 8  # 3 x 3 regions of 8 x 8 pixels


@pytest.fixture(scope="module")
def scene():
    return load_scene("cornell-glossy")


def _stats(scene, mode, spp, seed0):
    """Per replicate: image mean and region means of each component -> (R, C, 1 + 9)."""
    out = []
    for k in range(REPLICATES):
        r = render(scene, "main", spp=spp, seed=seed0 + k, resolution=RES, estimators=mode)
        row = []
        for c in COMPONENTS:
            lum = r.image(c).mean(axis=2)
            regions = lum.reshape(RES[1] // REGION, REGION, RES[0] // REGION, REGION).mean(axis=(1, 3)).ravel()
            row.append(np.concatenate([[lum.mean()], regions]))
        out.append(row)
    return np.array(out)


def _z(a, b):
    se = np.sqrt(a.var(axis=0, ddof=1) / len(a) + b.var(axis=0, ddof=1) / len(b))
    diff = a.mean(axis=0) - b.mean(axis=0)
    # Regions where both are exactly zero in every replicate (no such light there) agree exactly.
    return np.where(se > 0, diff / np.where(se > 0, se, 1.0), np.where(diff == 0, 0.0, np.inf))


def test_shared_agrees_with_separate_and_survival_is_unbiased(scene):
    separate = _stats(scene, "separate", 16, 1000)
    shared = _stats(scene, "shared", 16, 2000)
    uneven = _stats(scene, "shared", {"D": 8, "ID": 16, "IG": 4, "IS": 16, "H": 6}, 3000)
    z = np.concatenate([_z(shared, separate).ravel(), _z(uneven, separate).ravel()])
    # Two-sided bound with a family-wise false-alarm rate of 1e-3 over every z (Bonferroni);
    # replicate spreads from 16 renders make each z roughly t with 30 degrees of freedom, so the
    # normal quantile is a little strict: it is used as is, not widened.
    bound = norm.isf(1e-3 / (2 * z.size))
    assert np.all(np.isfinite(z)), "a component is non-zero in one mode and exactly zero in the other"
    assert np.max(np.abs(z)) < bound, (np.max(np.abs(z)), bound)
    # The test has power: a 15 % change of ID (about 6.5 of its standard errors here) is seen,
    # and so is a survival weight left out (IG survives with q = 1/4 in the uneven run).
    biased = shared.copy()
    biased[:, COMPONENTS.index("ID")] *= 1.15
    assert np.max(np.abs(_z(biased, separate))) > bound
    unweighted = uneven.copy()
    unweighted[:, COMPONENTS.index("IG")] *= 0.25
    assert np.max(np.abs(_z(unweighted, separate))) > bound


# Scenes from the wild have H and lack one of ID/IG/IS (a glTF with a metallic-roughness lobe and
# no mirror, Lambert plus glass): cornell-glossy with one lobe type taken out.
ABSENT = {
    "IS": {'specular = { model = "mirror", rho = [0.9, 0.9, 0.9] }': "rho_d = [0.5, 0.5, 0.5]"},
    "IG": {'specular = { model = "mirror", rho = [0.9, 0.9, 0.9] }': "rho_d = [0.5, 0.5, 0.5]",
           'rho_d = [0.354324, 0.279544, 0.266569]\nglossy = { model = "phong", rho = [0.5, 0.5, 0.5], n = 50 }':
           'specular = { model = "dielectric", rho = [1, 1, 1], ior = 1.5 }'},
}


@pytest.mark.parametrize("absent", sorted(ABSENT))
def test_shared_agrees_with_separate_when_a_component_is_absent(tmp_path, absent):
    from tracer.scene_file import ASSETS

    text = (ASSETS / "scenes" / "cornell-glossy.toml").read_text()
    for old, new in ABSENT[absent].items():
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / f"no-{absent}.toml"
    path.write_text(text)
    scene = load_scene(path)
    have = scene_components(scene.lobes_present())
    assert "H" in have and absent not in have
    separate = _stats(scene, "separate", 16, 1000)
    shared = _stats(scene, "shared", 16, 2000)
    uneven = _stats(scene, "shared", {"D": 8, "ID": 16, "IG": 4, "IS": 16, "H": 6}, 3000)
    z = np.concatenate([_z(shared, separate).ravel(), _z(uneven, separate).ravel()])
    bound = norm.isf(1e-3 / (2 * z.size))  # as in the test above
    assert np.all(np.isfinite(z))
    assert np.max(np.abs(z)) < bound, (np.max(np.abs(z)), bound)
    # Power: H off by a factor is seen: 15 % without the mirror; half of it in the glass scene,
    # whose H is mostly caustics through the glass, as noisy as H gets.
    biased = shared.copy()
    biased[:, COMPONENTS.index("H")] *= {"IS": 1.15, "IG": 0.5}[absent]
    assert np.max(np.abs(_z(biased, separate))) > bound


def test_shared_is_one_path_per_sample_for_every_component(scene):
    r = render(scene, "main", spp=4, seed=5, resolution=(16, 16), estimators="shared")
    assert list(r.films) == ["full"] and r.spp == {"full": 4}
    assert r.stats["full"].paths == 16 * 16 * 4
    for c in ("D", "ID", "IG", "IS", "H"):
        np.testing.assert_array_equal(r.image(c), r.films["full"].mean(c))
    # With every survival 1, shared sampling is exactly the full tracer: gold = its routed total.
    np.testing.assert_allclose(r.image("gold"), sum(r.films["full"].mean(c) for c in r.films["full"].names))


def test_shared_renders_its_gbuffer_only_when_read(scene, monkeypatch):
    """Shared sampling traces without the G-buffer, so it is made on first read (and once),
    the same as the separate mode's."""
    import importlib

    R = importlib.import_module("tracer.render")  # the module (tracer.render is the function)

    calls = []
    real = R.render_gbuffer_with
    monkeypatch.setattr(R, "render_gbuffer_with", lambda *a: calls.append(1) or real(*a))
    r = render(scene, "main", spp=1, seed=5, resolution=(16, 16), estimators="shared")
    assert calls == []
    gb = r.gbuffer
    assert calls == [1] and r.gbuffer is gb and calls == [1]
    sep = render(scene, "main", spp=1, seed=5, resolution=(16, 16), components=("D",))
    assert len(calls) == 2  # separate mode needs it to choose the dedicated pixels
    for name in ("depth", "material_id", "rho_d"):
        np.testing.assert_array_equal(getattr(gb, name), getattr(sep.gbuffer, name))


def test_shared_plan_survival():
    have = ("D", "ID", "IG", "IS", "H")
    n, keep, records = shared_plan(have, have, spp_per_component({"D": 4, "ID": 8, "IG": 2, "IS": 8, "H": 2}),
                                   first_lobe=False)
    assert n == 8 and records == have
    np.testing.assert_allclose(keep, [0.5, 1.0, 0.25, 1.0, 0.25])
    # A class left out still carries H's paths while H is recorded (pure classification) ...
    n, keep, records = shared_plan(("D", "H"), have, spp_per_component(8), first_lobe=False)
    assert records == ("D", "H") and n == 8
    np.testing.assert_allclose(keep, [1.0, 1.0, 1.0, 1.0, 1.0])
    # ... and is cut at its first vertex otherwise.
    n, keep, records = shared_plan(("D", "IG"), have, spp_per_component({"D": 2, "IG": 8}), first_lobe=False)
    np.testing.assert_allclose(keep, [0.25, 0.0, 1.0, 0.0, 0.0])
    first = scene_components(7, "first-lobe")
    n, keep, records = shared_plan(first, first, spp_per_component(4), first_lobe=True)
    assert "H" not in records and n == 4


def test_render_default_is_separate_for_independent_estimators(scene):
    r = render(scene, "main", spp=1, resolution=(8, 8))
    assert r.estimators == "separate" and {"D", "ID", "full"} <= set(r.films)
    with pytest.raises(ValueError, match="estimators"):
        render(scene, "main", spp=1, resolution=(8, 8), estimators="both")
