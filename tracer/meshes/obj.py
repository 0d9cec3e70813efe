"""Wavefront OBJ and MTL, read through trimesh; MTL mapped to our lobes (assets/README.md)."""
from __future__ import annotations

import logging
import math
import re
import warnings
from pathlib import Path

import numpy as np

from .. import lobes as L
from ..errors import SceneError
from ..scene import check_coordinates
from .materials import (GLTF_MIN_ALPHA, MaterialSpec, MeshData, conserve_energy,
                        default_material, face_normals)

log = logging.getLogger("tracer.scene")

MAP_NUMERIC_OPTIONS = {"-bm": 1, "-boost": 1, "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1}
MAP_WORD_OPTIONS = {"-blendu", "-blendv", "-cc", "-clamp", "-imfchan", "-type"}


def _map_statement(rest: str) -> tuple[str, dict[str, list[str]]]:
    """File name and options (``{"-s": ["2", "2"], ...}``) of an MTL map statement."""
    tokens = rest.split()
    options: dict[str, list[str]] = {}
    i = 0
    while i < len(tokens) - 1:
        option = tokens[i].lower()
        if option in MAP_WORD_OPTIONS:
            options[option] = tokens[i + 1:i + 2]
            i += 2
        elif option in MAP_NUMERIC_OPTIONS:
            i += 1
            args = []
            # -o/-s/-t take one to three numbers; never swallow the file name itself.
            while len(args) < MAP_NUMERIC_OPTIONS[option] and i < len(tokens) - 1 and _is_number(tokens[i]):
                args.append(tokens[i])
                i += 1
            options[option] = args
        else:
            break
    return " ".join(tokens[i:]), options


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _written_by_blender(text: str) -> bool:
    """True when the MTL file's header comment says Blender's OBJ exporter wrote it
    (``# Blender 4.1.0 MTL File: 'x.blend'``, or the legacy ``# Blender MTL File: 'x.blend'``)."""
    for raw in text.splitlines()[:5]:
        line = raw.strip()
        if line.startswith("#") and "blender" in line.lower() and "mtl file" in line.lower():
            return True
    return False


def _mtl_text(text: str) -> str:
    """MTL text as trimesh's ``parse_mtl`` reads it: backslash continuations joined, comments
    dropped, one space after each keyword (it splits on whitespace, but needs a keyword it knows
    at the start of the line), and ``map_Kd`` renamed so that trimesh keeps the statement (with
    its options) as words instead of trying to open the whole rest of the line as an image."""
    text = text.replace("\r\n", "\n").replace("\\\n", " ")
    text = re.sub(r"#[^\n]*", "", text)
    text = re.sub(r"(?m)^[ \t]*(\S+)[ \t]+", r"\1 ", text)
    text = re.sub(r"(?mi)^(kd|ks|ka|ns) ", lambda m: f"{_KEPT_PREFIX}{m.group(1).lower()} ", text)
    return re.sub(r"(?mi)^map_kd ", f"{_MAP_KD_KEY} ", text)


# trimesh's parse_mtl keeps the words of every statement it does not know; map_Kd and the four
# colour/exponent statements it converts itself (dropping a value it cannot read without a word)
# are renamed so that they are kept as words too, and checked here.
_KEPT_PREFIX = "pic_"
_MAP_KD_KEY = "pic_map_kd"
_MTL_RGB_KEYS = ("kd", "ks", "ke", "ka", "tf")
_MTL_NUMBER_KEYS = ("ns", "ni", "d", "tr", "pr", "pm", "illum")


def read_mtl(path: Path) -> dict[str, dict[str, object]]:
    """The materials of an MTL file, read by trimesh (``trimesh.exchange.obj.parse_mtl``), as
    {material name: {lower-case key: value}} in the form :func:`mtl_material` takes: RGB keys as
    arrays, numbers as floats, ``map_kd`` the file name and ``map_kd_options`` its options.

    Every material also gets ``_blender``: whether Blender's exporter wrote the file (its header
    comment), which selects the reading of Ks/Ns/illum (assets/README.md, "OBJ and MTL").
    """
    from trimesh.exchange.obj import parse_mtl

    where = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig", errors="replace")  # -sig: a byte-order mark is no text
    except OSError as exc:
        raise SceneError(f"{where}: cannot read {path}: {exc.strerror}") from None
    blender = _written_by_blender(text)
    try:
        parsed = parse_mtl(_mtl_text(text))
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types for broken files
        raise SceneError(f"{where}: cannot read MTL: {exc}") from None
    materials: dict[str, dict[str, object]] = {}
    for name, fields in parsed.items():
        at = f"{where}: materials.{name}"
        raw: dict[str, object] = {"_blender": blender}
        for key in _MTL_RGB_KEYS:
            value = fields.get(_KEPT_PREFIX + key, fields.get(key))
            if value is None:
                continue
            words = [str(v) for v in np.atleast_1d(value)]
            if words and words[0].lower() in ("spectral", "xyz"):
                log.warning("%s: %s %s is not supported; ignored", where, key, words[0])
                continue
            values = _numbers(words, f"{at}.{key.capitalize()}")
            if len(values) == 1:  # "Kd 0.5" means grey
                values = values * 3
            if len(values) < 3:
                raise SceneError(f"{at}.{key.capitalize()}: expected 3 numbers, got {len(values)}")
            raw[key] = np.array(values[:3])
        for key in _MTL_NUMBER_KEYS:
            value = fields.get(_KEPT_PREFIX + key, fields.get(key))
            if value is None:
                continue
            words = [str(v) for v in np.atleast_1d(value)]
            number = _numbers(words[:1], f"{at}.{key.capitalize() if len(key) == 2 else key}")[0]
            raw[key] = int(number) if key == "illum" else number
        if _MAP_KD_KEY in fields:
            filename, options = _map_statement(" ".join(str(v) for v in fields[_MAP_KD_KEY]))
            raw["map_kd"] = filename
            raw["map_kd_options"] = options
        materials[name] = raw
    return materials


def _numbers(words: list[str], where: str) -> list[float]:
    try:
        return [float(w) for w in words]
    except ValueError:
        raise SceneError(f"{where}: not a number: {' '.join(words)!r}") from None


def _mtl_rgb(raw: dict[str, object], key: str, where: str) -> np.ndarray | None:
    value = raw.get(key)
    if value is None:
        return None
    rgb = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(rgb)):
        raise SceneError(f"{where}.{key.capitalize()}: non-finite value {rgb.tolist()}")
    if np.any(rgb < 0):
        raise SceneError(f"{where}.{key.capitalize()}: negative value {rgb.min():g}")
    return rgb


