"""Mesh files: Wavefront OBJ + MTL and glTF 2.0 (.gltf/.glb), read through trimesh.

Both loaders return a :class:`MeshData`: a triangle soup with per-corner
normals and uvs, a local material index per triangle and a list of
:class:`MaterialSpec` (the lobe parameters of ``tracer.lobes``).  The mapping
from each file format's material model to our lobes is documented in
``assets/README.md``; in short:

* MTL written by Blender: read back as Blender's importer does (Kd base colour, Ns ->
  roughness 1 - sqrt(Ns / 1000), Ks specular level, Ka metallic for illum 3/5/8) into the
  glTF lobes below.  Other MTL: Kd -> rho_d, Ks + Ns -> Phong glossy, illum 3/5/8 -> a metal
  reflecting Ks (a mirror only for high or absent Ns, else GGX), illum 4/6/7/9 -> smooth
  dielectric (ior = Ni, tint = Tf), Ke -> emission, map_Kd -> diffuse texture (multiplied by
  Kd when given, -s/-o applied to the uvs).
* glTF metallic-roughness -> Lambert + GGX, alpha = roughness^2, metallic and base colour
  per texel (baked diffuse and glossy textures), emission texture per texel.

Files from the wild often break energy conservation; :func:`conserve_energy`
scales their lobes down by one common factor to a largest channel sum of 1 and logs a warning.
UVs use one convention: (0, 0) is the bottom-left of the image.
"""
from __future__ import annotations

import json
import logging
import math
import re
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import lobes as L
from .errors import SceneError
from .scene import check_coordinates

log = logging.getLogger("tracer.scene")

# Fresnel reflectance at normal incidence that glTF assumes for dielectrics.
GLTF_DIELECTRIC_F0 = 0.04
# GGX with alpha = 0 is a delta lobe the glossy sampler cannot represent.
GLTF_MIN_ALPHA = 1e-3


def _zeros3() -> np.ndarray:
    return np.zeros(3)


@dataclass
class MaterialSpec:
    """Lobe parameters of one material before it becomes a row of the material table."""

    name: str
    rho_d: np.ndarray = field(default_factory=_zeros3)  # multiplier of the texture when there is one
    rho_g: np.ndarray = field(default_factory=_zeros3)
    glossy_model: int = L.GlossyModel.NONE
    alpha_x: float = 0.1
    alpha_y: float = 0.1
    phong_n: float = 1.0
    rho_s: np.ndarray = field(default_factory=_zeros3)
    specular_model: int = L.SpecularModel.NONE
    ior: float = 1.5
    emission: np.ndarray = field(default_factory=_zeros3)
    two_sided: bool = False
    texture_path: Path | None = None  # an image file ...
    texture_image: np.ndarray | None = None  # ... or decoded linear texels (embedded in glTF)
    texture_where: str = ""  # file and field that named the texture, for errors
    glossy_texture: np.ndarray | None = None  # decoded linear texels multiplying rho_g (glTF metals)
    emission_texture: np.ndarray | None = None  # decoded linear texels multiplying the emission
    uv_scale: np.ndarray | None = None  # (2,) MTL map_Kd -s: the texture is read at uv * scale + offset
    uv_offset: np.ndarray | None = None  # (2,) MTL map_Kd -o

    @property
    def has_texture(self) -> bool:
        return self.texture_path is not None or self.texture_image is not None

    def row(self, texture_index: int, glossy_index: int = -1, emission_index: int = -1) -> np.ndarray:
        """This material as one row of the (M, lobes.N_COLS) material table.

        The indices are those of the diffuse, glossy and emission textures in the scene's
        texture table (-1: none).
        """
        r = np.zeros(L.N_COLS)
        r[L.RHO_D:L.RHO_D + 3] = self.rho_d
        has_glossy = self.glossy_model != L.GlossyModel.NONE and np.any(self.rho_g > 0)
        has_specular = self.specular_model != L.SpecularModel.NONE and np.any(self.rho_s > 0)
        if has_glossy:
            r[L.RHO_G:L.RHO_G + 3] = self.rho_g
        if has_specular:
            r[L.RHO_S:L.RHO_S + 3] = self.rho_s
        r[L.EMIT:L.EMIT + 3] = self.emission
        r[L.GLOSSY_MODEL] = float(self.glossy_model) if has_glossy else 0.0
        r[L.ALPHA_X] = self.alpha_x
        r[L.ALPHA_Y] = self.alpha_y
        r[L.PHONG_N] = self.phong_n
        r[L.SPECULAR_MODEL] = float(self.specular_model) if has_specular else 0.0
        r[L.IOR] = self.ior
        r[L.TWO_SIDED_EMIT] = 1.0 if self.two_sided else 0.0
        r[L.TEX_D] = float(texture_index)
        r[L.TEX_G] = float(glossy_index + 1) if has_glossy else 0.0  # TEX_G and TEX_E count from 1
        r[L.TEX_E] = float(emission_index + 1)
        return r


