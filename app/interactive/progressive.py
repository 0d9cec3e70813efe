"""Progressive films of one view: the tracer-side state a session refines (no threads here).

Two ways to spend samples:

* ``shared`` (every policy but uniform): one camera path per sample.  Every path gives a
  D sample (next-event estimation and the BSDF-sampled ray at the visible point), and at
  the first vertex of its class (the first indirect vertex for ID/IG/IS, the first vertex
  after the lobes mixed for H) it survives with the allocation's probability q_j,
  weighted 1/q_j (``Integrator.trace(class_keep=...)``).  Each path is one sample of every
  class it records, so a class's film is an ordinary unbiased Monte Carlo estimate.  A
  class with q_j = 0 in a frame is not recorded in that frame (its count does not grow).
* ``separate`` (the uniform policy, ``render()``'s scheme): dedicated D/ID/IG/IS estimators
  with their own camera paths plus the full tracer for H, at equal samples per pixel.
  The full tracer's routed D/ID/IG/IS samples are pooled with the dedicated estimator's
  samples of the same component: both are unbiased per-sample estimates of the same pixel
  value, so the pooled mean (S_a + S_b) / (n_a + n_b) is unbiased, and its variance is
  (n_a v_a + n_b v_b) / (n_a + n_b)^2 with each estimator's own sample variance v.  Nothing
  traced is discarded.

Pixels are visited in a fixed random order (a permutation per view), so a frame that
traces a fraction of a sample per pixel spreads it over the whole image.

Survival probabilities, sample weights and counts per class are dicts keyed by component
name everywhere in app/interactive (the allocation, the films, :class:`FrameTrace`, the cost
model): a view holds only the components its materials have, and a dict says which.  The
tracer takes (5,) arrays in ``tracer.path_classes.COMPONENTS`` order; they are made in one
place, :func:`per_class`, at the call into ``Integrator.trace``, and its class counts are
read back by :func:`by_component`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from tracer import lobes as L
from tracer.camera import camera_basis
from tracer.estimators import LOBE_OF_COMPONENT, Estimator, make_estimator, scene_components
from tracer.film import FLOAT32_MAX, Film, film_moments_at, film_stats
from tracer.gbuffer import render_gbuffer_with
from tracer.integrator import ClassCounts, Integrator
from tracer.path_classes import COMPONENTS
from tracer.rng import check_seed, derived_seed

CHUNK = 1 << 15  # paths per trace call at most
MIN_CHUNK = 2048  # ... and at least (the per-bounce overheads of a call are fixed)
H_FEED_KEEP = 0.1  # survival of a class's paths that only serve H in a frame
NOISE_PIXELS = 16384  # pixels the per-frame noise estimate reads


@dataclass
class FrameTrace:
    """What one frame of tracing did."""

    paths: int = 0  # camera paths (per estimator, summed)
    seconds: float = 0.0
    rays: dict[str, int] = field(default_factory=dict)  # by class; "D" = rays every path needs
    arrivals: dict[str, int] = field(default_factory=dict)  # paths at the first vertex of a class
    keep: dict[str, float] = field(default_factory=dict)  # survival probabilities used
    discarded: int = 0
    hybrid_from: dict[str, int] = field(default_factory=dict)  # paths turning H, by the class before

    @property
    def total_rays(self) -> int:
        return int(sum(self.rays.values()))

    def plus(self, other: "FrameTrace") -> "FrameTrace":
        """Both frames' tracing as one: counts and seconds summed; each class's survival the
        mean of the two weighted by their arrivals, so that arrivals x keep (the survivors a
        cost is measured on) stays the sum of both frames'."""
        def add(a: dict, b: dict) -> dict:
            return {k: a.get(k, 0) + b.get(k, 0) for k in a.keys() | b.keys()}

        keep = {}
        for c in self.keep.keys() | other.keep.keys():
            na, nb = self.arrivals.get(c, 0), other.arrivals.get(c, 0)
            qa, qb = self.keep.get(c, 0.0), other.keep.get(c, 0.0)
            keep[c] = (na * qa + nb * qb) / (na + nb) if na + nb > 0 else qb
        return FrameTrace(self.paths + other.paths, self.seconds + other.seconds, add(self.rays, other.rays),
                          add(self.arrivals, other.arrivals), keep, self.discarded + other.discarded,
                          add(self.hybrid_from, other.hybrid_from))