# Blender's importer (io/wavefront_obj/importer/obj_import_mtl.cc) turns Ns into a Principled
# roughness r = 1 - sqrt(Ns / 1000), the inverse of its exporter's Ns = 1000 (1 - r)^2.
BLENDER_MAX_NS = 1000.0
# Principled BSDF: the dielectric F0 is 0.08 * "Specular" (0.5, Blender's default, is F0 = 0.04).
PRINCIPLED_F0_PER_SPECULAR = 0.08
# illum modes whose reflection is ray traced ("do_reflection" in Blender's importer), glass aside.
MTL_REFLECTION_ILLUM = (3, 5, 8)
MTL_GLASS_ILLUM = (4, 6, 7, 9)


def ns_roughness(ns: float) -> float:
    """Blender's roughness of an MTL exponent: 1 - sqrt(clamp(Ns, 0, 1000) / 1000)."""
    return 1.0 - math.sqrt(min(max(ns, 0.0), BLENDER_MAX_NS) / BLENDER_MAX_NS)


def _ggx_alpha(roughness: float) -> float:
    return max(roughness * roughness, GLTF_MIN_ALPHA)


def _mtl_number(raw: dict[str, object], key: str, where: str, upper: float | None = None) -> float | None:
    value = raw.get(key)
    if value is None:
        return None
    label = {"ns": "Ns", "ni": "Ni", "d": "d", "tr": "Tr", "pr": "Pr", "pm": "Pm"}[key]
    if not math.isfinite(value) or value < 0 or (upper is not None and value > upper):
        bound = f" (expected 0 to {upper:g})" if upper is not None else ""
        raise SceneError(f"{where}.{label}: invalid value {value}{bound}")
    return float(value)