@dataclass
class MeshData:
    """A triangle soup (T triangles) with local materials."""

    vertices: np.ndarray  # (T, 3, 3) float64
    normals: np.ndarray  # (T, 3, 3) float64 per-corner shading normals
    uvs: np.ndarray  # (T, 3, 2) float64, (0, 0) = bottom-left of the image
    material: np.ndarray  # (T,) int64 index into ``materials``
    materials: list[MaterialSpec]


def face_normals(vertices: np.ndarray) -> np.ndarray:
    """(T, 3, 3) per-corner copies of each triangle's winding-order unit normal (zero if degenerate)."""
    cross = np.cross(vertices[:, 1] - vertices[:, 0], vertices[:, 2] - vertices[:, 0])
    length = np.linalg.norm(cross, axis=1, keepdims=True)
    unit = np.divide(cross, length, out=np.zeros_like(cross), where=length > 0)
    return np.repeat(unit[:, None, :], 3, axis=1)


def conserve_energy(spec: MaterialSpec, where: str) -> MaterialSpec:
    """Scale rho_d, rho_g and rho_s down by one common factor so that their sum is at most 1
    in every channel, with a warning.

    One factor for all lobes and channels keeps the material's hue and the balance of its
    lobes (a per-channel clamp would turn a grey highlight on red plastic cyan).  Reflectances
    that a texture multiplies are checked with its largest texel (per texel where the diffuse
    and glossy textures share one grid; an image file not yet read counts as 1).  For files
    from the wild (MTL, glTF) only; scene files must be right to begin with.
    """
    diffuse = spec.rho_d * (spec.texture_image if spec.texture_image is not None else 1.0)
    glossy = spec.rho_g * (spec.glossy_texture if spec.glossy_texture is not None else 1.0)
    if np.shape(diffuse) == np.shape(glossy):  # per texel (or untextured)
        total = (diffuse + glossy).reshape(-1, 3).max(axis=0) + spec.rho_s
    else:
        total = diffuse.reshape(-1, 3).max(axis=0) + glossy.reshape(-1, 3).max(axis=0) + spec.rho_s
    peak = float(np.max(total))
    if peak <= 1.0:
        return spec
    scale = 1.0 / peak
    log.warning("%s: material %s: rho_d + rho_g + rho_s = %s exceeds 1; every lobe scaled down by one factor, %.4g",
                where, spec.name, np.array2string(total, precision=4), scale)
    spec.rho_d = spec.rho_d * scale
    spec.rho_g = spec.rho_g * scale
    spec.rho_s = spec.rho_s * scale
    return spec


def default_material(name: str = "default") -> MaterialSpec:
    """Grey Lambertian used where a mesh names no (known) material."""
    return MaterialSpec(name=name, rho_d=np.full(3, 0.5))


# ---------------------------------------------------------------------- OBJ / MTL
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
        from .textures import load_texture

        texels = load_texture(spec.texture_path, spec.texture_where)
        spec.glossy_texture = metallic * base * texels + (1.0 - metallic) * f0
        spec.rho_g = np.ones(3)
    spec.glossy_model = L.GlossyModel.GGX
    spec.alpha_x = spec.alpha_y = _ggx_alpha(roughness)


_OBJ_STUB_MTL = "__pic_materials__.mtl"


