"""The progressive session (app.session): synchronous and threaded loops, commands, errors,
snapshot consistency and the policies."""
import threading
import time

import numpy as np
import pytest

from app.errors import UsageError
from app.session import Session, SessionError, Settings
from tracer import load_scene

RES = (32, 32)


@pytest.fixture(scope="module")
def scene():
    return load_scene("cornell-glossy")


def view_of(scene, res=RES, eye=None):
    v = scene.view("main").with_resolution(*res)
    if eye is not None:
        v = type(v)(v.name, np.array(eye, float), v.look_at, v.up, v.fov_deg, v.width, v.height)
    return v


def check_snapshot(snap):
    assert snap is not None
    for c in snap.components:
        m, v = snap.mean[c], snap.variance[c]
        assert m.shape == (RES[1], RES[0], 3) and m.dtype == np.float32
        assert np.all(np.isfinite(m)) and np.all(np.isfinite(v)) and np.all(v >= 0)
    assert 0.0 <= snap.quality <= 1.0
    assert snap.frame >= 1 and snap.elapsed > 0


@pytest.mark.parametrize("policy", ["perceptual", "balanced", "uniform", "full"])
def test_step_refines_every_policy(scene, policy):
    s = Session(scene, view_of(scene), Settings(policy=policy, fps=50))
    a = s.step(0.1)
    check_snapshot(a)
    b = s.step(0.2)
    check_snapshot(b)
    assert b.frame > a.frame and b.spp["D"] > a.spp["D"]
    assert b.elapsed == pytest.approx(0.3, abs=0.08)


def test_zero_weight_components_get_no_samples(scene):
    # The paper's office set clamps ID to 0 on cornell-glossy: the perceptual policy renders no ID.
    s = Session(scene, view_of(scene), Settings(policy="perceptual", fps=50, importance="paper"))
    snap = s.step(0.4)
    assert snap.weights.weight["ID"] == 0.0 and "importance_clamped:ID" in snap.weights.flags
    assert snap.spp["ID"] == 0.0 and np.all(snap.samples["ID"] == 0)
    assert snap.spp["IG"] > 0 and snap.spp["D"] > 1


def test_first_snapshot_after_a_change_is_a_quick_d_image(scene):
    s = Session(scene, view_of(scene), Settings(policy="balanced", fps=10))
    s.step(0.5)
    s.set_view(view_of(scene, eye=(278.0, 273.0, -700.0)))
    t0 = time.perf_counter()
    snap = s.frame()
    assert time.perf_counter() - t0 < 0.1  # within one frame time (0.1 s)
    assert snap.frame == 1 and snap.spp["D"] > 0
    assert all(snap.spp[c] == 0 for c in snap.components if c != "D")
    assert float(snap.view.eye[2]) == -700.0


def test_old_snapshots_never_change(scene):
    s = Session(scene, view_of(scene), Settings(policy="full", fps=50))
    a = s.step(0.1)
    copy = {c: a.mean[c].copy() for c in a.components}
    s.step(0.2)
    for c in a.components:
        np.testing.assert_array_equal(a.mean[c], copy[c])


def test_constant_quality_stops_when_the_target_is_reached(scene):
    s = Session(scene, view_of(scene, (16, 16)), Settings(policy="balanced", mode="quality", target=0.3))
    snap = s.step(10.0)
    assert snap.converged and snap.quality >= 0.3
    again = s.step(1.0)
    assert again.frame == snap.frame  # idle until something changes
    s.update(target=0.6)
    later = s.step(20.0)
    assert later.frame > snap.frame and later.quality >= 0.6


def test_threaded_session_publishes_pauses_resumes_and_stops(scene):
    before = threading.active_count()
    s = Session(scene, view_of(scene), Settings(policy="balanced", fps=30)).start()
    deadline = time.time() + 10
    while s.snapshot() is None and time.time() < deadline:
        time.sleep(0.01)
    check_snapshot(s.snapshot())
    s.pause()
    time.sleep(0.2)
    f0 = s.snapshot().frame
    time.sleep(0.3)
    assert s.snapshot().frame == f0
    s.resume()
    while s.snapshot().frame == f0 and time.time() < deadline:
        time.sleep(0.01)
    assert s.snapshot().frame > f0
    s.stop()
    assert not s.running and threading.active_count() == before