def _mtl_map_kd(spec: MaterialSpec, raw: dict[str, object], mtl_path: Path, where: str) -> None:
    """map_Kd: the texture file, with -s / -o applied to the uvs and other options warned about."""
    texture = raw.get("map_kd")
    if not texture:
        return
    spec.texture_path = (mtl_path.parent / str(texture).replace("\\", "/"))
    spec.texture_where = f"{where}.map_Kd"
    if not spec.texture_path.is_file():
        log.warning("%s.map_Kd: file not found: %s; using Kd without texture", where, texture)
        spec.texture_path = None
        return
    options = dict(raw.get("map_kd_options") or {})
    for option, attribute, neutral in (("-s", "uv_scale", 1.0), ("-o", "uv_offset", 0.0)):
        args = options.pop(option, None)
        if args is None:
            continue
        values = [float(a) for a in args] or [neutral]
        # One number applies to u and v alike (the MTL default of the missing ones is the first);
        # w (the third) has no meaning for a 2D image.
        uv = np.array([values[0], values[1] if len(values) > 1 else values[0]])
        if not np.all(np.isfinite(uv)) or (option == "-s" and np.any(uv == 0)):
            raise SceneError(f"{where}.map_Kd: {option}: invalid value {' '.join(args)}")
        if np.any(uv != neutral):
            setattr(spec, attribute, uv)
    ignored = {k: v for k, v in options.items()
               if not (k in ("-blendu", "-blendv") and [a.lower() for a in v] == ["on"])}
    if ignored:
        shown = ", ".join(f"{k} {' '.join(v)}".strip() for k, v in ignored.items())
        log.warning("%s.map_Kd: option%s %s not supported; ignored", where, "s" if len(ignored) > 1 else "",
                    shown)


def mtl_material(name: str, raw: dict[str, object], mtl_path: Path) -> MaterialSpec:
    """Map one MTL material to lobes (assets/README.md, "OBJ and MTL").

    Two readings, chosen by who wrote the file:

    * **Blender's exporter** (its header comment): the inverse of that exporter, as Blender's
      own importer reads it back: Kd = base colour, Ns -> roughness r = 1 - sqrt(Ns / 1000),
      Ks = the Principled "Specular" level (F0 = 0.08 mean(Ks)), metallic = mean(Ka) for the
      reflection modes (illum 3, 5, 8), Pr/Pm override; then the same Lambert + GGX lobes as
      glTF (alpha = r^2).
    * **Any other file**, the classic Phong reading: Kd -> rho_d; illum 2: Ks + Ns -> Phong;
      illum 3/5/8: a metal reflecting Ks, an ideal mirror when Ns is absent or so high that
      Blender's roughness gives GGX alpha <= 1e-3 (Ns >= 938), else GGX with that roughness.

    Both: illum 4/6/7/9 -> smooth dielectric; Ke -> emission; map_Kd -> diffuse texture with -s/-o
    applied to the uvs; d/Tr below opaque warned about (not rendered); a lobe sum above 1
    scaled down by one common factor (:func:`conserve_energy`).
    """
    where = f"{mtl_path}: materials.{name}"
    kd = _mtl_rgb(raw, "kd", where)
    ks = _mtl_rgb(raw, "ks", where)
    ke = _mtl_rgb(raw, "ke", where)
    ka = _mtl_rgb(raw, "ka", where)
    tf = _mtl_rgb(raw, "tf", where)
    ns = _mtl_number(raw, "ns", where)
    ni = _mtl_number(raw, "ni", where)
    dissolve = _mtl_number(raw, "d", where, upper=1.0)
    tr = _mtl_number(raw, "tr", where, upper=1.0)
    pr = _mtl_number(raw, "pr", where, upper=1.0)
    pm = _mtl_number(raw, "pm", where, upper=1.0)
    illum = int(raw.get("illum", 2))
    blender = bool(raw.get("_blender", False))
    spec = MaterialSpec(name=name)
    _mtl_map_kd(spec, raw, mtl_path, where)
    if kd is not None:
        spec.rho_d = kd
    elif spec.has_texture:
        spec.rho_d = np.ones(3)
    else:
        spec.rho_d = np.full(3, 0.8)  # the MTL default Kd
    if ke is not None:
        spec.emission = ke
    glass = illum in MTL_GLASS_ILLUM
    opacity = dissolve if dissolve is not None else (1.0 - tr if tr is not None else 1.0)
    if opacity < 1.0 and not glass:
        given = f"d {dissolve:g}" if dissolve is not None else f"Tr {tr:g}"
        log.warning("%s: %s (partly transparent) is not supported: rendered opaque", where, given)
    if glass:
        if np.any(spec.rho_d > 0) or spec.has_texture:
            log.warning("%s: illum %d is glass: its diffuse Kd is dropped (glass has only the dielectric lobe)",
                        where, illum)
        spec.rho_d = np.zeros(3)
        spec.texture_path = None
        spec.uv_scale = spec.uv_offset = None
        spec.specular_model = L.SpecularModel.DIELECTRIC
        spec.rho_s = tf if tf is not None else np.ones(3)
        spec.ior = ni or 1.5
    elif blender:
        _blender_principled(spec, illum, ks, ns, ka, pr, pm)
    else:
        ks = ks if ks is not None else np.zeros(3)
        if illum in MTL_REFLECTION_ILLUM:
            # 5 (Fresnel mirror) and 8 (no ray tracing) are treated like 3.
            if ns is None or _ggx_alpha(ns_roughness(ns)) <= GLTF_MIN_ALPHA:
                spec.specular_model = L.SpecularModel.MIRROR
                spec.rho_s = ks
            else:
                spec.glossy_model = L.GlossyModel.GGX
                spec.rho_g = ks
                spec.alpha_x = spec.alpha_y = _ggx_alpha(ns_roughness(ns))
        elif illum >= 2 and np.any(ks > 0):
            spec.glossy_model = L.GlossyModel.PHONG
            spec.rho_g = ks
            spec.phong_n = ns if ns is not None else 1.0
    return conserve_energy(spec, str(mtl_path))