def _obj_text(text: str) -> str:
    """OBJ text as trimesh's reader needs it: one space after each keyword (it looks for
    "\\nv ", "\\nf ", "usemtl "), comments dropped. Both only where the file needs it, found by
    plain substring searches (a regex over a 50 MB file costs a second)."""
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


# ---------------------------------------------------------------------- glTF
def _gltf_factor(value, count: int, default: float) -> np.ndarray:
    """A trimesh PBR factor as float64; trimesh stores colours as uint8 0..255."""
    if value is None:
        return np.full(count, default)
    arr = np.asarray(value).reshape(-1)
    if arr.dtype == np.uint8:
        return arr[:count].astype(np.float64) / 255.0
    return arr[:count].astype(np.float64)


# glTF's texture-info fields of a metallic-roughness material and where they live.
_GLTF_TEXTURES = (("baseColorTexture", True), ("metallicRoughnessTexture", True),
                  ("emissiveTexture", False), ("normalTexture", False), ("occlusionTexture", False))
# Material extensions applied here; any other is named in a warning.
_GLTF_APPLIED_EXTENSIONS = {"KHR_materials_emissive_strength"}
# Roughness texels spread over more than this (about two 8-bit steps) count as varying.
GLTF_ROUGHNESS_SPREAD = 2.0 / 255.0


def _gltf_json_factor(doc: dict, key: str, count: int, default: float, where: str) -> np.ndarray | None:
    """A factor straight from the file's JSON (exact, unlike trimesh's 8-bit colours); None if absent."""
    if key not in doc:
        return None
    value = np.asarray(doc[key], dtype=np.float64).reshape(-1) if isinstance(doc[key], (list, int, float)) \
        else None
    if value is None or value.size < count:
        raise SceneError(f"{where}.{key}: expected {count} numbers, got {doc[key]!r}")
    return value[:count]


def _gltf_checks(header: dict, where: str, name: str) -> float:
    """Warnings for what the loader cannot apply; returns KHR_materials_emissive_strength (default 1)."""
    pbr = header.get("pbrMetallicRoughness", {}) or {}
    for key, in_pbr in _GLTF_TEXTURES:
        info = (pbr if in_pbr else header).get(key)
        if not isinstance(info, dict):
            continue
        if info.get("texCoord", 0) != 0:
            log.warning("%s (%s).%s: texCoord %s is not supported; TEXCOORD_0 is used", where, name, key,
                        info["texCoord"])
        if "KHR_texture_transform" in (info.get("extensions") or {}):
            log.warning("%s (%s).%s: KHR_texture_transform is not supported; ignored", where, name, key)
    extensions = header.get("extensions") or {}
    unknown = sorted(set(extensions) - _GLTF_APPLIED_EXTENSIONS)
    if unknown:
        log.warning("%s (%s): extension%s %s not supported; ignored", where, name, "s" if len(unknown) > 1 else "",
                    ", ".join(unknown))
    strength = (extensions.get("KHR_materials_emissive_strength") or {}).get("emissiveStrength", 1.0)
    try:
        strength = float(strength)
    except (TypeError, ValueError):
        strength = math.nan
    if not math.isfinite(strength) or strength < 0:
        raise SceneError(f"{where}.extensions.KHR_materials_emissive_strength.emissiveStrength: "
                         f"invalid value {strength}")
    return strength