def test_start_stop_and_view_change_storms_leave_no_thread(scene):
    before = threading.active_count()
    s = Session(scene, view_of(scene), Settings(policy="balanced", fps=60))
    for i in range(15):
        s.start()
        for k in range(5):
            s.set_view(view_of(scene, eye=(278.0, 273.0, -800.0 + 10 * k)))
        if i % 3 == 0:
            s.update(policy=("full", "uniform", "perceptual")[i % 3])
        s.stop()
    s.start()
    time.sleep(0.2)
    s.stop()
    assert threading.active_count() == before
    check_snapshot(s.snapshot())


def test_an_exception_in_the_thread_reaches_the_caller(scene, monkeypatch):
    s = Session(scene, view_of(scene), Settings(policy="full", fps=30))

    def boom(*a, **k):
        raise RuntimeError("kernel exploded")

    monkeypatch.setattr(s.films, "trace_shared", boom)
    s.start()
    deadline = time.time() + 10
    while s.running and time.time() < deadline:
        time.sleep(0.01)
    with pytest.raises(SessionError, match="kernel exploded"):
        s.snapshot()
    with pytest.raises(SessionError):
        s.stop()
    assert not s.running


@pytest.mark.parametrize("bad", [dict(policy="best"), dict(mode="fast"), dict(fps=0), dict(fps=-3),
                                 dict(target=0.0), dict(target=1.5), dict(fps=float("nan"))])
def test_bad_settings_are_one_line_errors(scene, bad):
    with pytest.raises(UsageError):
        Settings(**bad).validate()
    s = Session(scene, view_of(scene, (8, 8)))
    with pytest.raises(UsageError):
        s.update(**bad)


def test_huge_and_tiny_frame_rates_and_a_budget_below_one_sample(scene):
    for fps in (1000.0, 0.5):
        s = Session(scene, view_of(scene, (8, 8)), Settings(policy="balanced", fps=fps))
        snap = s.step(0.05)
        check_snapshot_small(snap)


def check_snapshot_small(snap):
    assert snap is not None and snap.spp["D"] > 0
    for c in snap.components:
        assert np.all(np.isfinite(snap.mean[c]))


def test_uniform_pools_the_full_tracers_classes_without_bias(scene):
    """Separate estimators + the full tracer's routed classes, pooled: the image means agree
    with the plain full tracer's over independent seeds (t statistic, 7 degrees of freedom)."""
    res = (24, 24)
    diffs = {c: [] for c in ("D", "ID", "IG", "IS", "H")}
    for seed in range(8):
        u = Session(scene, view_of(scene, res), Settings(policy="uniform", fps=5), seed=seed).step(0.6)
        f = Session(scene, view_of(scene, res), Settings(policy="full", fps=5), seed=100 + seed).step(0.6)
        for c in diffs:
            diffs[c].append(u.mean[c].astype(float).mean() - f.mean[c].astype(float).mean())
    for c, d in diffs.items():
        d = np.array(d)
        assert abs(d.mean()) <= 5.4 * d.std(ddof=1) / np.sqrt(d.size) + 1e-9, c  # t_7, p ~ 1e-3


def test_threaded_camera_change_shows_the_new_view_within_about_one_frame(scene):
    s = Session(scene, view_of(scene), Settings(policy="balanced", fps=10)).start()
    try:
        deadline = time.time() + 10
        while (s.snapshot() is None or s.snapshot().frame < 3) and time.time() < deadline:
            time.sleep(0.01)
        s.set_view(view_of(scene, eye=(278.0, 273.0, -650.0)))
        t0 = time.perf_counter()
        while float(s.snapshot().view.eye[2]) != -650.0 and time.time() < deadline:
            time.sleep(0.002)
        latency = time.perf_counter() - t0
        assert latency < 0.2, latency  # the frame in progress stops at its next chunk
    finally:
        s.stop()