def _blender_principled(spec: MaterialSpec, illum: int, ks, ns, ka, pr, pm) -> None:
    """Lobes of a Blender-written MTL material, read back as Blender's importer does."""
    highlight = illum == 2
    roughness = pr if pr is not None else ns_roughness(ns) if ns is not None else (0.0 if highlight else 1.0)
    if pm is not None:
        metallic = pm
    elif illum in MTL_REFLECTION_ILLUM:
        metallic = float(np.mean(ka)) if ka is not None else 1.0
    else:
        metallic = 0.0
    metallic = min(max(metallic, 0.0), 1.0)
    level = float(np.mean(ks)) if ks is not None else (1.0 if highlight else 0.0)
    f0 = PRINCIPLED_F0_PER_SPECULAR * level
    base = spec.rho_d
    spec.rho_d = base * (1.0 - metallic) * (1.0 - f0)
    spec.rho_g = metallic * base + (1.0 - metallic) * f0
    if spec.has_texture and metallic > 0:
        # A metal reflects its base colour, which map_Kd varies per texel: bake the glossy tint.
        from ..textures import load_texture

        texels = load_texture(spec.texture_path, spec.texture_where)
        spec.glossy_texture = metallic * base * texels + (1.0 - metallic) * f0
        spec.rho_g = np.ones(3)
    spec.glossy_model = L.GlossyModel.GGX
    spec.alpha_x = spec.alpha_y = _ggx_alpha(roughness)


_OBJ_STUB_MTL = "__pic_materials__.mtl"


def _obj_text(text: str) -> str:
    """OBJ text as trimesh's reader needs it: one space after each keyword (it looks for
    "\\nv ", "\\nf ", "usemtl "), comments dropped. Both only where the file needs it, found by
    plain substring searches (a regex over a large file is slow)."""
    if "\t" in text or "\n " in text or "  " in text:
        text = re.sub(r"(?m)^[ \t]*(\S+)[ \t]+", r"\1 ", text)
    at = text.find("#")
    while at >= 0:
        if at > 0 and text[at - 1] != "\n":  # a comment after a statement: drop every comment
            return re.sub(r"#[^\n]*", "", text)
        end = text.find("\n", at)  # a whole comment line (trimesh skips those): go on after it
        at = text.find("#", end) if end >= 0 else -1
    return text


