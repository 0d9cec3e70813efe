"""``pic observe``'s plan, execution and outputs (the command-line layer is app/cli/commands/observe.py).

One *set* = one (scene, view, variant): a reference render at ``reference_spp`` and K subject
renders at ``spp`` (independent seeds), K judgements (each subject's nine stimuli scored
against the reference), and from those K rankings with the observer's judgement noise.
"""
from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import dataclass, field

import numpy as np

from tracer.path_classes import COMPONENTS

from ..files.outputs import json_default
from .jobs import (GBUFFER_FIELDS, JobCache, RenderSpec, gold_of, job_seed, judge_job, judgement_key,
                   remember_scene, render_job, render_key)

RANK_HEADER = ("subject", "set", "image", "rank")


@dataclass
class Options:
    n_variants: int
    subjects: int
    spp: int
    reference_spp: int
    res: tuple[int, int]
    observer: str
    ppd: float
    noise: float
    seed: int
    exposure: str = "reference"


@dataclass
class SetPlan:
    name: str  # "<scene>/<view>/v<variant>"
    scene_name: str
    scene_source: str
    view: str
    variant: object  # app.observe.variants.Variant
    metric_params: str
    reference: RenderSpec
    reference_key: str
    subjects: list[RenderSpec]
    subject_keys: list[str]
    judgement_keys: list[str]
    # Filled while running:
    reference_summary: dict | None = None
    judgements: dict = field(default_factory=dict)  # subject k (1..K) -> judge_job result


def set_name(scene_name: str, view: str, variant: int) -> str:
    return f"{scene_name}/{view}/v{variant}"


def plan_sets(scenes: list[tuple[str, object, list[str]]], opt: Options) -> list[SetPlan]:
    """The sets of a run: ``scenes`` is [(source, Scene, view names)], in order.  Variants are
    drawn here (the main process) for their descriptions and cache keys; jobs redraw them."""
    from .variants import variants

    plans = []
    for source, scene, views in scenes:
        for variant_scene_, variant in variants(scene, opt.n_variants, opt.seed):
            for view in views:
                def spec(role, spp, seed):
                    return RenderSpec(source, scene.name, view, variant.index, opt.seed, role, spp, opt.res, seed)

                ref = spec("reference", opt.reference_spp,
                           job_seed(opt.seed, scene.name, view, variant.index, "reference"))
                subs = [spec(f"subject-{k}", opt.spp, job_seed(opt.seed, scene.name, view, variant.index, k))
                        for k in range(1, opt.subjects + 1)]
                ref_key = render_key(ref, variant_scene_)
                sub_keys = [render_key(s, variant_scene_) for s in subs]
                plans.append(SetPlan(set_name(scene.name, view, variant.index), scene.name, source, view, variant,
                                     str(getattr(scene, "metric_params", "office")), ref, ref_key, subs, sub_keys,
                                     [judgement_key(ref_key, k, opt.observer, opt.ppd, opt.exposure) for k in sub_keys]))
    return plans


def reference_summary(data: dict) -> dict:
    """Indicators (from the reference's G-buffer), lobes present, and each component's
    luminance share of the reference gold."""
    from metric import gbuffer_indicators
    from metric.equalize import luminance

    ind = gbuffer_indicators({k: data[k] for k in GBUFFER_FIELDS})
    gold = float(np.mean(luminance(gold_of(data))))
    shares = {c: (float(np.mean(luminance(np.asarray(data[c], np.float64)))) / gold if gold > 0 else None)
              for c in COMPONENTS}
    return {"indicators": ind, "luminance_share": shares, "seconds": float(data.get("seconds", 0.0))}