def test_quick_successive_updates_are_all_kept(scene):
    s = Session(scene, view_of(scene, (8, 8)), Settings(policy="balanced", fps=30))
    s.update(fps=12.0)
    s.update(target=0.5)
    snap = s.frame()
    assert snap.settings.fps == 12.0 and snap.settings.target == 0.5


@pytest.mark.parametrize("policy", ["perceptual", "balanced", "uniform", "full"])
def test_a_black_scene_and_a_view_of_nothing_run_without_nan(policy):
    from scene_builders import furnace_box, make_scene, material, quad
    from tracer.scene import View

    black = furnace_box(0.5, 0.0, res=8)  # no emitter anywhere
    mats = [material(rho_d=(0.5,) * 3), material(emit=(1.0,) * 3)]
    away = View("away", np.zeros(3), np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]), 45.0, 8, 8)
    nothing = make_scene(quad((0, 0, 5), (1, 0, 0), (0, 1, 0)) + quad((0, 0, 6), (0, 1, 0), (1, 0, 0)),
                         mats, [0, 0, 1, 1], {"away": away})
    for scene, view in ((black, black.view("main")), (nothing, away)):
        s = Session(scene, view, Settings(policy=policy, fps=50))
        snap = s.step(0.1)
        for c in snap.components:
            np.testing.assert_array_equal(snap.mean[c], 0.0)
        assert np.isfinite(snap.quality) and np.isfinite(snap.predicted_quality)
        s.update(mode="quality", target=0.5)
        assert np.isfinite(s.step(0.1).quality)


def test_auto_importance_falls_back_to_pooled_where_the_paper_set_extrapolates(scene):
    # The default model: on cornell-glossy the office set extrapolates (ID clamped), so the
    # frame's weights come from the pooled set, which gives every present component weight.
    s = Session(scene, view_of(scene), Settings(policy="perceptual", fps=50))
    assert s.settings.importance == "auto"
    snap = s.step(0.4)
    assert snap.weights.params == "pooled"
    assert snap.weights.weight["ID"] > 0 and snap.spp["ID"] > 0


def test_a_rate_measured_far_too_low_recovers_within_a_few_frames(scene):
    # A call that compiles a kernel (a first run, a cold cache) measures the tracing rate
    # far too low; every later frame then traces one small chunk.  Those calls must update
    # the rate, or the session crawls at a fraction of a percent of its speed for good
    # (it did: 2.7 spp/s instead of 75 on cornell-glossy 128x128 in constant-quality mode).
    s = Session(scene, view_of(scene, res=(64, 64)), Settings(policy="perceptual", fps=10))
    s.step(0.5)
    base = s.films._throughput["full"]
    s.films._throughput["full"] = base * 1e-3
    spp0 = s.films.samples["D"]
    s.step(1.0)
    assert s.films._throughput["full"] > 0.2 * base
    assert s.films.samples["D"] - spp0 > 0.2 * base * 0.5 / (64 * 64)  # half the second's worth at least


@pytest.mark.parametrize("policy", ["perceptual", "uniform"])
def test_one_stalled_frame_costs_nothing_for_long(scene, policy):
    # One frame whose tracing stalls (the shared machine, a kernel loaded late) measures the
    # per-sample costs far too high.  Frames then plan fewer paths than a cost is measured
    # on, and components priced out get no samples to be measured on; if either taught
    # nothing, the session crawled for good (it did: a 30 fps viewer session on cornell
    # traced 1 ms per frame, 1/20 of its throughput, for 20 s).
    s = Session(scene, view_of(scene, res=(64, 64)), Settings(policy=policy, fps=10))
    s.step(0.5)
    base = {k: v for k, v in s._controller.costs.measured().items() if v}
    assert base
    films = s.films
    stalled = []

    def stall(trace):
        def traced(*args, **kwargs):
            ft = trace(*args, **kwargs)
            if not stalled:
                stalled.append(ft.paths)
                ft.seconds *= 1e3
            return ft
        return traced

    films.trace_shared = stall(films.trace_shared)
    films.trace_separate = stall(films.trace_separate)
    s.frame()
    costs = s._controller.costs
    assert stalled and max(costs.cost(k) / v for k, v in base.items()) > 30  # the stall was learned
    spp0 = s.films.samples["D"]
    s.step(1.5)
    for k, v in base.items():
        assert costs.cost(k) < 3 * v, (k, costs.cost(k) / v)
    assert s.films.samples["D"] - spp0 > 0.2 * (spp0 / 0.5) * 1.5  # a fifth of the normal rate at least