def gltf_material(material, index: int, path: Path, header: dict | None = None) -> MaterialSpec:
    """Map a glTF metallic-roughness material to Lambert + GGX (assets/README.md, 'glTF').

    ``material`` is trimesh's (for the decoded images), ``header`` the material's own JSON
    object (for exact factors and the extensions trimesh drops).  Metallic and the base colour
    are applied per texel: the diffuse texture is baked to base (1 - metallic) (1 - F0) and the
    glossy-reflectance texture to metallic base + (1 - metallic) F0.  Roughness is one GGX alpha
    per material: the median of the texture's roughness, with a warning when it varies.  The
    emission texture is kept per texel (times emissiveFactor and KHR_materials_emissive_strength).
    """
    from trimesh.visual.material import PBRMaterial

    from .textures import image_to_linear, image_values, resample

    if header is None:  # not one of the file's materials (trimesh's own for a primitive without one)
        name = getattr(material, "name", None) or "default"
    else:  # the file's name; an unnamed material is known by its index (trimesh's name is the loader's tag)
        name = header.get("name") if isinstance(header.get("name"), str) and header["name"] else f"materials[{index}]"
    header = header or {}
    where = f"{path}: materials[{index}]"
    spec = MaterialSpec(name=name)
    if not isinstance(material, PBRMaterial):
        material = material.to_pbr() if hasattr(material, "to_pbr") else None
    if material is None:
        return default_material(name)
    pbr = header.get("pbrMetallicRoughness", {}) or {}
    pwhere = f"{where}.pbrMetallicRoughness"
    base = _gltf_json_factor(pbr, "baseColorFactor", 3, 1.0, pwhere)
    base = base if base is not None else _gltf_factor(material.baseColorFactor, 3, 1.0)
    metallic = _gltf_json_factor(pbr, "metallicFactor", 1, 1.0, pwhere)
    metallic = float(metallic[0]) if metallic is not None else \
        float(material.metallicFactor) if material.metallicFactor is not None else 1.0
    roughness = _gltf_json_factor(pbr, "roughnessFactor", 1, 1.0, pwhere)
    roughness = float(roughness[0]) if roughness is not None else \
        float(material.roughnessFactor) if material.roughnessFactor is not None else 1.0
    for label, value in (("metallicFactor", metallic), ("roughnessFactor", roughness)):
        if not math.isfinite(value) or not 0.0 <= value <= 1.0:
            raise SceneError(f"{where}.{label}: {value} outside [0, 1]")
    if not np.all(np.isfinite(base)) or np.any(base < 0):
        raise SceneError(f"{where}.baseColorFactor: invalid value {base.tolist()}")
    strength = _gltf_checks(header, where, name)

    base_texels = image_to_linear(material.baseColorTexture) if material.baseColorTexture is not None else None
    mr_image = getattr(material, "metallicRoughnessTexture", None)
    f0 = GLTF_DIELECTRIC_F0
    # Fresnel-free lobe weights: the dielectric base reflects F0 glossily and the rest diffusely;
    # metal reflects its base colour glossily.  rho_d + rho_g <= 1 whenever base <= 1.
    if mr_image is None:
        spec.rho_d = base * (1.0 - metallic) * (1.0 - f0)
        if base_texels is not None:
            spec.texture_image = base_texels
            spec.texture_where = f"{where}.baseColorTexture"
        if base_texels is not None and metallic > 0.0:
            spec.glossy_texture = metallic * base * base_texels + (1.0 - metallic) * f0
            spec.rho_g = np.ones(3)
        else:
            spec.rho_g = metallic * base + (1.0 - metallic) * f0
        alpha_roughness = roughness
    else:
        mr = image_values(mr_image)  # linear data: G = roughness, B = metallic
        if base_texels is not None:  # one grid for both, the finer of the two in each direction
            h = max(mr.shape[0], base_texels.shape[0])
            w = max(mr.shape[1], base_texels.shape[1])
            mr, colour = resample(mr, h, w), resample(base_texels, h, w) * base
        else:
            colour = np.broadcast_to(base, mr.shape)
        metal = (metallic * mr[..., 2])[..., None]
        spec.texture_image = colour * (1.0 - metal) * (1.0 - f0)
        spec.texture_where = f"{where}.baseColorTexture"
        spec.rho_d = np.ones(3)
        spec.glossy_texture = metal * colour + (1.0 - metal) * f0
        spec.rho_g = np.ones(3)
        rough = roughness * mr[..., 1]
        alpha_roughness = float(np.median(rough))
        if np.ptp(rough) > GLTF_ROUGHNESS_SPREAD:
            log.warning("%s (%s).pbrMetallicRoughness.metallicRoughnessTexture: roughness varies from %.3g "
                        "to %.3g; one GGX alpha for the whole material, from the median roughness %.3g",
                        where, name, float(rough.min()), float(rough.max()), alpha_roughness)
    spec.glossy_model = L.GlossyModel.GGX
    spec.alpha_x = spec.alpha_y = max(alpha_roughness * alpha_roughness, GLTF_MIN_ALPHA)

    emission = _gltf_json_factor(header, "emissiveFactor", 3, 0.0, where)
    emission = emission if emission is not None else _gltf_factor(material.emissiveFactor, 3, 0.0)
    if not np.all(np.isfinite(emission)) or np.any(emission < 0):
        raise SceneError(f"{where}.emissiveFactor: invalid value {emission.tolist()}")
    spec.emission = emission * strength
    if getattr(material, "emissiveTexture", None) is not None and np.any(spec.emission > 0):
        spec.emission_texture = image_to_linear(material.emissiveTexture)
    spec.two_sided = bool(header.get("doubleSided", getattr(material, "doubleSided", False)))
    return conserve_energy(spec, str(path))