class ViewFilms:
    """Films, G-buffer and pixel order of one view of one scene."""

    def __init__(self, scene, view, integrator: Integrator, *, seed: int = 0, classification: str = "pure",
                 separate: bool = False):
        self.scene = scene
        self.view = view
        self.integrator = integrator
        self.seed = check_seed(seed)
        self.camera = camera_basis(view)
        self.width, self.height = view.width, view.height
        self.n_pix = view.width * view.height
        self.components = scene_components(scene.lobes_present(), classification)
        self.gbuffer = render_gbuffer_with(scene, self.camera)
        self.order = np.random.default_rng(self.seed + 7919).permutation(self.n_pix).astype(np.int64)
        self._place = np.empty(self.n_pix, np.int64)  # each pixel's place in the order
        self._place[self.order] = np.arange(self.n_pix)
        self.separate = separate
        self._dedicated_sets: dict[str, np.ndarray] = {}
        self._throughput: dict[str, float] = {}  # paths per second per estimator, over whole calls
        # The fixed pixel subset the session measures noise on.  With the stratified sampler
        # its samples alternate between two independent scrambles, so that their variance is
        # estimated without the independent-sample assumption (tracer.film: the sample
        # variance of a Sobol pixel overstates its noise several times over); a replicated
        # pixel is a little noisier than the rest (each replicate is stratified over half its
        # samples), which keeps the measure on the safe side.  The independent sampler's own
        # estimate is exact and needs none.
        # (sorted: the per-frame reads of these pixels then go through the films in order)
        self.noise_pixels = np.sort(self.order[: min(NOISE_PIXELS, self.n_pix)])
        rep = self.noise_pixels if integrator.sampler == "sobol" else None
        # Shared paths change their survival probabilities from frame to frame, so the shared
        # film weights each class's samples by that frame's probability (tracer.film).
        self.full = Film.empty(self.components, self.width, self.height, weighted=not separate,
                               replicated=rep)
        self._arrivals = {c: 1.0 for c in self.components}  # last frame's, for the H weight
        self.cursor = {"full": 0}
        # Samples a camera move carried in (app.interactive.history), blended with ``full``'s
        # fresh ones for display; None: this view's films start empty.
        self.history: Film | None = None
        self.frame_weight: np.ndarray | None = None  # (slots,) set by a carry (history.frame_weight)
        self._shown: Film | None = None  # the blend of history and fresh samples (None: none made yet)
        self._dirty = np.zeros(self.n_pix, np.bool_)  # pixels traced since the blend was made
        self._stale = False  # some pixel is dirty
        self._left = np.zeros(self.n_pix, np.int64)  # per pixel the slots still showing history
        self._spare: Film | None = None  # memory for the blend, from the view before
        self.dedicated: dict[str, Film] = {}
        if separate:
            for c in self.components:
                if c != "H":
                    self.dedicated[c] = Film.empty((c,), self.width, self.height, replicated=rep)
                    self.cursor[c] = 0
        # Samples so far per component, in samples per pixel (D: camera paths; j: expected
        # paths that survived into class j), and tracing seconds attributed to each.
        self.samples = {c: 0.0 for c in self.components}
        self.seconds = {c: 0.0 for c in self.components}
        self.rays = {c: 0 for c in self.components}
        self.discarded = 0

    def fresh_first(self, first: np.ndarray) -> None:
        """Put the pixels where ``first`` ((H*W,) bool) is set at the front of the pixel order,
        each part keeping its random order: the next samples go to them first (the pixels a
        move left without history, ``app.interactive.history.carry``).  Only before tracing."""
        if any(v != 0 for v in self.cursor.values()):
            raise RuntimeError("the pixel order changes only before the first sample")
        first = np.asarray(first, np.bool_).reshape(-1)
        in_order = first[self.order]
        self.order = np.concatenate((self.order[in_order], self.order[~in_order]))
        self._place[self.order] = np.arange(self.n_pix)

    def take_throughput_from(self, previous: "ViewFilms") -> None:
        """Size the first chunks of each estimator by the paths per second ``previous`` (the
        films of the view before this one) measured, if it has as many pixels: a similar view
        traces at a similar rate, and an untimed estimator starts with one small chunk."""
        if previous.n_pix == self.n_pix:
            self._throughput.update(previous._throughput)

    def take_memory_from(self, previous: "ViewFilms") -> None:
        """Reuse the memory of ``previous``'s shared and blended films (the view before, whose
        samples a move has carried already, or dropped) for this view's, before any sample:
        films of 256x256 are tens of MB, and fresh memory costs its first touch (page
        faults) in the first frames after every move.  ``previous`` must not be read after."""
        if self.separate or previous.separate or any(v != 0 for v in self.cursor.values()):
            return

        def fits(f):
            return (f is not None and f is not self.history and f.names == self.full.names
                    and f.sum.shape == self.full.sum.shape and f.weighted and f.replicated == self.full.replicated
                    and (not f.replicated or np.array_equal(f.replica, self.full.replica)))

        if fits(previous.full):
            previous.full.reset()
            self.full, previous.full = previous.full, None
        for spare in (previous._shown, previous._spare, previous.history):
            if self._spare is None and fits(spare):
                self._spare = spare
        previous._shown = previous._spare = previous.history = None

    # ------------------------------------------------------------------ tracing
    def _chunks(self, name: str, n_paths: int, deadline: float | None, interrupt=None):
        """(pixel, sample) chunks continuing estimator ``name``'s walk over the pixel order.

        With a ``deadline`` each chunk takes about half the time left, at the throughput
        measured over earlier whole calls, so a frame ends close to its deadline after a
        few calls; the walk stops at the deadline or once ``interrupt`` (an Event) is set."""
        done = 0
        t_start = time.perf_counter()
        rate = self._throughput.get(name)  # paths per second
        while done < n_paths:
            if interrupt is not None and interrupt.is_set() and done > 0:
                break
            m = min(CHUNK, n_paths - done)
            if deadline is not None:
                left = deadline - time.perf_counter()
                if rate is None:
                    m = min(m, MIN_CHUNK)  # untimed: start small
                else:
                    if done > 0 and left * rate < MIN_CHUNK // 4:
                        break
                    m = min(m, max(MIN_CHUNK // 4, int(0.5 * left * rate)))
            yield self._walk(self.cursor[name], m)
            self.cursor[name] += m
            done += m
            elapsed = time.perf_counter() - t_start
            if elapsed > 0:
                rate = done / elapsed if rate is None else rate
            if deadline is not None and time.perf_counter() >= deadline:
                break
        elapsed = time.perf_counter() - t_start
        # Every call updates the rate, however few paths it traced: a rate measured too low
        # (a call that compiled a kernel, a stall of the machine) makes the next frames
        # trace one small chunk each, and if those did not count the estimate would never
        # recover, leaving the session at a small fraction of its speed until restarted.
        # Small calls read a little slow (fixed costs per call), which the next, larger
        # chunks correct.
        if done > 0 and elapsed > 0:
            measured = done / elapsed
            old = self._throughput.get(name)
            self._throughput[name] = measured if old is None else 0.5 * old + 0.5 * measured

    def _walk(self, start: int, m: int) -> tuple[np.ndarray, np.ndarray]:
        """Steps start .. start + m - 1 of the walk over the pixel order (step i: pixel
        order[i mod n_pix], sample i div n_pix), sorted by pixel: camera rays stay coherent and
        the film is written in order (in a random order the film writes cost more than the
        shading).  Up to n_pix steps never repeat a pixel, so sorting the pixels is enough and
        each one's sample follows from its place in the order, several times faster than a
        stable argsort of the pixels; this runs on the session's thread between kernels."""
        n = self.n_pix
        if m <= n:
            lo = start % n
            if lo + m <= n:
                pix = np.sort(self.order[lo:lo + m])
            else:
                pix = np.sort(np.concatenate((self.order[lo:], self.order[:lo + m - n])))
            return pix, start // n + (self._place[pix] < lo)
        i = np.arange(start, start + m, dtype=np.int64)
        pix, smp = self.order[i % n], i // n
        by = np.argsort(pix, kind="stable")
        return pix[by], smp[by]

    def trace_shared(self, n_paths: int, keep: dict[str, float], deadline: float | None = None,
                     interrupt=None, feed: dict[str, float] | None = None) -> FrameTrace:
        """Trace up to ``n_paths`` shared camera paths with survival probabilities ``keep``
        (ID, IG, IS, H; missing = 0: not rendered this frame), stopping early at ``deadline``
        (perf_counter seconds).  ``feed``: the survival of classes that are not rendered but
        whose paths go on for H (default H_FEED_KEEP)."""
        q, records = self.survival(keep, feed)
        est = Estimator("full", records, L.ALL_LOBES, 5)
        class_keep, class_weight = per_class(q), per_class(self.class_weights(q, records))
        counts = ClassCounts()
        t0 = time.perf_counter()
        paths = discarded = 0
        for pix, smp in self._chunks("full", int(n_paths), deadline, interrupt):
            self._touch(pix)
            st = self.integrator.trace(est, self.camera, pix, smp, self.full, seed=self.seed, class_keep=class_keep,
                                       class_weight=class_weight, class_counts=counts)
            paths += st.paths
            discarded += st.discarded
        secs = time.perf_counter() - t0
        rays = by_component(counts.rays, self.components)
        if "H" in records:
            # A path of a class that is not recorded this frame goes on only to become
            # hybrid: its rays are H's work.
            for c in self.components:
                if c not in records and c != "H":
                    rays["H"] += rays[c]
                    rays[c] = 0
        ft = FrameTrace(paths, secs, rays, by_component(counts.arrivals, self.components),
                        {c: q[c] for c in self.components}, discarded,
                        by_component(counts.hybrid_from, self.components))
        self._account(ft, records)
        for c in ("ID", "IG", "IS"):
            if c in self.components and ft.arrivals.get(c, 0) > 0:
                self._arrivals[c] = float(ft.arrivals[c])
        return ft

    def survival(self, keep: dict[str, float], feed: dict[str, float] | None = None
                 ) -> tuple[dict[str, float], tuple[str, ...]]:
        """The survival probability of every class (``COMPONENTS``) for a frame of shared paths
        rendering ``keep`` (``trace_shared``), and the components that frame records."""
        q = {c: 0.0 for c in COMPONENTS}
        q["D"] = 1.0
        for c, v in keep.items():
            if c not in q:
                raise ValueError(f"survival of an unknown class {c!r} (classes: {', '.join(COMPONENTS)})")
            q[c] = min(1.0, max(0.0, float(v)))
        records = tuple(c for c in self.components if c == "D" or q[c] > 0.0)
        if "H" in records:
            # A class not rendered this frame still feeds H: its paths go on, thinned to
            # H_FEED_KEEP (weighted 1/H_FEED_KEEP), instead of bouncing at full cost for H alone.
            for c in ("ID", "IG", "IS"):
                if q[c] <= 0.0:
                    q[c] = min(1.0, max(H_FEED_KEEP, float((feed or {}).get(c, 0.0))))
        return q, records

    def class_weights(self, q: dict[str, float], records) -> dict[str, float]:
        """Sample weight per class for a frame with survival probabilities ``q``: D 1; ID/IG/IS
        their q; H its q times the mean survival of the first classes it passes through
        (weighted by the last frame's arrivals).  Fixed before the frame's samples are drawn,
        so the weighted means stay unbiased."""
        w = {c: 1.0 for c in COMPONENTS}
        through, total = 0.0, 0.0
        for c in ("ID", "IG", "IS"):
            if c in self.components:
                if c in records:
                    w[c] = q[c]
                a = max(self._arrivals.get(c, 0.0), 1e-9)
                through += a * q[c]  # every class's paths are thinned by its q before turning H
                total += a
        if "H" in self.components:
            w["H"] = max(q["H"] * (through / total if total > 0 else 1.0), 1e-6)
        return w

    def _account(self, ft: FrameTrace, records) -> None:
        total = max(ft.total_rays, 1)
        for c in self.components:
            self.rays[c] += ft.rays.get(c, 0)
            self.seconds[c] += ft.seconds * ft.rays.get(c, 0) / total
        self.samples["D"] += ft.paths / self.n_pix
        for c in records:
            if c != "D":
                self.samples[c] += ft.arrivals.get(c, 0) * ft.keep.get(c, 0.0) / self.n_pix
        self.discarded += ft.discarded

    def dedicated_set(self, component: str) -> np.ndarray:
        """Pixels a dedicated top-up of ``component`` visits (the visible material, at the pixel's
        centre or a neighbour's, has the lobe), in a fixed random order."""
        if component not in self._dedicated_sets:
            from tracer.render import dedicated_pixels

            pix = dedicated_pixels(self.gbuffer, L.material_lobes(self.scene.materials),
                                   LOBE_OF_COMPONENT[component])
            rng = np.random.default_rng(self.seed + 104729 + COMPONENTS.index(component))
            self._dedicated_sets[component] = rng.permutation(pix).astype(np.int64)
            self.cursor[f"ded:{component}"] = 0
        return self._dedicated_sets[component]

    def trace_dedicated(self, component: str, samples: float, deadline: float | None = None,
                        interrupt=None) -> FrameTrace:
        """Top up ``component`` with its dedicated estimator: ``samples`` more samples per pixel of
        the whole image (image-average units, as the allocation counts them), spread over the
        pixels whose visible material has the lobe.  They go into the shared film with weight 1:
        each is an unbiased sample of its own pixel, so pooling them is unbiased, and a pixel
        the set leaves out keeps its shared-path samples (no sub-pixel geometry is lost)."""
        pix_set = self.dedicated_set(component)
        ft = FrameTrace(rays={c: 0 for c in self.components}, arrivals={}, keep={})
        if pix_set.size == 0:
            return ft
        n = max(1, int(round(samples * self.n_pix)))
        est = make_estimator(component, self.components)
        weight = np.ones(len(COMPONENTS))
        key = f"ded:{component}"
        t0 = time.perf_counter()
        done = 0
        chunk = int(min(CHUNK, max(MIN_CHUNK, n // 3)))
        while done < n:
            if interrupt is not None and interrupt.is_set() and done > 0:
                break
            m = min(chunk, n - done)
            i = np.arange(self.cursor[key], self.cursor[key] + m, dtype=np.int64)
            pix, smp = pix_set[i % pix_set.size], i // pix_set.size
            by = np.argsort(pix, kind="stable")
            self._touch(pix)
            st = self.integrator.trace(est, self.camera, pix[by], smp[by], self.full,
                                       seed=derived_seed(self.seed, 1), class_weight=weight)
            self.cursor[key] += m
            done += m
            ft.paths += st.paths
            ft.discarded += st.discarded
            ft.rays[component] += st.rays + st.shadow_rays
            if deadline is not None and time.perf_counter() >= deadline:
                break
        ft.seconds = time.perf_counter() - t0
        self.samples[component] += ft.paths / self.n_pix
        self.seconds[component] += ft.seconds
        self.rays[component] += ft.rays[component]
        self.discarded += ft.discarded
        return ft

    def trace_separate(self, spp: float, deadline: float | None = None, interrupt=None,
                       only: tuple[str, ...] | None = None) -> FrameTrace:
        """The uniform policy: ``spp`` samples per pixel of every estimator (or those in
        ``only``), in turn."""
        n = max(1, int(round(spp * self.n_pix)))
        t0 = time.perf_counter()
        ft = FrameTrace()
        ft.rays = {c: 0 for c in self.components}
        names = [c for c in self.dedicated] + (["full"] if "H" in self.components else [])
        if only is not None:
            names = [c for c in names if c in only]
        for name in names:
            est = make_estimator(name, self.components)
            film = self.full if name == "full" else self.dedicated[name]
            t1 = time.perf_counter()
            traced = 0
            for pix, smp in self._chunks(name, n, deadline, interrupt):
                st = self.integrator.trace(est, self.camera, pix, smp, film, seed=self.seed)
                traced += st.paths
                ft.paths += st.paths
                ft.discarded += st.discarded
                rays = st.rays + st.shadow_rays
                ft.rays["H" if name == "full" else name] += rays
            dt = time.perf_counter() - t1
            key = "H" if name == "full" else name
            self.seconds[key] += dt
            self.rays[key] += ft.rays[key]
            if name == "full":
                for c in self.components:
                    self.samples[c] += traced / self.n_pix  # the full tracer's routed samples count too
            else:
                self.samples[name] += traced / self.n_pix
        ft.seconds = time.perf_counter() - t0
        self.discarded += ft.discarded
        return ft

    # ------------------------------------------------------------------ reading
    def _touch(self, pix: np.ndarray) -> None:
        """``pix`` are about to get samples: the blend must be remade there."""
        if self.history is not None:
            self._dirty[pix] = True
            self._stale = True

    def displayed_film(self) -> Film:
        """The shared film as displayed: the fresh samples, blended with those a move carried in
        (``tracer.reproject.blend_history``).  Until the first trace after the move that is the
        carried film itself; then a copy of it blended again, after each trace, at the pixels
        traced.  Once no pixel shows a carried part any more, the history is dropped and this
        is the fresh film itself."""
        if self.history is None:
            return self.full
        if not self._stale:
            return self.history if self._shown is None else self._shown
        from tracer.reproject import blend_history

        if self._shown is None:
            self._shown = self._spare if self._spare is not None else \
                Film.empty(self.full.names, self.width, self.height, weighted=True, replicated=self.full.replica)
            self._spare = None
            self._shown.copy_from(self.history)
            self._left[:] = np.count_nonzero(self.history.wsum > 0.0, axis=0)
        pix = np.flatnonzero(self._dirty)
        self._dirty[pix] = False
        self._stale = False
        _, left = blend_history(self.history, self.full, out=self._shown, pixels=pix, left=self._left)
        if left == 0:  # every pixel is its own fresh estimate now
            self.history = None
            self._spare, self._shown = self._shown, None
            return self.full
        return self._shown

    def stats(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Per component: (H, W, 3) float32 mean, variance of the mean, and (H, W) sample count."""
        shown = self.displayed_film()
        mean_all, var_all = film_stats(shown)
        mean = {c: mean_all[i] for i, c in enumerate(shown.names)}
        var = {c: var_all[i] for i, c in enumerate(shown.names)}
        # copies: a later view may reuse the film's memory (take_memory_from) under a snapshot
        count = {c: shown.count[i].reshape(self.height, self.width).copy() for i, c in enumerate(shown.names)}
        for c, film in self.dedicated.items():
            m_d, v_d = film_stats(film)
            n_d = film.count[0].reshape(self.height, self.width)[..., None].astype(np.float64)
            n_f = count[c][..., None].astype(np.float64)
            tot = n_d + n_f
            with np.errstate(invalid="ignore", divide="ignore"):
                pooled = np.where(tot > 0, (n_d * m_d[0] + n_f * mean[c]) / tot, 0.0)
                # variance of the mean: (n_a v_a + n_b v_b) / (n_a + n_b)^2 with per-sample v = n * var_mean
                pv = np.where(tot > 0, (n_d * n_d * v_d[0] + n_f * n_f * var[c]) / (tot * tot), 0.0)
            mean[c] = pooled.astype(np.float32)
            var[c] = np.minimum(pv, FLOAT32_MAX).astype(np.float32)  # as film_stats: never inf
            count[c] = (n_d + n_f)[..., 0].astype(np.int64)
        return mean, var, count

    def sample_pixels(self) -> np.ndarray:
        """The fixed subset of pixels for cheap per-frame noise estimates (replicated with the
        stratified sampler)."""
        return self.noise_pixels

    def stats_at(self, pixels: np.ndarray):
        """Mean and variance of the mean per component at the given pixels: (len, 3) float64 each
        (the same estimates as :meth:`stats`, on a subset)."""
        mean, var, q1 = film_moments_at(self.displayed_film(), pixels)
        out_m, out_v = {}, {}
        for i, c in enumerate(self.full.names):
            m, v, w = mean[i], var[i], q1[i][:, None]
            if c in self.dedicated:
                md, vd, wd = film_moments_at(self.dedicated[c], pixels)
                md, vd, wd = md[0], vd[0], wd[0][:, None]
                tot = w + wd
                m = np.divide(w * m + wd * md, tot, out=np.zeros_like(m), where=tot > 0)
                v = np.divide(w * w * v + wd * wd * vd, tot * tot, out=np.zeros_like(m), where=tot > 0)
            out_m[c] = m
            out_v[c] = v
        return out_m, out_v

    def counts_at(self, pixels: np.ndarray) -> dict[str, np.ndarray]:
        """Samples per component at the given pixels (the full film's and a dedicated one's)."""
        out = {}
        shown = self.displayed_film()
        for i, c in enumerate(self.full.names):
            n = shown.count[i, pixels]
            if c in self.dedicated:
                n = n + self.dedicated[c].count[0, pixels]
            out[c] = n
        return out

    def lobe_rates(self) -> dict[str, float]:
        """Share of pixels whose visible material has each component's lobe (a first guess of
        r_j before any path is measured)."""
        lobes = self.gbuffer.lobe_mask(L.material_lobes(self.scene.materials))
        out = {}
        for c in self.components:
            if c in LOBE_OF_COMPONENT:
                out[c] = float(np.mean((lobes & LOBE_OF_COMPONENT[c]) != 0))
        if "H" in self.components:
            out["H"] = 0.1
        return out


def per_class(values: dict[str, float]) -> np.ndarray:
    """(5,) float64 of ``values`` in the tracer's class order (``COMPONENTS``): the survival
    probabilities and sample weights ``Integrator.trace`` takes."""
    return np.array([values[c] for c in COMPONENTS], np.float64)


def by_component(per_class_counts: np.ndarray, components) -> dict[str, int]:
    """One of ``ClassCounts``' (5,) rows as a dict over ``components``."""
    return {c: int(per_class_counts[COMPONENTS.index(c)]) for c in components}


def components_of(scene, classification: str = "pure") -> tuple[str, ...]:
    return scene_components(scene.lobes_present(), classification)


__all__ = ["FrameTrace", "ViewFilms", "by_component", "components_of", "per_class"]