def _statements(text: str, keyword: str) -> list[str]:
    """The rest of every line that starts with ``keyword`` and a space (substring search)."""
    out = []
    key = "\n" + keyword + " "
    at = text.find(key) if not text.startswith(keyword + " ") else -1
    if text.startswith(keyword + " "):
        end = text.find("\n")
        out.append(text[len(key) - 1:end if end >= 0 else len(text)].strip())
        at = text.find(key, max(end, 0))
    while at >= 0:
        end = text.find("\n", at + 1)
        out.append(text[at + len(key):end if end >= 0 else len(text)].strip())
        at = text.find(key, end) if end >= 0 else -1
    return out


class _StubResolver:
    """Hands trimesh's OBJ reader an MTL that names every ``usemtl`` material (and nothing else):
    trimesh then keeps each material's faces apart under its name, while the materials themselves
    are read from the file's own ``mtllib`` files by :func:`read_mtl`."""

    def __init__(self, names, base):
        self.text = "".join(f"newmtl {n}\n" for n in names) + "newmtl __pic_a__\nnewmtl __pic_b__\n"
        self.base = base

    def __getitem__(self, name):
        return self.get(name)

    def get(self, name):
        if name == _OBJ_STUB_MTL:
            return self.text.encode("utf-8")
        raise OSError(f"not available: {name}")

    def namespaced(self, namespace):
        return self


def load_obj(path: Path) -> MeshData:
    """Read a Wavefront OBJ (and the MTL files it names) as a triangle soup, through trimesh
    (``trimesh.load(..., process=False)``: geometry, per-corner normals and uvs) and its MTL
    reader (``read_mtl``); the MTL fields map to lobes by :func:`mtl_material`.

    Polygons are triangulated by trimesh; corners without ``vn`` get the face normal, corners
    without ``vt`` uv (0, 0). A missing ``mtllib`` or ``usemtl`` material is grey, with a warning.
    Unreadable files and non-finite vertex coordinates raise :class:`SceneError` naming the file.
    """
    import io

    import trimesh

    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8-sig", errors="replace")  # -sig: a byte-order mark is no text
    except OSError as exc:
        raise SceneError(f"{where}: cannot read {path}: {exc.strerror}") from None
    text = _obj_text(text.replace("\r\n", "\n").replace("\\\n", " "))

    # Materials: every mtllib file (several per line allowed), in order; the first definition wins.
    mtl_raw: dict[str, tuple[dict[str, object], Path]] = {}
    for rest in _statements(text, "mtllib"):
        candidates = [rest] if (path.parent / rest).is_file() else rest.split()
        for name in candidates:
            mtl_path = path.parent / name
            if not mtl_path.is_file():
                log.warning("%s: mtllib: file not found: %s; its materials become grey", where, name)
                continue
            for mat_name, raw in read_mtl(mtl_path).items():
                mtl_raw.setdefault(mat_name, (raw, mtl_path))
    used = list(dict.fromkeys(_statements(text, "usemtl")))

    if not (text.startswith("f ") or "\nf " in text):
        raise SceneError(f"{where}: geometry: no faces")
    try:
        with warnings.catch_warnings():  # trimesh's own numpy warnings (NaN uvs of faces without vt) are not ours
            warnings.simplefilter("ignore")
            loaded = trimesh.load(io.BytesIO(f"mtllib {_OBJ_STUB_MTL}\n{text}".encode("utf-8")), file_type="obj",
                                  resolver=_StubResolver(used, path.parent), process=False, force="scene",
                                  )
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types for broken files
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if isinstance(exc, IndexError):
            message = f"a face refers to a missing vertex, texture coordinate or normal ({message})"
        raise SceneError(f"{where}: cannot read OBJ: {message}") from None

    parts = []  # (first use in the file, material name or None, Trimesh)
    order = {name: i for i, name in enumerate(used)}
    for geom in loaded.geometry.values():
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        material = getattr(getattr(geom, "visual", None), "material", None)
        name = getattr(material, "name", None)
        name = name if name in order else None
        parts.append((order.get(name, -1), name, geom))
    if not parts:
        raise SceneError(f"{where}: geometry: no faces")
    parts.sort(key=lambda part: part[0])

    specs: list[MaterialSpec] = []
    spec_of: dict[str | None, int] = {}
    verts, norms, uvs, mats = [], [], [], []
    for _, name, geom in parts:
        vertices = np.asarray(geom.vertices, np.float64)
        faces = np.asarray(geom.faces, np.int64)
        if vertices.ndim != 2 or vertices.shape[1] != 3:  # trimesh cuts every vertex to the shortest v statement
            k, statement = _first_short_vertex(text)
            raise SceneError(f"{where}: vertices: vertex {k} ('v {statement}') has {len(statement.split())} "
                             "coordinates; expected x y z")
        if not np.all(np.isfinite(vertices)):
            raise SceneError(f"{where}: vertices: non-finite coordinates in vertex {_first_bad_vertex(text)}")
        check_coordinates(vertices, f"{where}: vertices")
        tri = vertices[faces]
        tri_n = face_normals(tri)
        if "vertex_normals" in geom._cache:  # normals from the file (trimesh caches those it read)
            file_n = np.asarray(geom.vertex_normals, np.float64)[faces]
            usable = np.all(np.isfinite(file_n), axis=2) & (np.linalg.norm(file_n, axis=2) > 0)
            tri_n[usable] = file_n[usable]
        uv = _obj_uvs(getattr(geom.visual, "uv", None), text, where)
        tri_uv = uv[faces] if uv is not None and len(uv) == len(vertices) else np.zeros(faces.shape + (2,))
        if name not in spec_of:
            spec_of[name] = len(specs)
            if name is None:
                specs.append(default_material())
            elif name in mtl_raw:
                raw, mtl_path = mtl_raw[name]
                specs.append(mtl_material(name, raw, mtl_path))
            else:
                log.warning("%s: usemtl %s: material not defined in any mtllib; using grey", where, name)
                specs.append(default_material(name))
        k = spec_of[name]
        spec = specs[k]
        if spec.uv_scale is not None or spec.uv_offset is not None:  # map_Kd -s / -o
            scale = spec.uv_scale if spec.uv_scale is not None else np.ones(2)
            offset = spec.uv_offset if spec.uv_offset is not None else np.zeros(2)
            tri_uv = tri_uv * scale + offset
        verts.append(tri)
        norms.append(tri_n)
        uvs.append(tri_uv)
        mats.append(np.full(len(faces), k, np.int64))
    return MeshData(np.concatenate(verts), np.concatenate(norms), np.concatenate(uvs), np.concatenate(mats), specs)