_GLB_MAGIC = b"glTF"
_GLB_JSON = 0x4E4F534A
_MATERIAL_TAG = "__tracer_material_{}__"
_MESH_TAG = "__tracer_mesh_{}__"
_MESH_TAG_PATTERN = re.compile(r"__tracer_mesh_(\d+)__(?:_(\d+))?$")

# glTF 2.0 accessor component types and element types; indices must be unsigned integers.
_GLTF_COMPONENT_TYPES = {5120: "BYTE", 5121: "UNSIGNED_BYTE", 5122: "SHORT", 5123: "UNSIGNED_SHORT",
                         5125: "UNSIGNED_INT", 5126: "FLOAT"}
_GLTF_INDEX_TYPES = (5121, 5123, 5125)
_GLTF_ELEMENT_TYPES = ("SCALAR", "VEC2", "VEC3", "VEC4", "MAT2", "MAT3", "MAT4")
# Primitive modes trimesh reads (points, lines, triangles, strips), each under its own name.
_GLTF_READ_MODES = (0, 1, 4, 5)
# A node's 3x3 part is singular when |det| is at most this fraction of the product of its
# column lengths (Hadamard's bound: 1 for a rotation times any scale).
GLTF_SINGULAR_RATIO = 1e-12


def _json_numbers(value, count: int) -> np.ndarray | None:
    """``value`` as ``count`` finite float64 numbers, or None when it is anything else."""
    if not isinstance(value, list) or len(value) != count or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        return None
    numbers = np.array(value, np.float64)
    return numbers if np.all(np.isfinite(numbers)) else None


def _singular(linear: np.ndarray) -> bool:
    """Whether a 3x3 matrix collapses space (relative to its size, see GLTF_SINGULAR_RATIO)."""
    if not np.all(np.isfinite(linear)):
        return True
    columns = np.linalg.norm(linear, axis=0)
    if not np.all(columns > 0) or not np.all(np.isfinite(columns)):
        return True
    return abs(float(np.linalg.det(linear / columns))) <= GLTF_SINGULAR_RATIO


