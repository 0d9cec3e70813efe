"""The machine observer of ``pic observe``: FLIP against a reference, plus Case V judgement noise.

A human subject of the paper's experiment (section 4.1) saw the nine stimuli of a set
(D plus each subset of ID, IG, IS, equalised in contrast (Appendix A), and gold) and ranked
them by quality.  The machine observer does the same from an image-difference measure:

1. the nine stimuli are built and equalised exactly as ``pic stimuli`` builds them
   (:func:`metric.stimuli.build_stimuli`) and shown at one exposure per set, by
   ``pic stimuli``'s rule (:func:`metric.stimuli.display_exposure`: a gold's 99th-percentile
   luminance -> 0.9), applied to the reference's gold (``exposure="reference"``, the default)
   or to the subject's own gold (``"subject"``, literally as ``pic stimuli`` does; at a few
   samples per pixel that gold's fireflies lower the exposure, and the brightness difference
   then dominates every score, gold's included: docs/observe.md, "The observer and its
   assumptions");
2. each is compared with the *reference*, the gold of an independent high-sample render of the
   same view, shown by the same rule (its own gold's 99th percentile -> 0.9);
3. the score is the mean FLIP error (``flip-evaluator``, NVIDIA's reference code) at ``ppd``
   pixels per degree (67: FLIP's standard viewing condition, a 0.7 m distance from a 0.7 m
   wide 3840-pixel monitor):

   * ``hdr-flip``: HDR-FLIP on the exposed linear images (non-negative, linear sRGB
     primaries), with FLIP's own exposure range (start/stop exposure and number of
     exposures computed from the reference, ACES tone mapper); the range is computed once
     per set and passed to every comparison of that set, and stated in the output;
   * ``ldr-flip``: LDR-FLIP on the 8-bit sRGB display images (IEC 61966-2-1 curve, clipped),
     exactly the pixels ``pic stimuli`` writes to its PNGs.

4. a subject perceives ``q_i = -FLIP_i + sigma * e_i`` (one ``e_i ~ N(0, 1)`` per image and
   subject, drawn from the subject's own seed) and ranks by ``q``: rank 1 = the lowest quality
   = the largest perceived FLIP.  That is Thurstone's Case V with discriminal dispersion
   ``sigma`` (FLIP units), so two images ``delta`` apart in FLIP are ordered the "right" way
   with probability ``Phi(delta / (sigma sqrt 2))`` (on top of the render noise, which
   differs between subjects too because every subject gets an independent render).  Without
   such noise most pairs would be unanimous, and Thurstone scaling clips unanimous pairs to
   one z: the scale would keep the order but lose the magnitudes the calibration fits.

Ties (two stimuli with exactly the same score, e.g. D and D+IG in a scene without gloss,
which are the same image) get the average rank, which ``pic scale`` counts as half a
preference each way.
"""
from __future__ import annotations

import numpy as np

# name -> one-line description (written into observations.json).
OBSERVERS = {
    "hdr-flip": "HDR-FLIP (flip-evaluator) between the exposed linear stimulus and the exposed linear "
                "reference gold; exposure range from the reference (FLIP's default rule), ACES tone mapper",
    "ldr-flip": "LDR-FLIP (flip-evaluator) between the 8-bit sRGB display images of the stimulus and of "
                "the reference gold (the pixels pic stimuli writes)",
}
DEFAULT_OBSERVER = "hdr-flip"
# Whose exposure a subject's stimuli are shown at: "subject" (its own gold's, as pic stimuli
# does) or "reference" (the reference gold's: no exposure noise between subject and reference).
EXPOSURES = ("subject", "reference")
DEFAULT_EXPOSURE = "reference"
DEFAULT_PPD = 67.0  # FLIP's standard: 0.7 m from a 0.7 m wide, 3840 pixel wide display

# Case V judgement noise (FLIP units): small against the spread of a set's nine FLIPs and
# larger than the render noise of one image's FLIP, so that close pairs keep graded
# proportions and clear ones stay nearly unanimous (the measurements: docs/observe.md, "The
# observer and its assumptions").  A fixed value in FLIP units (not a fraction of each set's
# spread) keeps Case V's one dispersion for all sets, so scale values stay comparable between
# views (eqs 13 and 12).
DEFAULT_NOISE = 0.01


def check_observer(name: str) -> str:
    if name not in OBSERVERS:
        raise ValueError(f"unknown observer {name!r} (choose from {', '.join(OBSERVERS)})")
    return name


def display_input(image, exposure: float, observer: str) -> np.ndarray:
    """The float32 (H, W, 3) array FLIP compares for ``image`` shown at ``exposure``."""
    from metric.stimuli import to_srgb8

    check_observer(observer)
    if observer == "ldr-flip":
        return to_srgb8(image, exposure).astype(np.float32) / np.float32(255.0)
    x = np.asarray(image, dtype=np.float64) * float(exposure)
    return np.ascontiguousarray(np.maximum(x, 0.0), dtype=np.float32)


def _flip_evaluator():
    """flip-evaluator, imported after tracer: tracer sets OMP_WAIT_POLICY=PASSIVE on import and
    flip-evaluator's OpenMP runtime reads it when it loads; FLIP's threads spinning beside
    numba's slow every FLIP down many times over (docs/speed.md, section 9)."""
    import tracer  # noqa: F401  (for its environment settings)

    import flip_evaluator

    return flip_evaluator