@pytest.mark.parametrize("policy", ["perceptual", "uniform"])
def test_noise_pixels_are_replicated_with_the_stratified_sampler(scene, policy):
    # The noise measure's pixels alternate between two scrambles (tracer.film), the others not;
    # tests/test_replicated_film.py checks that the estimate from them is unbiased.
    res = (160, 160)  # more pixels than the noise set
    s = Session(scene, view_of(scene, res=res), Settings(policy=policy, fps=20))
    s.step(0.3)
    mask = np.zeros(res[0] * res[1], bool)
    mask[s.films.noise_pixels] = True
    assert 0 < mask.sum() < mask.size
    films = [s.films.full, *s.films.dedicated.values()]
    for film in films:
        np.testing.assert_array_equal(film.replica, mask)
        assert np.all(film.rwsum[0][~mask] == 0.0)
        # slot 0's class has weight 1 and its samples are numbered 0, 1, ...: even ones are replicate 0
        np.testing.assert_array_equal(film.rwsum[0][mask], (film.count[0][mask] + 1) // 2)
    plain = Session(scene, view_of(scene, res=res), Settings(policy=policy, fps=20), sampler="independent")
    plain.step(0.1)
    assert not plain.films.full.replicated


def test_frame_traces_sum_keeping_the_survivors_a_cost_is_measured_on():
    from app.interactive.progressive import FrameTrace

    a = FrameTrace(1000, 0.01, {"D": 2000, "ID": 500}, {"ID": 400, "H": 10}, {"ID": 0.5, "H": 1.0}, 1, {"ID": 3})
    b = FrameTrace(300, 0.004, {"D": 600, "IG": 50}, {"ID": 100, "IG": 20}, {"ID": 1.0, "IG": 0.25}, 0, {})
    s = a.plus(b)
    assert (s.paths, s.seconds, s.discarded) == (1300, pytest.approx(0.014), 1)
    assert s.rays == {"D": 2600, "ID": 500, "IG": 50} and s.hybrid_from == {"ID": 3}
    assert s.arrivals == {"ID": 500, "H": 10, "IG": 20}
    for c in ("ID", "H", "IG"):  # arrivals x keep: the sum of both frames' survivors
        want = a.arrivals.get(c, 0) * a.keep.get(c, 0.0) + b.arrivals.get(c, 0) * b.keep.get(c, 0.0)
        assert s.arrivals[c] * s.keep[c] == pytest.approx(want)


def test_the_pixel_walk_is_the_sorted_window_of_the_order(scene):
    """Each trace call takes the next steps of the walk over the pixel order, sorted by pixel
    (``ViewFilms._walk``): the same pixels and samples, in the same order, as a stable argsort
    of the window gives, for windows inside one pass, across a pass boundary and longer
    than a pass (pixels repeated)."""
    films = Session(scene, view_of(scene)).films
    n = films.n_pix
    for start, m in [(0, 1), (0, n), (5, 17), (n - 3, 7), (n - 1, n), (3 * n + 11, n - 11), (2 * n - 5, 3 * n + 2),
                     (n // 2, n // 2), (7 * n, 1)]:
        i = np.arange(start, start + m, dtype=np.int64)
        pix, smp = films.order[i % n], i // n
        by = np.argsort(pix, kind="stable")
        got_pix, got_smp = films._walk(start, m)
        np.testing.assert_array_equal(got_pix, pix[by])
        np.testing.assert_array_equal(got_smp, smp[by])
        assert got_pix.dtype == np.int64 and got_smp.dtype == np.int64