@dataclass
class RunStats:
    renders: int = 0
    renders_cached: int = 0
    judgements: int = 0
    judgements_cached: int = 0
    render_seconds: float = 0.0
    judge_seconds: float = 0.0
    seconds: float = 0.0
    executor: str = ""

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def execute(plans: list[SetPlan], executor, cache: JobCache, opt: Options, *, progress: bool = True,
            loaded_scenes: dict | None = None) -> RunStats:
    """Run (or read from the cache) every job of ``plans``; fills each plan's reference summary
    and judgements.  Finished jobs are written to the cache as their results arrive."""
    t0 = time.perf_counter()
    stats = RunStats(executor=executor.description)
    for source, scene in (loaded_scenes or {}).items():
        remember_scene(source, scene)
    tasks = []  # (future, kind, plan, k) in submission order
    for plan in plans:
        judged = {k: cache.load_judgement(key) for k, key in enumerate(plan.judgement_keys, start=1)}
        for k, result in judged.items():
            if result is not None:
                plan.judgements[k] = result
                stats.judgements_cached += 1
        need = [k for k, r in judged.items() if r is None]
        ref_data = cache.load_render(plan.reference, plan.reference_key)
        if ref_data is not None:
            plan.reference_summary = reference_summary(ref_data)
            stats.renders_cached += 1
            ref_future = executor.scatter(ref_data) if need else None
        else:
            ref_future = executor.submit(render_job, plan.reference, key=f"render-{plan.reference_key}")
            tasks.append((ref_future, "reference", plan, 0))
        del ref_data
        for k in need:
            spec, key = plan.subjects[k - 1], plan.subject_keys[k - 1]
            sub_data = cache.load_render(spec, key)
            if sub_data is not None:
                stats.renders_cached += 1
                sub_future = executor.scatter(sub_data)
            else:
                sub_future = executor.submit(render_job, spec, key=f"render-{key}")
                tasks.append((sub_future, "subject", plan, k))
            del sub_data
            judge = executor.submit(judge_job, ref_future, sub_future, opt.observer, opt.ppd, opt.exposure,
                                    key=f"judge-{plan.judgement_keys[k - 1]}")
            tasks.append((judge, "judge", plan, k))
    kinds = {id(f): (kind, plan, k) for f, kind, plan, k in tasks}
    bar = None
    if any(kind != "judge" for _, kind, _, _ in tasks):
        executor.warm()  # numba kernels, once per process, before the progress bar starts
    if tasks and progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), unit="job", desc="observe", mininterval=0.5)
    futures = [f for f, *_ in tasks]
    del tasks
    try:
        for future in executor.as_completed(futures):  # takes the list over: results are freed as used
            kind, plan, k = kinds.pop(id(future))
            result = future.result()
            if kind == "judge":
                cache.save_judgement(plan.judgement_keys[k - 1], result)
                plan.judgements[k] = result
                stats.judgements += 1
                stats.judge_seconds += float(result.get("seconds", 0.0))
            else:
                spec = plan.reference if kind == "reference" else plan.subjects[k - 1]
                key = plan.reference_key if kind == "reference" else plan.subject_keys[k - 1]
                cache.save_render(spec, key, result)
                if kind == "reference":
                    plan.reference_summary = reference_summary(result)
                stats.renders += 1
                stats.render_seconds += float(result.get("seconds", 0.0))
            del result, future
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    stats.seconds = time.perf_counter() - t0
    return stats


# ---------------------------------------------------------------------------- outputs
def rankings(plans: list[SetPlan], opt: Options) -> dict[str, dict[int, dict[str, float]]]:
    """set -> subject -> image -> rank (1 = lowest quality), with the observer's noise."""
    from metric.model import COMPOSITES

    from .observer import rank_scores

    out = {}
    for plan in plans:
        by_subject = {}
        for k in range(1, opt.subjects + 1):
            rng = np.random.default_rng(job_seed(opt.seed, plan.scene_name, plan.view, plan.variant.index,
                                                 f"judgement-{k}"))
            flip = plan.judgements[k]["flip"]
            # The noise draws go to the images in COMPOSITES order, whatever order the scores came in.
            by_subject[k] = rank_scores({name: flip[name] for name in COMPOSITES}, opt.noise, rng)
        out[plan.name] = by_subject
    return out