def flip_parameters(reference_input: np.ndarray, observer: str, ppd: float) -> dict:
    """FLIP's parameters for every comparison against this reference (HDR: the exposure range
    flip-evaluator computes from the reference, made explicit)."""
    flip_evaluator = _flip_evaluator()
    params = {"ppd": float(ppd)}
    if observer == "hdr-flip":
        ref = np.ascontiguousarray(reference_input, np.float32)
        _, _, used = flip_evaluator.evaluate(ref, ref, "HDR", applyMagma=False, parameters=dict(params))
        params.update(startExposure=float(used["startExposure"]), stopExposure=float(used["stopExposure"]),
                      numExposures=int(used["numExposures"]), tonemapper=str(used["tonemapper"]))
    return params


def flip_mean(test_input: np.ndarray, reference_input: np.ndarray, observer: str, params: dict) -> float:
    """Mean FLIP error of one displayed stimulus against the displayed reference."""
    flip_evaluator = _flip_evaluator()

    mode = "HDR" if observer == "hdr-flip" else "LDR"
    _, mean, _ = flip_evaluator.evaluate(np.ascontiguousarray(reference_input, np.float32),
                                         np.ascontiguousarray(test_input, np.float32), mode,
                                         applyMagma=False, parameters=dict(params))
    return float(mean)


def score_images(images: dict, exposure: float, reference, reference_exposure: float, *,
                 observer: str = DEFAULT_OBSERVER, ppd: float = DEFAULT_PPD,
                 params: dict | None = None) -> tuple[dict[str, float], dict]:
    """Mean FLIP of each linear image (shown at ``exposure``) against the linear ``reference``
    (shown at ``reference_exposure``); returns (name -> FLIP, FLIP parameters used)."""
    check_observer(observer)
    ref_in = display_input(reference, reference_exposure, observer)
    if params is None:
        params = flip_parameters(ref_in, observer, ppd)
    scores = {name: flip_mean(display_input(img, exposure, observer), ref_in, observer, params)
              for name, img in images.items()}
    return scores, params


def rank_scores(scores: dict[str, float], noise: float = 0.0, rng=None) -> dict[str, float]:
    """One subject's ranking: rank 1 = lowest quality = largest perceived FLIP.

    perceived = FLIP + noise * N(0, 1), one draw per image in the order of ``scores`` (drawn
    even when ``noise`` is 0, so the same rng gives the same draws for any noise); ties get
    the average rank.
    """
    from scipy.stats import rankdata

    if noise < 0 or not np.isfinite(noise):
        raise ValueError(f"observer noise must be a finite number >= 0, got {noise}")
    names = list(scores)
    values = np.array([scores[n] for n in names], dtype=np.float64)
    draws = (rng if rng is not None else np.random.default_rng(0)).standard_normal(len(names))
    perceived = values + float(noise) * draws
    ranks = rankdata(-perceived, method="average")
    return {n: float(r) for n, r in zip(names, ranks)}


def judge_stimuli(components: dict, albedo, reference_gold, *, observer: str = DEFAULT_OBSERVER,
                  ppd: float = DEFAULT_PPD, exposure: str = DEFAULT_EXPOSURE) -> dict:
    """Build one subject's nine stimuli as ``pic stimuli`` does and score each against the reference.

    components : D, ID, IG, IS, H linear (H, W, 3) images of the subject's render;
    albedo : its (H, W, 3) diffuse reflectance (the equalisation's ambient image);
    reference_gold : the reference render's gold;
    exposure : "subject" shows the stimuli at the exposure of the subject's own gold
    (:func:`metric.stimuli.display_exposure`, as ``pic stimuli``), "reference" at the
    reference gold's.  Returns a JSON-ready dict: ``flip`` (image
    name -> mean FLIP, in metric.model.COMPOSITES order), ``exposure`` (the subject's set
    exposure), ``reference_exposure``, ``flip_parameters`` and ``equalisation`` (per image:
    albedo scale, whether the target contrast was reached).
    """
    from tracer.path_classes import COMPONENTS

    from metric.model import COMPOSITES
    from metric.stimuli import build_stimuli, display_exposure

    comps = {c: np.asarray(components[c], dtype=np.float64) for c in COMPONENTS}
    comps["gold"] = sum(comps[c] for c in COMPONENTS)
    images, info = build_stimuli(comps, np.asarray(albedo, dtype=np.float64))
    if exposure not in EXPOSURES:
        raise ValueError(f"exposure must be one of {', '.join(EXPOSURES)}, got {exposure!r}")
    reference_gold = np.asarray(reference_gold, dtype=np.float64)
    ref_exposure = display_exposure(reference_gold)
    own = display_exposure(images["gold"])
    shown = own if exposure == "subject" else ref_exposure
    ordered = {name: images[name] for name in COMPOSITES}
    scores, params = score_images(ordered, shown, reference_gold, ref_exposure, observer=observer, ppd=ppd)
    return {"flip": scores, "exposure": float(shown), "own_exposure": float(own),
            "reference_exposure": float(ref_exposure),
            "flip_parameters": params,
            "equalisation": {name: {"albedo_scale": float(e["albedo_scale"]), "reached": bool(e["reached"])}
                             for name, e in info["images"].items()}}
