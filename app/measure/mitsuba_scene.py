"""Our scenes as Mitsuba 3 scenes that agree with our gold (docs/design.md, section 1).

The independent oracle of ``tests/test_oracle_mitsuba.py`` and ``pic speed --compare mitsuba``
both use this conversion.  ``mitsuba_scene_dict(scene, view)`` converts a :class:`tracer.scene.Scene` into a
Mitsuba scene dict; ``render_mitsuba(...)`` renders it with Mitsuba's ``path``
integrator.  Mitsuba comes with the test extra (``pip install -e '.[test]'``);
this module imports it lazily, so importing the module itself needs nothing.

Conventions that make the two renderers compute the same integral:

* Geometry: one Mitsuba mesh per material, built from ``tri_vertices`` with
  unshared corners and no vertex normals, so Mitsuba's shading frame is the
  geometric normal ``(v1 - v0) x (v2 - v0)``, our winding normal.  Smooth
  shading normals are refused (the two renderers treat them differently).
* Emitters: Mitsuba's ``area`` emitter radiates along that normal only, as our
  one-sided emitters do; two-sided emitters are refused.
* Reflection is two-sided in our tracer (the frame flips to the side of wo),
  so every BSDF is wrapped in Mitsuba's ``twosided``.
* Lobes: Lambert ``rho_d`` -> ``diffuse``; mirror ``rho_s`` -> ``conductor``
  with ``material = 'none'`` (eta = 0, k = 1, whose Fresnel factor is exactly 1)
  and ``specular_reflectance = rho_s``; GGX ``rho_g`` -> ``roughconductor``
  the same way, ``distribution = 'ggx'``.  A sum of lobes becomes nested
  ``blendbsdf`` nodes: with lobe weights w_i (sum 1) each child gets
  reflectance rho_i / w_i, so sum_i w_i f_i(rho_i / w_i) = sum_i f_i(rho_i).
  A pure smooth dielectric -> ``dielectric`` (int_ior = ior, ext_ior = 1,
  rho_s on both reflection and transmission), not two-sided: both renderers
  put the outside on the winding normal's side, and both scale radiance by
  1/eta^2 on refraction.  Phong, Ward, a dielectric mixed with other lobes
  and textures are refused.
* Known model gap: Mitsuba's microfacet masking-shadowing is the separable
  G1(wo) G1(wi); ours is the height-correlated 1 / (1 + L(wo) + L(wi)).
  The two differ by the factor 1 + L(wo) L(wi) / (1 + L(wo) + L(wi)), which
  for moderate alpha is far below Monte Carlo noise except at grazing angles
  (see ``ggx_g2_gap``; at alpha 0.2 the directional albedo of our lobe is
  higher by about 0.1 % at 60 degrees, 0.8 % at 75 and 4 % at 85).
* Camera: ``perspective`` with ``fov_axis = 'y'`` and ``look_at``; Mitsuba's
  camera x axis is up x forward ("left"), so its image x runs along
  forward x up, as ours does.  Film: ``hdrfilm`` with the ``box`` filter (a
  sample counts only for the pixel it falls in), row 0 at the top.
* Depth: Mitsuba ``max_depth`` counts path segments, so at most
  ``max_depth - 1`` scattering vertices: ``max_depth = max_bounces + 2``.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from tracer import lobes as L
from tracer.camera import camera_basis
from tracer.scene import Scene, View

PREFERRED_VARIANTS = ("llvm_ad_rgb", "scalar_rgb")


class OracleUnsupported(ValueError):
    """The scene uses something this oracle cannot express in Mitsuba."""


LLVM_SEARCH_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
                    "/usr/local/lib")
MIN_LLVM_MAJOR = 19  # older LLVMs abort the process on Dr.Jit's fminimum ("Cannot select")


def find_libllvm() -> str | None:
    """Path of an LLVM >= 19 shared library: ``DRJIT_LIBLLVM_PATH`` if set, else the newest found."""
    given = os.environ.get("DRJIT_LIBLLVM_PATH")
    if given:
        return given if Path(given).is_file() else None
    best = None
    for folder in LLVM_SEARCH_DIRS:
        for path in Path(folder).glob("libLLVM*.so*") if Path(folder).is_dir() else ():
            found = re.search(r"libLLVM(?:-|\.so\.)(\d+)", path.name)
            if found and int(found.group(1)) >= MIN_LLVM_MAJOR and (best is None or int(found.group(1)) > best[0]):
                best = (int(found.group(1)), str(path))
    return best[1] if best else None


def import_mitsuba(variants=PREFERRED_VARIANTS):
    """Import mitsuba and set the first usable variant; returns the module.

    A variant set earlier in the process (another caller's ``mi.set_variant``) is kept
    only where it is the first usable one: a scalar variant left behind must not make
    a later caller's renders several times slower.

    ``llvm_ad_rgb`` is used only with an LLVM >= 19 library (Debian
    ``libllvm19``; ``DRJIT_LIBLLVM_PATH`` overrides the search): with an older
    one, LLVM aborts the whole process at the first kernel.  Raises ImportError
    when mitsuba is missing or no listed variant loads.
    """
    import mitsuba as mi

    errors = []
    for variant in variants:
        if mi.variant() == variant:
            return mi
        if variant.startswith("llvm"):
            lib = find_libllvm()
            if lib is None:
                errors.append(f"{variant}: no libLLVM >= {MIN_LLVM_MAJOR} (set DRJIT_LIBLLVM_PATH)")
                continue
            os.environ["DRJIT_LIBLLVM_PATH"] = lib
        try:
            mi.set_variant(variant)
            return mi
        except Exception as exc:  # noqa: BLE001 - any failure means "try the next variant"
            errors.append(f"{variant}: {exc}")
    raise ImportError("no usable mitsuba variant (" + "; ".join(errors) + ")")


def _rgb(values) -> dict:
    return {"type": "rgb", "value": [float(x) for x in values]}


def _blend(parts: list[tuple[dict, float]]) -> dict:
    """Nested ``blendbsdf`` of (bsdf dict, weight) with weights summing to 1.

    blendbsdf(a, b, w) = (1 - w) a + w b, so the first part is split off and
    the rest blended recursively with its renormalised weights.
    """
    if len(parts) == 1:
        return parts[0][0]
    first, w_first = parts[0]
    rest = parts[1:]
    w_rest = sum(w for _, w in rest)
    inner = _blend([(b, w / w_rest) for b, w in rest])
    return {"type": "blendbsdf", "weight": float(w_rest), "bsdf_0": first, "bsdf_1": inner}


def material_bsdf(row: np.ndarray, name: str) -> dict:
    """Mitsuba BSDF dict (wrapped in ``twosided``) for one row of the material table."""
    if row[L.TEX_D] >= 0:
        raise OracleUnsupported(f"material {name}: diffuse texture")
    if row[L.TEX_G] > 0 or row[L.TEX_E] > 0:
        raise OracleUnsupported(f"material {name}: glossy or emission texture")
    lobes = []  # (bsdf dict without reflectance, reflectance key, rho)
    rho_d = row[L.RHO_D:L.RHO_D + 3]
    if np.any(rho_d > 0):
        lobes.append(({"type": "diffuse"}, "reflectance", rho_d))
    glossy = int(row[L.GLOSSY_MODEL])
    rho_g = row[L.RHO_G:L.RHO_G + 3]
    if glossy != L.GlossyModel.NONE and np.any(rho_g > 0):
        if glossy != L.GlossyModel.GGX:
            raise OracleUnsupported(f"material {name}: glossy model {L.GlossyModel(glossy).name} "
                                    "has no Mitsuba equivalent")
        ax, ay = float(row[L.ALPHA_X]), float(row[L.ALPHA_Y])
        bsdf = {"type": "roughconductor", "material": "none", "distribution": "ggx"}
        if ax == ay:
            bsdf["alpha"] = ax
        else:  # both follow the uv layout now, but the oracle cases have no anisotropy to check it on
            raise OracleUnsupported(f"material {name}: anisotropic GGX (not covered by the oracle)")
        lobes.append((bsdf, "specular_reflectance", rho_g))
    specular = int(row[L.SPECULAR_MODEL])
    rho_s = row[L.RHO_S:L.RHO_S + 3]
    if specular == L.SpecularModel.DIELECTRIC and np.any(rho_s > 0):
        if lobes:
            raise OracleUnsupported(f"material {name}: a dielectric mixed with other lobes is not converted")
        # Not wrapped in twosided: both renderers take the winding normal's side as outside.
        return {"type": "dielectric", "int_ior": float(row[L.IOR]), "ext_ior": 1.0,
                "specular_reflectance": _rgb(rho_s), "specular_transmittance": _rgb(rho_s)}
    if specular != L.SpecularModel.NONE and np.any(rho_s > 0):
        lobes.append(({"type": "conductor", "material": "none"}, "specular_reflectance", rho_s))
    if not lobes:  # black (e.g. a pure emitter): a diffuse lobe with zero reflectance
        lobes.append(({"type": "diffuse"}, "reflectance", np.zeros(3)))
    peak = np.array([max(float(rho.max()), 1e-12) for _, _, rho in lobes])
    weights = peak / peak.sum()
    parts = []
    for (bsdf, key, rho), w in zip(lobes, weights):
        parts.append(({**bsdf, key: _rgb(rho / w)}, float(w)))
    return {"type": "twosided", "bsdf": _blend(parts)}


def _check_scene(scene: Scene, keep: np.ndarray) -> None:
    """Refuse what the converter cannot express, over the triangles ``keep`` selects."""
    m = scene.materials
    used = np.unique(scene.tri_material[keep])
    emissive = np.any(m[used, L.EMIT:L.EMIT + 3] > 0, axis=1)
    if np.any(emissive & (m[used, L.TWO_SIDED_EMIT] > 0.5)):
        raise OracleUnsupported("two-sided emitters (Mitsuba's area emitter is one-sided)")
    n = scene.tri_normals[keep]
    ng = scene.tri_geo_normal[keep][:, None, :]
    if np.any(np.abs(np.sum(n * ng, axis=2)) < 1.0 - 1e-9):
        raise OracleUnsupported("smooth shading normals (only flat triangles are converted)")


ENV_UPSAMPLE = 8


def mitsuba_env_texels(env) -> np.ndarray:
    """The environment map for Mitsuba's ``envmap``: our radiance function resampled on Mitsuba's
    grid.  Both read the map in the same orientation (+y up, u = atan2(x, -z) / 2pi, measured
    to agree exactly), but Mitsuba puts its rows at v = j / (h - 1), the first row on the
    zenith, where we put texel centres at v = (j + 0.5) / h.  So Mitsuba gets our bilinear
    radiance (rotation included) sampled at its own row and column positions, ENV_UPSAMPLE
    times finer than the map, which leaves only the re-interpolation error of a piecewise-linear
    function at 1/8 of a texel."""
    h0, w0 = env.texels.shape[:2]
    h, w = ENV_UPSAMPLE * h0 + 1, ENV_UPSAMPLE * w0
    v = np.arange(h) / (h - 1)
    u = (np.arange(w) + 0.5) / w
    theta, phi = np.meshgrid(np.pi * v, 2.0 * np.pi * u, indexing="ij")
    dirs = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], axis=-1)
    return env.radiance_of(dirs.reshape(-1, 3)).reshape(h, w, 3)


def mitsuba_scene_dict(scene: Scene, view: View | str | None = None, *, max_depth: int,
                       spp: int, resolution: tuple[int, int] | None = None,
                       external: dict[str, dict] | None = None, env_file=None,
                       sampler: str = "independent") -> dict:
    """Mitsuba scene dict for ``scene`` seen from ``view``.

    resolution : (width, height), default the view's.  Needs mitsuba imported
    with a variant set (``import_mitsuba``), since meshes are built as objects.
    external : material name -> a Mitsuba shape dict that stands for that
    material's triangles instead of converting them (e.g. the same OBJ file
    read by Mitsuba's own loader, with a bitmap texture).
    sampler : the Mitsuba sampler plugin (``independent``, ``ldsampler``, ...).
    """
    import mitsuba as mi

    external = external or {}
    unknown = set(external) - set(scene.material_names)
    if unknown:
        raise KeyError(f"external shapes for unknown materials {sorted(unknown)}")
    skip = [scene.material_names.index(name) for name in external]
    keep = ~np.isin(scene.tri_material, skip)
    _check_scene(scene, keep)
    v = view if isinstance(view, View) else scene.view(view)
    if resolution is not None:
        v = v.with_resolution(*resolution)
    cam = camera_basis(v)  # validates the view exactly as the tracer does
    far = 4.0 * (scene.extent + float(np.linalg.norm(cam.eye - scene.tri_vertices.reshape(-1, 3).mean(0))))
    out: dict = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": int(max_depth), "hide_emitters": False},
        "sensor": {
            "type": "perspective",
            "fov": float(v.fov_deg),
            "fov_axis": "y",
            "near_clip": 1e-3 * scene.extent,
            "far_clip": far,
            "to_world": mi.ScalarTransform4f().look_at(origin=[float(x) for x in v.eye],
                                                       target=[float(x) for x in v.look_at],
                                                       up=[float(x) for x in v.up]),
            "film": {"type": "hdrfilm", "width": int(v.width), "height": int(v.height),
                     "rfilter": {"type": "box"}, "pixel_format": "rgb",
                     "component_format": "float32", "sample_border": False},
            "sampler": {"type": sampler, "sample_count": int(spp)},
        },
    }
    env = getattr(scene, "env", None)
    if env is not None and env.kind == "map":
        if env_file is None:
            raise OracleUnsupported("an environment map needs env_file (where to write it for Mitsuba)")
        from ..files.imageio import write_exr

        write_exr(Path(env_file), mitsuba_env_texels(env))
        out["environment"] = {"type": "envmap", "filename": str(env_file)}
    elif env is not None and env.kind == "sky":
        raise OracleUnsupported("the gradient sky has no Mitsuba equivalent")
    elif np.any(scene.environment > 0):
        out["environment"] = {"type": "constant", "radiance": _rgb(scene.environment)}
    for name, shape in external.items():
        out[f"external_{name}"] = shape
    for mat in np.unique(scene.tri_material[keep]):
        tris = np.nonzero(scene.tri_material == mat)[0]
        row = scene.materials[mat]
        name = scene.material_names[mat]
        props = mi.Properties()
        props["bsdf"] = mi.load_dict(material_bsdf(row, name))
        emit = row[L.EMIT:L.EMIT + 3]
        if np.any(emit > 0):
            props["emitter"] = mi.load_dict({"type": "area", "radiance": _rgb(emit)})
        mesh = mi.Mesh(f"m{mat}_{name}", 3 * tris.size, tris.size, props,
                       has_vertex_normals=False, has_vertex_texcoords=False)
        params = mi.traverse(mesh)
        # The buffers' own array types: mi.Float is a plain float in scalar variants.
        positions, faces = type(params["vertex_positions"]), type(params["faces"])
        params["vertex_positions"] = positions(scene.tri_vertices[tris].reshape(-1).astype(np.float32))
        params["faces"] = faces(np.arange(3 * tris.size, dtype=np.uint32))
        params.update()
        out[f"mesh_{mat}"] = mesh
    return out


def render_mitsuba(scene: Scene, view: View | str | None = None, *, spp: int, max_bounces: int = 4,
                   resolution: tuple[int, int] | None = None, seeds=(0,),
                   external: dict[str, dict] | None = None, env_file=None) -> np.ndarray:
    """Render with Mitsuba's path tracer; one image per seed.

    Returns (len(seeds), H, W, 3) float64 linear radiance, row 0 at the top.
    ``max_bounces`` follows our (Cycles') convention; Mitsuba gets
    ``max_depth = max_bounces + 2``.
    """
    mi = import_mitsuba()
    loaded = mi.load_dict(mitsuba_scene_dict(scene, view, max_depth=max_bounces + 2, spp=spp,
                                             resolution=resolution, external=external, env_file=env_file))
    images = [np.array(mi.render(loaded, spp=int(spp), seed=int(s)), dtype=np.float64) for s in seeds]
    return np.stack(images)


def cornell_glossy_ggx() -> Scene:
    """cornell-glossy as Mitsuba can render it: the mirror short block as shipped, the tall
    block's Phong lobe replaced by GGX alpha 0.2 over the same Lambert base (Mitsuba has no
    Phong).  The oracle's "cornell-mirror-ggx" (tests/test_oracle_mitsuba.py) is this scene."""
    import dataclasses

    from tracer import load_scene

    base = load_scene("cornell-glossy")
    m = base.materials.copy()
    tall = base.material_names.index("tall_block")
    m[tall, L.GLOSSY_MODEL] = L.GGX
    m[tall, L.ALPHA_X] = m[tall, L.ALPHA_Y] = 0.2
    return dataclasses.replace(base, name="cornell-glossy-ggx", materials=m, _bvh=None).finalize()


# Scenes whose shipped form the converter refuses, and the variant used instead.
COMPARE_VARIANTS = {"cornell-glossy": cornell_glossy_ggx}


def load_compare_scene(name: str) -> Scene:
    """A scene for a Mitsuba comparison: the shipped scene, or its convertible variant
    (:data:`COMPARE_VARIANTS`).  Raises OracleUnsupported when Mitsuba cannot render it."""
    from tracer import load_scene

    scene = COMPARE_VARIANTS[name]() if name in COMPARE_VARIANTS else load_scene(name)
    check_convertible(scene)
    return scene


def check_convertible(scene: Scene) -> None:
    """Raise OracleUnsupported, with the reason, when ``mitsuba_scene_dict`` would refuse ``scene``
    (without building any Mitsuba object)."""
    keep = np.ones(scene.tri_material.shape, bool)
    _check_scene(scene, keep)
    for mat in np.unique(scene.tri_material):
        material_bsdf(scene.materials[mat], scene.material_names[mat])
    env = getattr(scene, "env", None)
    if env is not None and env.kind == "sky":
        raise OracleUnsupported("the gradient sky has no Mitsuba equivalent")
    if env is not None and env.kind == "map":
        raise OracleUnsupported("an environment map (not converted by the speed comparison)")


def ggx_g2_gap(alpha: float, cos_o: float, cos_i: float) -> float:
    """Relative excess of our height-correlated G2 over Mitsuba's separable G1 G1 (isotropic GGX).

    (1 + Lo)(1 + Li) / (1 + Lo + Li) - 1 = Lo Li / (1 + Lo + Li) >= 0.
    """
    def lam(c):
        t2 = (1.0 - c * c) / (c * c)
        return 0.5 * (math.sqrt(1.0 + alpha * alpha * t2) - 1.0)

    lo, li = lam(cos_o), lam(cos_i)
    return lo * li / (1.0 + lo + li)
