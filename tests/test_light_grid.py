"""Spatial light selection (``tracer.light_grid``): per-cell light pmfs learned from
a pilot pass.  Any positive pmf with matching MIS densities is unbiased, so renders with and
without the grid must agree within their measured standard errors; where a bright lamp is
hidden (the kitchen's sun) the grid must lower the variance of direct light.
"""
import numpy as np
import pytest

from tracer import light_grid
from tracer.integrator import Integrator
from tracer.shading import grid_cell
from tracer.render import render
from tracer.scene_file import load_scene


@pytest.fixture(scope="module")
def kitchen():
    return load_scene("kitchen")


def test_groups_are_lamps_and_one_lamp_needs_no_grid(kitchen):
    assert not load_scene("cornell").light_grid.on  # one quad light: one group
    grid = kitchen.light_grid
    assert grid.on
    names = [kitchen.material_names[kitchen.tri_material[grid.group_tri[grid.group_start[g]]]]
             for g in range(grid.group_start.size - 1)]
    assert sorted(set(names)) == ["pendant_light", "spot_light", "sun"] and names.count("sun") == 1
    # Every cell's pmf is a distribution with the defensive share of the scene pmf in it.
    assert np.allclose(grid.cell_pmf.sum(axis=1), 1.0) and np.all(grid.cell_cdf[:, -1] == 1.0)
    p_scene = np.diff(np.concatenate([[0.0], kitchen.emitter_cdf]))
    p_group = np.bincount(grid.tri_group[kitchen.emitter_tri], weights=p_scene)
    assert np.all(grid.cell_pmf >= light_grid.DEFENSIVE * p_group[None, :] - 1e-12)
    # Within a group, the triangles keep the scene pmf's proportions.
    for g in range(p_group.size):
        tris = grid.group_tri[grid.group_start[g]:grid.group_start[g + 1]]
        np.testing.assert_allclose(grid.tri_within[tris], p_scene[np.searchsorted(kitchen.emitter_tri, tris)]
                                   / p_group[g])
    # The sun, hidden from most of the room, loses samples over the room's surfaces.
    sun = names.index("sun")
    cells = light_grid._cells(kitchen.tri_vertices.mean(axis=1), grid.params[:3], grid.params[3:6],
                              grid.params[6:9].astype(np.int64))
    q_sun = np.average(grid.cell_pmf[cells, sun], weights=kitchen.tri_area)
    assert q_sun < 0.75 * p_group[sun], (q_sun, p_group[sun])


def test_pilot_is_reproducible(kitchen):
    a, b = light_grid.build(kitchen), light_grid.build(kitchen)
    np.testing.assert_array_equal(a.cell_pmf, b.cell_pmf)


def test_kernel_cell_index_matches_the_builder(kitchen):
    grid = kitchen.light_grid
    rng = np.random.default_rng(4)
    lo, inv, dims = grid.params[:3], grid.params[3:6], grid.params[6:9].astype(np.int64)
    hi = lo + dims / inv
    pts = lo + (hi - lo) * (rng.random((2000, 3)) * 1.4 - 0.2)  # some outside the grid
    want = light_grid._cells(pts, lo, inv, dims)
    got = np.array([grid_cell(grid.params, *p) for p in pts])
    np.testing.assert_array_equal(got, want)
    assert 0 <= grid_cell(grid.params, np.nan, 0.0, 0.0) < grid.cell_pmf.shape[0]


def _image_z(a, b, name):
    ma, mb = a.image(name).mean(), b.image(name).mean()
    se = np.sqrt(a.mean_variance(name).sum() + b.mean_variance(name).sum()) / a.image(name).size
    return (ma - mb) / se


def test_grid_is_unbiased_and_lowers_direct_light_variance(kitchen):
    view = "1"
    res = (48, 36)
    with_grid = Integrator(kitchen)
    without = Integrator(kitchen, spatial_lights=False)
    assert with_grid.light_grid.on and not without.light_grid.on
    a = render(kitchen, view, spp=32, resolution=res, seed=11, estimators="separate", integrator=with_grid,
               replicated=True)
    b = render(kitchen, view, spp=32, resolution=res, seed=12, estimators="separate", integrator=without,
               replicated=True)
    for name in ("D", "ID", "IG", "H", "gold"):
        z = _image_z(a, b, name)
        assert abs(z) < 4.0, (name, z)
    # Direct light: the summed per-pixel variance of the mean, with and without the grid.
    # Its standard error comes from the spread over pixels (pixels are independent).
    va, vb = a.mean_variance("D").ravel(), b.mean_variance("D").ravel()
    ratio = va.sum() / vb.sum()
    se = (va - ratio * vb).std(ddof=1) * np.sqrt(va.size) / vb.sum()
    print(f"kitchen view 1, D: variance with / without the grid = {ratio:.3f} +- {se:.3f}")
    assert ratio + 4 * se < 1.0


def test_sample_discrete_takes_the_first_cdf_entry_above_u():
    """The emitter pick of the shading and the environment map's row and column picks (one
    binary search, ``warp.sample_discrete``) against numpy's searchsorted: the first
    i < n - 1 with cdf[i] > u, else n - 1; ties with u, emitters of zero probability
    (repeated cdf values), u past the end and NaN u included; and within a sub-range."""
    from tracer.warp import sample_discrete

    def _pick_emitter(cdf, u):
        return sample_discrete(cdf, 0, cdf.shape[0], u)

    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 4, 5, 7, 8, 9, 16, 33):
        for _ in range(40):
            w = rng.random(n) * (rng.random(n) < 0.7)  # some zero probabilities
            w[rng.integers(n)] += 0.1
            cdf = np.cumsum(w) / w.sum()
            us = np.concatenate([rng.random(50), cdf, [0.0, 1.0, 1.5, -0.5]])
            for u in us:
                want = min(int(np.searchsorted(cdf[:-1], u, side="right")), n - 1)
                assert _pick_emitter(cdf, u) == want, (n, cdf, u)
        assert _pick_emitter(np.linspace(0.1, 1.0, n), np.nan) == 0
        # A sub-range [lo, hi) of a longer table, as the light grid's groups and the map's rows.
        padded = np.concatenate([np.full(3, 0.5), cdf, np.full(2, 0.9)])
        for u in rng.random(20):
            want = 3 + min(int(np.searchsorted(cdf[:-1], u, side="right")), n - 1)
            assert sample_discrete(padded, 3, 3 + n, u) == want