def _gltf_index(value, length: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < length


def _validate_gltf_accessors(doc: dict, where: str) -> list[dict]:
    accessors = doc.get("accessors", [])
    if not isinstance(accessors, list) or not all(isinstance(a, dict) for a in accessors):
        raise SceneError(f"{where}: accessors: expected an array of objects")
    for i, accessor in enumerate(accessors):
        at = f"{where}: accessors[{i}]"
        count = accessor.get("count")
        if not isinstance(count, int) or isinstance(count, bool) or count < 1:
            raise SceneError(f"{at}.count: expected an integer >= 1, got {count!r}")
        if accessor.get("componentType") not in _GLTF_COMPONENT_TYPES:
            raise SceneError(f"{at}.componentType: unknown component type {accessor.get('componentType')!r}")
        if accessor.get("type") not in _GLTF_ELEMENT_TYPES:
            raise SceneError(f"{at}.type: unknown type {accessor.get('type')!r}")
    return accessors


def _validate_gltf_meshes(doc: dict, accessors: list[dict], where: str) -> None:
    meshes = doc.get("meshes", [])
    if not isinstance(meshes, list) or not all(isinstance(m, dict) for m in meshes):
        raise SceneError(f"{where}: meshes: expected an array of objects")
    for i, mesh in enumerate(meshes):
        primitives = mesh.get("primitives")
        if not isinstance(primitives, list) or not all(isinstance(p, dict) for p in primitives):
            raise SceneError(f"{where}: meshes[{i}].primitives: expected an array of objects")
        for j, primitive in enumerate(primitives):
            at = f"{where}: meshes[{i}].primitives[{j}]"
            attributes = primitive.get("attributes")
            if not isinstance(attributes, dict) or "POSITION" not in attributes:
                raise SceneError(f"{at}.attributes: no POSITION")
            for name, index in attributes.items():
                if not _gltf_index(index, len(accessors)):
                    raise SceneError(f"{at}.attributes.{name}: accessor {index!r} does not exist "
                                     f"({len(accessors)} accessors)")
            count = accessors[attributes["POSITION"]]["count"]
            for name, index in attributes.items():
                if accessors[index]["count"] != count:
                    raise SceneError(f"{at}.attributes.{name}: accessor {index} has {accessors[index]['count']} "
                                     f"elements, POSITION has {count} (they must agree)")
            if "indices" not in primitive:
                continue
            index = primitive["indices"]
            if not _gltf_index(index, len(accessors)):
                raise SceneError(f"{at}.indices: accessor {index!r} does not exist ({len(accessors)} accessors)")
            accessor = accessors[index]
            if accessor["componentType"] not in _GLTF_INDEX_TYPES or accessor["type"] != "SCALAR":
                raise SceneError(f"{at}.indices: accessor {index} holds {accessor['type']} of "
                                 f"{_GLTF_COMPONENT_TYPES[accessor['componentType']]}; indices must be SCALAR "
                                 "UNSIGNED_BYTE, UNSIGNED_SHORT or UNSIGNED_INT")


def _validate_gltf_nodes(doc: dict, where: str) -> None:
    """The node hierarchy is a forest (glTF: each node has at most one parent, no cycles), and
    every node above a mesh has a finite, invertible transform."""
    nodes = doc.get("nodes", [])
    if not isinstance(nodes, list) or not all(isinstance(n, dict) for n in nodes):
        raise SceneError(f"{where}: nodes: expected an array of objects")
    parent: dict[int, int] = {}
    for i, node in enumerate(nodes):
        children = node.get("children", [])
        if not isinstance(children, list) or not all(_gltf_index(c, len(nodes)) for c in children):
            raise SceneError(f"{where}: nodes[{i}].children: expected indices of nodes (0 to {len(nodes) - 1}), "
                             f"got {children!r}")
        for child in children:
            if child in parent or child == i:
                other = parent.get(child, i)
                raise SceneError(f"{where}: nodes[{i}].children: node {child} already is a child of node {other} "
                                 "(glTF nodes form trees: one parent each, no cycles)")
            parent[child] = i
    for i in range(len(nodes)):  # a cycle of parents never reaches a root
        seen, k = {i}, i
        while k in parent:
            k = parent[k]
            if k in seen:
                raise SceneError(f"{where}: nodes[{k}].children: the node hierarchy has a cycle through node {k}")
            seen.add(k)
    for s, scene in enumerate(doc.get("scenes", []) if isinstance(doc.get("scenes"), list) else []):
        roots = scene.get("nodes", []) if isinstance(scene, dict) else None
        if not isinstance(roots, list) or not all(_gltf_index(r, len(nodes)) for r in roots):
            raise SceneError(f"{where}: scenes[{s}].nodes: expected indices of nodes, got {roots!r}")
    above_mesh = set()
    for i, node in enumerate(nodes):
        if "mesh" in node:
            k = i
            above_mesh.add(k)
            while k in parent:
                k = parent[k]
                above_mesh.add(k)
    for i in sorted(above_mesh):
        _validate_gltf_transform(nodes[i], f"{where}: nodes[{i}]")


def _validate_gltf_transform(node: dict, where: str) -> None:
    for key, count in (("matrix", 16), ("translation", 3), ("rotation", 4), ("scale", 3)):
        if key in node and _json_numbers(node[key], count) is None:
            raise SceneError(f"{where}.{key}: expected {count} finite numbers, got {node[key]!r}")
    if "matrix" in node and _singular(np.array(node["matrix"], np.float64).reshape(4, 4).T[:3, :3]):
        raise SceneError(f"{where}.matrix: {node['matrix']} is singular: it collapses the node's meshes")
    if "scale" in node and np.any(np.array(node["scale"], np.float64) == 0):
        raise SceneError(f"{where}.scale: {node['scale']} has a zero factor: it collapses the node's meshes")
    if "rotation" in node and not np.any(np.array(node["rotation"], np.float64)):
        raise SceneError(f"{where}.rotation: [0, 0, 0, 0] is no rotation (a unit quaternion x, y, z, w)")


def _validate_gltf(doc: dict, where: str) -> None:
    """Refuse what trimesh would read wrongly or fail on deep inside (one line naming the field)."""
    if not isinstance(doc, dict):
        raise SceneError(f"{where}: cannot read glTF: the JSON document is not an object")
    accessors = _validate_gltf_accessors(doc, where)
    _validate_gltf_meshes(doc, accessors, where)
    _validate_gltf_nodes(doc, where)


def _check_gltf_indices(faces: np.ndarray, vertex_count: int, where: str) -> None:
    if faces.size and (faces.min() < 0 or faces.max() >= vertex_count):
        bad = int(faces.max()) if faces.max() >= vertex_count else int(faces.min())
        raise SceneError(f"{where}: vertex index {bad} out of range (the primitive has {vertex_count} vertices)")


def _gltf_mesh_label(doc: dict, geometry_name: str) -> str:
    """``meshes[i].primitives[j] (name)`` of a trimesh geometry name from the tagged copy."""
    match = _MESH_TAG_PATTERN.match(str(geometry_name))
    if match is None:
        return f"mesh {geometry_name}"
    i, k = int(match.group(1)), int(match.group(2) or 0)
    mesh = doc["meshes"][i]
    read = [j for j, p in enumerate(mesh["primitives"]) if p.get("mode", 4) in _GLTF_READ_MODES]
    label = f"meshes[{i}].primitives[{read[k]}]" if k < len(read) else f"meshes[{i}]"
    return f"{label} ({mesh['name']})" if isinstance(mesh.get("name"), str) and mesh["name"] else label


def _gltf_header(path: Path, data: bytes) -> tuple[dict, bytes | None]:
    """The JSON document of a .gltf/.glb file and, for .glb, the bytes after its JSON chunk."""
    where = str(path)
    try:
        if data[:4] == _GLB_MAGIC:
            version, total = struct.unpack_from("<II", data, 4)
            length, kind = struct.unpack_from("<II", data, 12)
            if kind != _GLB_JSON:
                raise ValueError("first chunk is not JSON")
            return json.loads(data[20:20 + length].decode("utf-8")), data[20 + length:]
        return json.loads(data.decode("utf-8")), None
    except (ValueError, struct.error, UnicodeDecodeError) as exc:
        raise SceneError(f"{where}: cannot read glTF: {exc}") from None


def _tagged_copy(doc: dict, rest: bytes | None) -> bytes:
    """The file with every material and mesh renamed to a tag of its index, so that trimesh's
    material and geometry objects can be matched to the JSON objects exactly (names may be
    missing or repeated)."""
    doc = dict(doc)
    doc["materials"] = [dict(m, name=_MATERIAL_TAG.format(i)) for i, m in enumerate(doc.get("materials", []))]
    doc["meshes"] = [dict(m, name=_MESH_TAG.format(i)) for i, m in enumerate(doc.get("meshes", []))]
    text = json.dumps(doc).encode("utf-8")
    if rest is None:
        return text
    text += b" " * (-len(text) % 4)
    return (_GLB_MAGIC + struct.pack("<II", 2, 12 + 8 + len(text) + len(rest))
            + struct.pack("<II", len(text), _GLB_JSON) + text + rest)


def load_gltf(path: Path) -> MeshData:
    """Read a .gltf or .glb file (all scene nodes, transforms applied) as a triangle soup."""
    import io

    import trimesh
    from trimesh.resolvers import FilePathResolver

    path = Path(path)
    where = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SceneError(f"{where}: cannot read {path}: {exc.strerror}") from None
    doc, rest = _gltf_header(path, data)
    _validate_gltf(doc, where)
    header_materials = doc.get("materials", []) if isinstance(doc.get("materials"), list) else []
    try:
        loaded = trimesh.load(io.BytesIO(_tagged_copy(doc, rest)), file_type="glb" if rest is not None else "gltf",
                              resolver=FilePathResolver(str(path)), force="scene", process=False)
    except Exception as exc:  # trimesh raises many types for broken files
        raise SceneError(f"{where}: cannot read glTF: {exc}") from None
    verts_parts, normal_parts, uv_parts, mat_parts = [], [], [], []
    specs: list[MaterialSpec] = []
    spec_of: dict[object, int] = {}
    for node in loaded.graph.nodes_geometry:
        transform, geom_name = loaded.graph[node]
        geom = loaded.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            log.warning("%s: node %s holds no triangles; skipped", where, node)
            continue
        mesh_label = _gltf_mesh_label(doc, geom_name)
        vertices = np.asarray(geom.vertices, dtype=np.float64)
        faces = np.asarray(geom.faces, dtype=np.int64)
        if not np.all(np.isfinite(vertices)):
            raise SceneError(f"{where}: vertices: non-finite coordinates in {mesh_label}")
        _check_gltf_indices(faces, len(vertices), f"{where}: {mesh_label}.indices")
        # Normals only when the file has them ("vertex_normals" cached at load); else face normals.
        file_normals = np.asarray(geom.vertex_normals, dtype=np.float64) if "vertex_normals" in geom._cache else None
        m = np.asarray(transform, dtype=np.float64)
        if _singular(m[:3, :3]):  # each node's own transform was checked; their product may still under/overflow
            raise SceneError(f"{where}: node {node}: its transform, times those of the nodes above it, is "
                             f"singular or not finite: it collapses {mesh_label}")
        with np.errstate(over="ignore", invalid="ignore"):  # refused just below
            world = vertices @ m[:3, :3].T + m[:3, 3]
        check_coordinates(world, f"{where}: node {node}: {mesh_label} after the node transforms")
        tri = world[faces]
        if file_normals is not None:
            normal_matrix = np.linalg.inv(m[:3, :3]).T
            normals = file_normals @ normal_matrix.T
            length = np.linalg.norm(normals, axis=1, keepdims=True)  # unit again after a scaling node
            tri_n = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)[faces]
        else:
            tri_n = face_normals(tri)
        uv = getattr(geom.visual, "uv", None)
        # trimesh already flips glTF's top-left uv origin to the bottom-left one the kernels use.
        tri_uv = np.asarray(uv, dtype=np.float64)[faces] if uv is not None and len(uv) == len(vertices) \
            else np.zeros(faces.shape + (2,))
        if np.linalg.det(m[:3, :3]) < 0:  # a mirroring node flips the winding; restore it
            tri, tri_n, tri_uv = tri[:, ::-1], tri_n[:, ::-1], tri_uv[:, ::-1]
        material = getattr(geom.visual, "material", None)
        tag = getattr(material, "name", None)
        index = next((i for i in range(len(header_materials)) if tag == _MATERIAL_TAG.format(i)), None)
        key = ("json", index) if index is not None else id(material)
        if key not in spec_of:
            spec_of[key] = len(specs)
            if material is None:
                specs.append(default_material())
            elif index is not None:
                specs.append(gltf_material(material, index, path, header_materials[index]))
            else:
                specs.append(gltf_material(material, len(specs), path))
        verts_parts.append(tri)
        normal_parts.append(tri_n)
        uv_parts.append(tri_uv)
        mat_parts.append(np.full(len(faces), spec_of[key], dtype=np.int64))
    if not verts_parts:
        raise SceneError(f"{where}: geometry: no triangles")
    return MeshData(np.concatenate(verts_parts), np.concatenate(normal_parts), np.concatenate(uv_parts),
                    np.concatenate(mat_parts), specs)


def load_mesh(path: Path, where: str) -> MeshData:
    """Load an .obj, .gltf or .glb file; ``where`` names the referring file and field for errors."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{where}: file not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".obj":
        return load_obj(path)
    if suffix in (".gltf", ".glb"):
        return load_gltf(path)
    raise SceneError(f"{where}: unsupported mesh format {path.suffix!r} (expected .obj, .gltf or .glb)")