def ranks_csv_text(ranks: dict) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(RANK_HEADER)
    for set_name_, by_subject in ranks.items():
        for k, by_image in by_subject.items():
            for image, rank in by_image.items():
                writer.writerow([k, set_name_, image, f"{rank:g}"])
    return buf.getvalue()


def observations(plans: list[SetPlan], ranks: dict, opt: Options, provenance: dict) -> dict:
    from metric.indicators import LOBE_NAMES
    from metric.model import COMPOSITES, INDIRECT_COMPONENTS

    from .observer import OBSERVERS

    sets = {}
    for plan in plans:
        ref = plan.reference_summary
        ind = ref["indicators"]
        first = plan.judgements[1]
        images = {}
        for name in COMPOSITES:
            per = {str(k): float(plan.judgements[k]["flip"][name]) for k in range(1, opt.subjects + 1)}
            images[name] = {"flip": float(np.mean(list(per.values()))), "flip_per_subject": per,
                            "mean_rank": float(np.mean([ranks[plan.name][k][name]
                                                        for k in range(1, opt.subjects + 1)]))}
        sets[plan.name] = {
            "scene": plan.scene_name, "view": plan.view,
            "variant": {"index": plan.variant.index, "description": plan.variant.description,
                        "params": plan.variant.params},
            "metric_params": plan.metric_params,
            "indicators": ind.as_dict(),
            "lobes": dict(zip(LOBE_NAMES, ind.lobes_present())),
            "components_present": dict(zip(INDIRECT_COMPONENTS, ind.present())),
            "luminance_share": ref["luminance_share"],
            "reference": {"seed": plan.reference.seed, "spp": plan.reference.spp,
                          "exposure": first["reference_exposure"], "flip_parameters": first["flip_parameters"]},
            "subjects": {str(k): {"seed": plan.subjects[k - 1].seed,
                                  "exposure": plan.judgements[k]["exposure"],
                                  "own_exposure": plan.judgements[k]["own_exposure"],
                                  "noise_seed": job_seed(opt.seed, plan.scene_name, plan.view, plan.variant.index,
                                                         f"judgement-{k}")}
                         for k in range(1, opt.subjects + 1)},
            "images": images,
        }
    return {"written_by": "pic observe", "provenance": provenance,
            "observer": {"name": opt.observer, "description": OBSERVERS[opt.observer], "ppd": opt.ppd,
                         "noise": opt.noise, "exposure": opt.exposure,
                         "noise_model": "Thurstone Case V: each subject perceives -FLIP + noise * N(0, 1) per image "
                                        "(its own seed) and ranks by it; rank 1 = lowest quality"},
            "sets": sets}


def provenance(scene_views: dict[str, list[str]], opt: Options) -> dict:
    from ..files.outputs import pic_version
    from .jobs import flip_version, tracer_source_hash

    return {"scenes": list(scene_views), "views": scene_views, "variants": opt.n_variants,
            "subjects": opt.subjects, "spp": opt.spp, "reference_spp": opt.reference_spp, "res": list(opt.res),
            "observer": opt.observer, "ppd": opt.ppd, "observer_noise": opt.noise, "exposure": opt.exposure,
            "seed": opt.seed,
            "indicator_method": "image", "pic_version": pic_version(), "tracer_source": tracer_source_hash(),
            "flip_evaluator": flip_version()}


def indicators_rows(plans: list[SetPlan]) -> dict:
    return {plan.name: plan.reference_summary["indicators"] for plan in plans}


def dumps(doc: dict) -> str:
    return json.dumps(doc, indent=2, allow_nan=False, default=json_default) + "\n"


__all__ = ["Options", "SetPlan", "plan_sets", "execute", "rankings", "ranks_csv_text", "observations",
           "provenance", "indicators_rows", "dumps"]