def _obj_uvs(uv, text: str, where: str) -> np.ndarray | None:
    """trimesh's uvs of an OBJ part as (n, 2): ``vt u`` alone means v = 0.  trimesh cuts every
    uv to the shortest ``vt`` statement, so a file that mixes ``vt u`` and ``vt u v`` cannot be
    read back exactly and is refused."""
    if uv is None:
        return None
    uv = np.asarray(uv, np.float64)
    uv = uv.reshape(len(uv), -1) if uv.ndim != 2 else uv
    if uv.shape[1] >= 2:
        return uv[:, :2]
    counts = [len(rest.split()) for rest in _statements(text, "vt")]
    if max(counts, default=1) > 1:
        k = next(i for i, n in enumerate(counts, start=1) if n < 2)
        raise SceneError(f"{where}: texture coordinates: vt {k} has only u while others have u v; give both "
                         "in every vt statement")
    return np.concatenate([uv[:, :1], np.zeros((len(uv), 1))], axis=1)


def _first_short_vertex(text: str) -> tuple[int, str]:
    """(1-based number, rest of the line) of the first ``v`` statement with fewer than three
    coordinates ((0, "") if none)."""
    for k, statement in enumerate(_statements(text, "v"), start=1):
        if len(statement.split()) < 3:
            return k, statement
    return 0, ""


def _first_bad_vertex(text: str) -> int:
    """1-based number of the first ``v`` statement with a non-finite coordinate (0 if none)."""
    for k, match in enumerate(re.finditer(r"(?m)^v (.*)$", text), start=1):
        try:
            if not all(math.isfinite(float(t)) for t in match.group(1).split()[:3]):
                return k
        except ValueError:
            return k
    return 0
