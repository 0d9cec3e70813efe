"""Scene files (TOML) and bare meshes -> :class:`tracer.scene.Scene`.

The format is documented in ``assets/README.md``.  Every user error raises
:class:`SceneError` with one line naming the file and the field; recoverable
problems of files from the wild (degenerate triangles, MTL/glTF reflectance
sums above 1) are logged as warnings on the ``tracer.scene`` logger.
"""
from __future__ import annotations

import logging
import math
import tomllib
from pathlib import Path

import numpy as np

from . import lobes as L
from .environment import Environment, default_sky
from .errors import SceneError
from .meshes import MaterialSpec, MeshData, face_normals, load_mesh
from .framing import AUTO_VIEW, auto_view
from .framing import describe as framing_description
from .scene import MAX_COORDINATE, MAX_PIXELS, Scene, View, check_coordinates, degenerate_triangles
from .textures import TextureTable

log = logging.getLogger("tracer.scene")

ASSETS = Path(__file__).resolve().parents[1] / "assets"
SCENES = ASSETS / "scenes"
MESH_SUFFIXES = (".obj", ".gltf", ".glb")
DEFAULT_RESOLUTION = (512, 512)
CYLINDER_SEGMENTS = 16
# Four triangles per segment: 10000 segments are 40000 triangles (about 8 MB of geometry), and
# the polygon then differs from the circle by under 5e-8 of the radius.
CYLINDER_MAX_SEGMENTS = 10000

TOP_LEVEL_FIELDS = {"name", "metric", "environment", "environment_map", "resolution", "materials", "meshes",
                    "quads", "boxes", "cylinders", "views"}
ENV_MAP_FIELDS = {"path", "scale", "rotate"}
MATERIAL_FIELDS = {"rho_d", "diffuse_texture", "glossy", "specular", "emission", "two_sided"}
GLOSSY_FIELDS = {"ward": {"model", "rho", "alpha", "alpha_x", "alpha_y"},
                 "ggx": {"model", "rho", "alpha", "alpha_x", "alpha_y"},
                 "phong": {"model", "rho", "n"}}
GLOSSY_MODELS = {"ward": L.GlossyModel.WARD, "phong": L.GlossyModel.PHONG, "ggx": L.GlossyModel.GGX}
SPECULAR_FIELDS = {"mirror": {"model", "rho"}, "dielectric": {"model", "rho", "ior"}}
SPECULAR_MODELS = {"mirror": L.SpecularModel.MIRROR, "dielectric": L.SpecularModel.DIELECTRIC}
VIEW_FIELDS = {"eye", "look_at", "up", "fov", "resolution"}
TRANSFORM_FIELDS = {"translate", "scale", "rotate"}
MESH_FIELDS = {"path", "material", "transform"}
QUAD_FIELDS = {"corners", "material", "uv_scale"}
BOX_FIELDS = {"centre", "size", "rotate", "material", "uv_scale"}
CYLINDER_FIELDS = {"base", "top", "radius", "material", "segments", "caps"}
# Allow for decimal rounding in hand-written files, nothing more.
ENERGY_TOLERANCE = 1e-9


# ---------------------------------------------------------------------- public helpers
def list_scenes() -> list[str]:
    """Names of the shipped scenes (``assets/scenes/<name>.toml``)."""
    return sorted(p.stem for p in SCENES.glob("*.toml"))


def parse_vec3(text: str, what: str) -> np.ndarray:
    """Parse an ``"x,y,z"`` command-line string; ``what`` names the option in errors."""
    parts = str(text).replace(" ", "").split(",")
    try:
        values = np.array([float(p) for p in parts], dtype=np.float64)
    except ValueError:
        raise SceneError(f"{what}: expected three comma-separated numbers, got {text!r}") from None
    if values.shape != (3,):
        raise SceneError(f"{what}: expected three comma-separated numbers, got {text!r}")
    if not np.all(np.isfinite(values)):
        raise SceneError(f"{what}: non-finite value in {text!r}")
    return values


def rotation_matrix(degrees: np.ndarray) -> np.ndarray:
    """Rotation about x, then y, then z (degrees): R = Rz @ Ry @ Rx."""
    ax, ay, az = np.radians(np.asarray(degrees, dtype=np.float64))
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), math.cos(az), math.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def validate_view(view: View, where: str) -> View:
    """Check a view's camera; ``where`` is the file and field prefix for errors."""
    eye = _vec3(view.eye, f"{where}.eye")
    look_at = _vec3(view.look_at, f"{where}.look_at")
    up = _vec3(view.up, f"{where}.up")
    direction = look_at - eye
    if np.linalg.norm(direction) <= 0:
        raise SceneError(f"{where}.look_at: equals eye {eye.tolist()}")
    if np.linalg.norm(np.cross(direction, up)) <= 1e-9 * np.linalg.norm(direction) * np.linalg.norm(up):
        raise SceneError(f"{where}.up: parallel to the view direction (or zero)")
    fov = _number(view.fov_deg, f"{where}.fov")
    if not 0.0 < fov < 180.0:
        raise SceneError(f"{where}.fov: {fov:g} outside (0, 180) degrees")
    width, height = _resolution((view.width, view.height), f"{where}.resolution")
    return View(view.name, eye, look_at, up, fov, width, height)


# ---------------------------------------------------------------------- field checks
def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _number(value, where: str, *, minimum: float | None = None, positive: bool = False) -> float:
    if not _is_number(value):
        raise SceneError(f"{where}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise SceneError(f"{where}: non-finite value {x}")
    if positive and x <= 0:
        raise SceneError(f"{where}: must be positive, got {x:g}")
    if minimum is not None and x < minimum:
        raise SceneError(f"{where}: negative value {x:g}" if minimum == 0 else f"{where}: {x:g} below {minimum:g}")
    return x


def _vec3(value, where: str) -> np.ndarray:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise SceneError(f"{where}: expected three numbers [x, y, z], got {value!r}")
    return np.array([_number(v, where) for v in value], dtype=np.float64)


def _rgb(value, where: str) -> np.ndarray:
    """A non-negative RGB triple; a single number means grey."""
    if _is_number(value):
        value = [value] * 3
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise SceneError(f"{where}: expected an RGB triple [r, g, b] or one number, got {value!r}")
    return np.array([_number(v, where, minimum=0.0) for v in value], dtype=np.float64)


def _resolution(value, where: str) -> tuple[int, int]:
    if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(
            isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in value):
        raise SceneError(f"{where}: expected [width, height] integers, got {value!r}")
    width, height = int(value[0]), int(value[1])
    if width <= 0 or height <= 0:
        raise SceneError(f"{where}: must be positive, got {width}x{height}")
    if width * height > MAX_PIXELS:
        raise SceneError(f"{where}: {width}x{height} is {width * height:,} pixels, above the limit of "
                         f"{MAX_PIXELS:,} (8192x8192)")
    return width, height


def _table(value, where: str) -> dict:
    if not isinstance(value, dict):
        raise SceneError(f"{where}: expected a table, got {value!r}")
    return value


def _array_of_tables(value, where: str) -> list[dict]:
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise SceneError(f"{where}: expected an array of tables ([[{where.rsplit(': ', 1)[-1]}]])")
    return value


def _check_fields(table: dict, allowed: set[str], required: set[str], where: str) -> None:
    for key in table:
        if key not in allowed:
            raise SceneError(f"{where}.{key}: unknown field (expected one of {', '.join(sorted(allowed))})")
    for key in sorted(required):
        if key not in table:
            raise SceneError(f"{where}.{key}: missing required field")


def _string(value, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise SceneError(f"{where}: expected a non-empty string, got {value!r}")
    return value


# ---------------------------------------------------------------------- materials
def _glossy(table, spec: MaterialSpec, where: str) -> None:
    table = _table(table, where)
    model = table.get("model")
    if model not in GLOSSY_MODELS:
        if "model" not in table:
            raise SceneError(f"{where}.model: missing required field")
        raise SceneError(f"{where}.model: unknown model {model!r} (expected ward, phong or ggx)")
    _check_fields(table, GLOSSY_FIELDS[model], {"model", "rho"}, where)
    spec.glossy_model = GLOSSY_MODELS[model]
    spec.rho_g = _rgb(table["rho"], f"{where}.rho")
    if model == "phong":
        if "n" not in table:
            raise SceneError(f"{where}.n: missing required field (Phong exponent)")
        spec.phong_n = _number(table["n"], f"{where}.n", minimum=0.0)
        return
    if "alpha" in table:
        if "alpha_x" in table or "alpha_y" in table:
            raise SceneError(f"{where}.alpha: give either alpha or alpha_x and alpha_y, not both")
        spec.alpha_x = spec.alpha_y = _number(table["alpha"], f"{where}.alpha", positive=True)
    elif "alpha_x" in table and "alpha_y" in table:
        spec.alpha_x = _number(table["alpha_x"], f"{where}.alpha_x", positive=True)
        spec.alpha_y = _number(table["alpha_y"], f"{where}.alpha_y", positive=True)
    else:
        missing = "alpha_y" if "alpha_x" in table else "alpha_x" if "alpha_y" in table else "alpha"
        raise SceneError(f"{where}.{missing}: missing required field (roughness)")


def _specular(table, spec: MaterialSpec, where: str) -> None:
    table = _table(table, where)
    model = table.get("model")
    if model not in SPECULAR_MODELS:
        if "model" not in table:
            raise SceneError(f"{where}.model: missing required field")
        raise SceneError(f"{where}.model: unknown model {model!r} (expected mirror or dielectric)")
    _check_fields(table, SPECULAR_FIELDS[model], {"model", "rho"}, where)
    spec.specular_model = SPECULAR_MODELS[model]
    spec.rho_s = _rgb(table["rho"], f"{where}.rho")
    if model == "dielectric":
        spec.ior = _number(table.get("ior", 1.5), f"{where}.ior", positive=True)


def _material(name: str, table, base_dir: Path, where: str) -> MaterialSpec:
    table = _table(table, where)
    _check_fields(table, MATERIAL_FIELDS, set(), where)
    spec = MaterialSpec(name=name)
    if "diffuse_texture" in table:
        spec.texture_path = base_dir / _string(table["diffuse_texture"], f"{where}.diffuse_texture")
        spec.texture_where = f"{where}.diffuse_texture"
        if not spec.texture_path.is_file():
            raise SceneError(f"{where}.diffuse_texture: file not found: {table['diffuse_texture']}")
        spec.rho_d = np.ones(3)
    if "rho_d" in table:
        spec.rho_d = _rgb(table["rho_d"], f"{where}.rho_d")
    if "glossy" in table:
        _glossy(table["glossy"], spec, f"{where}.glossy")
    if "specular" in table:
        _specular(table["specular"], spec, f"{where}.specular")
    if "emission" in table:
        spec.emission = _rgb(table["emission"], f"{where}.emission")
    if "two_sided" in table:
        if not isinstance(table["two_sided"], bool):
            raise SceneError(f"{where}.two_sided: expected true or false, got {table['two_sided']!r}")
        spec.two_sided = table["two_sided"]
    if spec.specular_model == L.SpecularModel.DIELECTRIC and (
            np.any(spec.rho_d > 0) or np.any(spec.rho_g > 0) or spec.has_texture):
        raise SceneError(f"{where}.specular: a dielectric material must have rho_d = 0 and no glossy lobe "
                         "(glass is glass)")
    total = spec.rho_d + spec.rho_g + spec.rho_s
    if np.any(total > 1.0 + ENERGY_TOLERANCE):
        raise SceneError(f"{where}: rho_d + rho_g + rho_s = {np.round(total, 6).tolist()} exceeds 1 "
                         "(energy gain)")
    return spec


# ---------------------------------------------------------------------- geometry assembly
class _Builder:
    """Collects triangles and materials from all parts of a scene."""

    def __init__(self) -> None:
        self.vertices: list[np.ndarray] = []
        self.normals: list[np.ndarray] = []
        self.uvs: list[np.ndarray] = []
        self.material: list[np.ndarray] = []
        self.source: list[str] = []  # one label per part, for warnings
        self.specs: list[MaterialSpec] = []
        self.names: list[str] = []
        self.index: dict[str, int] = {}
        self.mesh_cache: dict[Path, tuple[MeshData, np.ndarray | None]] = {}  # a file used twice loads once

    def add_material(self, spec: MaterialSpec, name: str | None = None) -> int:
        name = name or spec.name
        if name in self.index:  # mesh materials may repeat names: keep them apart
            k = 2
            while f"{name}#{k}" in self.index:
                k += 1
            name = f"{name}#{k}"
        self.index[name] = len(self.specs)
        self.specs.append(spec)
        self.names.append(name)
        return self.index[name]

    def add(self, vertices, normals, uvs, material, source: str) -> None:
        check_coordinates(vertices, source)
        self.vertices.append(np.asarray(vertices, np.float64).reshape(-1, 3, 3))
        self.normals.append(np.asarray(normals, np.float64).reshape(-1, 3, 3))
        self.uvs.append(np.asarray(uvs, np.float64).reshape(-1, 3, 2))
        material = np.asarray(material, np.int32).reshape(-1)
        if material.size == 1 and self.vertices[-1].shape[0] != 1:
            material = np.full(self.vertices[-1].shape[0], material[0], np.int32)
        self.material.append(material)
        self.source.append(source)

    def _warn_dropped(self, part: int, material: np.ndarray) -> None:
        """The warning for the degenerate triangles dropped from one part; those of emissive
        materials are named, since their light is lost with them."""
        count = len(material)
        text = f"dropped {count} degenerate (zero-area) triangle{'' if count == 1 else 's'}"
        emissive = [k for k in np.unique(material) if np.any(self.specs[k].emission > 0)]
        if emissive:
            lost = int(np.count_nonzero(np.isin(material, emissive)))
            names = ", ".join(self.names[k] for k in emissive)
            text += f"; {lost} of them emissive (material {names}): their light is lost"
        log.warning("%s: %s", self.source[part], text)

    def build(self, name: str, where: str, views: dict[str, View], environment: np.ndarray, metric: str,
              path: Path | None) -> Scene:
        if not self.vertices or sum(v.shape[0] for v in self.vertices) == 0:
            raise SceneError(f"{where}: geometry: no triangles")
        vertices = np.concatenate(self.vertices)
        normals = np.concatenate(self.normals)
        uvs = np.concatenate(self.uvs)
        material = np.concatenate(self.material)
        part = np.concatenate([np.full(v.shape[0], i) for i, v in enumerate(self.vertices)])
        # Same test as Scene.finalize(), so nothing it would refuse survives.
        degenerate = degenerate_triangles(vertices)
        if np.any(degenerate):
            for i in np.unique(part[degenerate]):
                self._warn_dropped(i, material[degenerate & (part == i)])
            keep = ~degenerate
            vertices, normals, uvs, material = vertices[keep], normals[keep], uvs[keep], material[keep]
        textures = TextureTable()
        rows = []
        for spec in self.specs:
            if spec.texture_image is not None:
                tex = textures.add_image(("image", id(spec)), spec.texture_image)
            elif spec.texture_path is not None:
                tex = textures.add_file(spec.texture_path, spec.texture_where)
            else:
                tex = -1
            glossy = -1 if spec.glossy_texture is None else textures.add_image(("glossy", id(spec)),
                                                                                spec.glossy_texture)
            emission = -1 if spec.emission_texture is None else textures.add_image(("emission", id(spec)),
                                                                                    spec.emission_texture)
            rows.append(spec.row(tex, glossy, emission))
        scene = Scene(name=name, tri_vertices=vertices, tri_normals=normals, tri_uvs=uvs, tri_material=material,
                      materials=np.array(rows).reshape(-1, L.N_COLS), material_names=list(self.names),
                      views=views, environment=environment, textures=textures.pack(), metric_params=metric,
                      path=path)
        return scene.finalize()


def _transform(table, where: str) -> np.ndarray:
    """4x4 matrix: scale, then rotate (x, y, z degrees), then translate."""
    table = _table(table, where)
    _check_fields(table, TRANSFORM_FIELDS, set(), where)
    scale = table.get("scale", 1.0)
    if _is_number(scale):
        s = np.full(3, _number(scale, f"{where}.scale", positive=True))
    else:
        s = _vec3(scale, f"{where}.scale")
        if np.any(s == 0):
            raise SceneError(f"{where}.scale: zero scale collapses the mesh")
    r = rotation_matrix(_vec3(table.get("rotate", [0, 0, 0]), f"{where}.rotate"))
    m = np.eye(4)
    m[:3, :3] = r @ np.diag(s)
    m[:3, 3] = _vec3(table.get("translate", [0, 0, 0]), f"{where}.translate")
    return m


def _apply_transform(mesh: MeshData, m: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mesh moved by ``m`` (a transform of ``_transform``, checked there); ``where`` names the
    transform for errors."""
    linear = m[:3, :3]
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused just below
        vertices = mesh.vertices @ linear.T + m[:3, 3]
    largest = float(np.max(np.abs(vertices))) if np.all(np.isfinite(vertices)) else math.inf
    if largest > MAX_COORDINATE:
        raise SceneError(f"{where} puts vertices at {largest:.3g}, beyond +-{MAX_COORDINATE:g} scene units, "
                         "the range pic renders")
    normals = mesh.normals @ np.linalg.inv(linear)  # inverse transpose, applied to row vectors
    # Unit length again: a large scale would shrink them below the length finalize() trusts.
    length = np.linalg.norm(normals, axis=2, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    uvs = mesh.uvs
    if np.linalg.det(linear) < 0:  # mirroring flips the winding; restore it
        vertices, normals, uvs = vertices[:, ::-1], normals[:, ::-1], uvs[:, ::-1]
    return vertices, normals, uvs


def _quad_triangles(corners: np.ndarray, uv_scale: np.ndarray):
    """Two triangles (0, 1, 2), (0, 2, 3) of a planar quad; uv (0,0),(1,0),(1,1),(0,1) scaled."""
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64) * uv_scale
    order = np.array([[0, 1, 2], [0, 2, 3]])
    vertices = corners[order]
    return vertices, face_normals(vertices), uv[order]


def _box_triangles(centre: np.ndarray, size: np.ndarray, rotation: np.ndarray, uv_scale: np.ndarray):
    """12 outward-facing triangles of a box of ``size`` rotated about its centre."""
    h = size / 2.0
    # Each face: four corners counter-clockwise seen from outside.
    faces = [
        [[1, -1, -1], [1, 1, -1], [1, 1, 1], [1, -1, 1]],  # +x
        [[-1, -1, 1], [-1, 1, 1], [-1, 1, -1], [-1, -1, -1]],  # -x
        [[-1, 1, -1], [-1, 1, 1], [1, 1, 1], [1, 1, -1]],  # +y
        [[-1, -1, 1], [-1, -1, -1], [1, -1, -1], [1, -1, 1]],  # -y
        [[1, -1, 1], [1, 1, 1], [-1, 1, 1], [-1, -1, 1]],  # +z
        [[-1, -1, -1], [-1, 1, -1], [1, 1, -1], [1, -1, -1]],  # -z
    ]
    parts = [_quad_triangles(np.array(f, np.float64) * h @ rotation.T + centre, uv_scale) for f in faces]
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))


def _cylinder_triangles(base: np.ndarray, top: np.ndarray, radius: float, segments: int, caps: bool):
    """A cylinder from ``base`` to ``top`` with smooth side normals and optional flat caps."""
    axis = top - base
    length = np.linalg.norm(axis)
    w = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(w, helper)
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    angles = 2.0 * np.pi * np.arange(segments + 1) / segments
    radial = np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v  # (segments + 1, 3), last = first
    ring0 = base + radius * radial
    ring1 = top + radius * radial
    a, b = np.arange(segments), np.arange(1, segments + 1)  # each segment's corners, by increasing angle
    ones = np.ones((segments, 3))
    uv_a0, uv_b0 = np.stack([a / segments, 0 * a], 1), np.stack([b / segments, 0 * b], 1)
    uv_a1, uv_b1 = uv_a0 + [0, 1], uv_b0 + [0, 1]
    # Per segment, counter-clockwise seen from outside (u x v = w): two side triangles, then the caps.
    tris = [(ring0[a], ring0[b], ring1[b]), (ring0[a], ring1[b], ring1[a])]
    norms = [(radial[a], radial[b], radial[b]), (radial[a], radial[b], radial[a])]
    uvs = [(uv_a0, uv_b0, uv_b1), (uv_a0, uv_b1, uv_a1)]
    if caps:
        tris += [(top * ones, ring1[a], ring1[b]), (base * ones, ring0[b], ring0[a])]
        norms += [(w * ones,) * 3, (-w * ones,) * 3]
        uvs += [(np.full((segments, 2), 0.5),) * 3] * 2
    return tuple(_segment_by_segment(parts) for parts in (tris, norms, uvs))


def _segment_by_segment(triangles: list[tuple[np.ndarray, ...]]) -> np.ndarray:
    """Triangles given as corner arrays ((segments, k) each, three per triangle) -> one
    (segments * len(triangles), 3, k) array, the triangles of segment 0 first, in the order listed."""
    return np.stack([np.stack(corners, 1) for corners in triangles], 1).reshape(-1, 3, triangles[0][0].shape[-1])


def _material_ref(table: dict, builder: _Builder, defined: set[str], where: str) -> int:
    name = _string(table.get("material"), f"{where}.material")
    if name not in defined:
        raise SceneError(f"{where}.material: material {name!r} is not defined in [materials]")
    return builder.index[name]


def _uv_scale(table: dict, where: str) -> np.ndarray:
    value = table.get("uv_scale", [1.0, 1.0])
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise SceneError(f"{where}.uv_scale: expected [su, sv], got {value!r}")
    return np.array([_number(x, f"{where}.uv_scale", positive=True) for x in value])


def _add_mesh(builder: _Builder, path: Path, where: str, matrix: np.ndarray | None, override: int | None,
              transform_where: str = "") -> None:
    """Add a mesh file's triangles; its own materials are added once per file (named ``stem/material``).
    ``transform_where`` names ``matrix`` (the file and field) for errors."""
    key = path.resolve()
    if key not in builder.mesh_cache:
        builder.mesh_cache[key] = (load_mesh(path, where), None)
    mesh, global_index = builder.mesh_cache[key]
    vertices, normals, uvs = (mesh.vertices, mesh.normals, mesh.uvs) if matrix is None \
        else _apply_transform(mesh, matrix, transform_where)
    if override is not None:
        material = np.full(len(vertices), override, np.int32)
    else:
        if global_index is None:
            global_index = np.full(len(mesh.materials), -1, np.int64)
            for k in np.unique(mesh.material):
                global_index[k] = builder.add_material(mesh.materials[k], f"{path.stem}/{mesh.materials[k].name}")
            builder.mesh_cache[key] = (mesh, global_index)
        material = global_index[mesh.material].astype(np.int32)
    builder.add(vertices, normals, uvs, material, _display(path))


# ---------------------------------------------------------------------- loaders
def _display(path: Path) -> str:
    """The path as the user will recognise it: relative to the working directory when inside it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _load_toml(path: Path) -> tuple[_Builder, dict, str]:
    shown = _display(path)
    try:
        with open(path, "rb") as handle:
            doc = tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{shown}: malformed TOML: {exc}") from None
    except OSError as exc:
        raise SceneError(f"{shown}: cannot read: {exc.strerror}") from None
    _check_fields(doc, TOP_LEVEL_FIELDS, set(), shown)
    base_dir = path.parent
    builder = _Builder()

    materials = _table(doc.get("materials", {}), f"{shown}: materials")
    for name, table in materials.items():
        builder.add_material(_material(name, table, base_dir, f"{shown}: materials.{name}"), name)
    defined = set(materials)

    for i, table in enumerate(_array_of_tables(doc.get("quads", []), f"{shown}: quads")):
        where = f"{shown}: quads[{i}]"
        _check_fields(table, QUAD_FIELDS, {"corners", "material"}, where)
        corners = table["corners"]
        if not isinstance(corners, list) or len(corners) != 4:
            raise SceneError(f"{where}.corners: expected four [x, y, z] points")
        corners = np.array([_vec3(c, f"{where}.corners[{k}]") for k, c in enumerate(corners)])
        builder.add(*_quad_triangles(corners, _uv_scale(table, where)),
                    _material_ref(table, builder, defined, where), where)

    for i, table in enumerate(_array_of_tables(doc.get("boxes", []), f"{shown}: boxes")):
        where = f"{shown}: boxes[{i}]"
        _check_fields(table, BOX_FIELDS, {"centre", "size", "material"}, where)
        size = _vec3(table["size"], f"{where}.size")
        if np.any(size <= 0):
            raise SceneError(f"{where}.size: must be positive, got {size.tolist()}")
        rotation = rotation_matrix(_vec3(table.get("rotate", [0, 0, 0]), f"{where}.rotate"))
        builder.add(*_box_triangles(_vec3(table["centre"], f"{where}.centre"), size, rotation,
                                    _uv_scale(table, where)),
                    _material_ref(table, builder, defined, where), where)

    for i, table in enumerate(_array_of_tables(doc.get("cylinders", []), f"{shown}: cylinders")):
        where = f"{shown}: cylinders[{i}]"
        _check_fields(table, CYLINDER_FIELDS, {"base", "top", "radius", "material"}, where)
        base, top = _vec3(table["base"], f"{where}.base"), _vec3(table["top"], f"{where}.top")
        if np.linalg.norm(top - base) <= 0:
            raise SceneError(f"{where}.top: equals base")
        segments = table.get("segments", CYLINDER_SEGMENTS)
        if not isinstance(segments, int) or isinstance(segments, bool) or not 3 <= segments <= CYLINDER_MAX_SEGMENTS:
            raise SceneError(f"{where}.segments: expected an integer from 3 to {CYLINDER_MAX_SEGMENTS}, "
                             f"got {segments!r}")
        caps = table.get("caps", True)
        if not isinstance(caps, bool):
            raise SceneError(f"{where}.caps: expected true or false, got {caps!r}")
        builder.add(*_cylinder_triangles(base, top, _number(table["radius"], f"{where}.radius", positive=True),
                                         segments, caps),
                    _material_ref(table, builder, defined, where), where)

    for i, table in enumerate(_array_of_tables(doc.get("meshes", []), f"{shown}: meshes")):
        where = f"{shown}: meshes[{i}]"
        _check_fields(table, MESH_FIELDS, {"path"}, where)
        relative = _string(table["path"], f"{where}.path")
        mesh_path = base_dir / relative
        if not mesh_path.is_file():
            raise SceneError(f"{where}.path: file not found: {relative}")
        matrix, transform_where = None, ""
        if "transform" in table:
            matrix = _transform(table["transform"], f"{where}.transform")
            transform_where = f"{where}.transform: " + ", ".join(f"{k} {v}" for k, v in table["transform"].items())
        override = _material_ref(table, builder, defined, where) if "material" in table else None
        _add_mesh(builder, mesh_path, f"{where}.path", matrix, override, transform_where)
    return builder, doc, shown


def _toml_views(doc: dict, shown: str, resolution: tuple[int, int], resolution_from: dict[str, str],
                default_from: str | None) -> dict[str, View]:
    """The file's views; ``resolution_from`` gets the field that gave each view's resolution
    (``default_from``, the file's top-level ``resolution``, for those without their own)."""
    views: dict[str, View] = {}
    for name, table in _table(doc.get("views", {}), f"{shown}: views").items():
        where = f"{shown}: views.{name}"
        table = _table(table, where)
        _check_fields(table, VIEW_FIELDS, {"eye", "look_at", "fov"}, where)
        width, height = _resolution(table["resolution"], f"{where}.resolution") if "resolution" in table \
            else resolution
        origin = f"{where}.resolution" if "resolution" in table else default_from
        if origin is not None:
            resolution_from[name] = origin
        view = View(name, _vec3(table["eye"], f"{where}.eye"), _vec3(table["look_at"], f"{where}.look_at"),
                    _vec3(table.get("up", [0.0, 1.0, 0.0]), f"{where}.up"), table["fov"], width, height)
        views[name] = validate_view(view, where)
    return views


def _resolve(source: str | Path) -> Path:
    """The file a ``--scene`` names.  A bare name (no folder, no suffix) that is a shipped scene
    wins over anything in the working directory (such as a folder of pic output of that name);
    a directory is never a scene."""
    path = Path(source)
    text = str(source)
    shipped = SCENES / f"{text}.toml"
    bare = len(path.parts) == 1 and not path.suffix
    if bare and shipped.is_file():
        return shipped
    if path.is_dir():
        what = "a folder of pic output" if (path / ".pic-output").is_file() else "a directory"
        raise SceneError(f"{source}: is {what}, not a scene (a scene is a shipped name, a .toml file or "
                         f"an .obj/.gltf/.glb mesh; shipped: {', '.join(list_scenes()) or 'none'})")
    if path.suffix.lower() in (".toml",) + MESH_SUFFIXES or path.exists() or not bare:
        if not path.exists():
            raise SceneError(f"{source}: file not found")
        if not path.is_file():
            raise SceneError(f"{source}: not a regular file")
        return path
    known = ", ".join(list_scenes()) or "none"
    raise SceneError(f"{source}: no such scene file or shipped scene (shipped: {known})")


def load_scene(source: str | Path, *, views: dict[str, View] | None = None,
               resolution: tuple[int, int] | None = None, env=None, env_map: str | Path | None = None,
               env_scale: float | None = None, env_rotate: float | None = None,
               default_light: bool = True) -> Scene:
    """Load a shipped scene by name, a ``.toml`` scene file, or a bare ``.obj``/``.gltf``/``.glb`` mesh.

    views : extra or replacement views (validated like those in a file).
    resolution : (width, height) that overrides every view's resolution.
    env : an RGB triple (a constant environment) that replaces the scene's environment.
    env_map : an equirectangular ``.hdr``/``.exr`` file (relative to the working directory) that
      replaces it; env_scale and env_rotate (degrees about +y) override those of the map (the
      scene file's ``environment_map`` when env_map is not given).
    default_light : a scene in which nothing emits (no emissive triangle, a black environment, no
      ``env`` given) gets the default sky (``tracer.environment.default_sky``), and
      ``scene.notices["light"]`` says so.
    A bare mesh gets metric "office", a black environment and only the views given.
    A scene that ends up without views gets the view ``auto`` framing its bounding box
    (``tracer.framing``), and ``scene.notices["views"]`` says so.
    """
    path = _resolve(source)
    shown = _display(path)
    if resolution is not None:
        resolution = _resolution(list(resolution), f"{shown}: resolution (argument)")
    map_spec = None  # (path, scale, rotate, where, shown)
    resolution_from: dict[str, str] = {}
    default_from = None  # the field that gave the default resolution (None: DEFAULT_RESOLUTION)
    if path.suffix.lower() == ".toml":
        builder, doc, shown = _load_toml(path)
        default_res = _resolution(doc["resolution"], f"{shown}: resolution") if "resolution" in doc \
            else DEFAULT_RESOLUTION
        default_from = f"{shown}: resolution" if "resolution" in doc else None
        scene_views = _toml_views(doc, shown, default_res, resolution_from, default_from)
        name = _string(doc.get("name", path.stem), f"{shown}: name")
        metric = _string(doc.get("metric", "office"), f"{shown}: metric")
        environment = _rgb(doc.get("environment", 0.0), f"{shown}: environment")
        if "environment_map" in doc:
            map_spec = _toml_env_map(doc["environment_map"], path.parent, f"{shown}: environment_map")
            if np.any(environment > 0):
                raise SceneError(f"{shown}: environment_map: give environment or environment_map, not both")
    else:
        builder = _Builder()
        _add_mesh(builder, path, shown, None, None)
        scene_views, name, metric, environment = {}, path.stem, "office", np.zeros(3)
        default_res = DEFAULT_RESOLUTION
    for view_name, view in (views or {}).items():
        scene_views[view_name] = validate_view(view, f"{shown}: views.{view_name}")
        resolution_from.pop(view_name, None)
    if resolution is not None:
        scene_views = {k: v.with_resolution(*resolution) for k, v in scene_views.items()}
        resolution_from = {k: "resolution (argument)" for k in scene_views}
        default_from = "resolution (argument)"
    # Environment overrides (the command line's --env / --env-map / --env-scale / --env-rotate).
    if env is not None and env_map is not None:
        raise SceneError("--env and --env-map: give one environment, not both")
    if env is not None:
        environment, map_spec = _rgb(list(np.asarray(env, np.float64).reshape(-1)), "--env"), None
    if env_map is not None:
        map_spec = (Path(env_map), 1.0, 0.0, "--env-map", str(env_map))
        environment = np.zeros(3)
    if env_scale is not None or env_rotate is not None:
        if map_spec is None:
            raise SceneError(f"{shown}: --env-scale/--env-rotate: the scene has no environment map "
                             "(give --env-map FILE)")
        file, scale, rotate, where_map, shown_map = map_spec
        map_spec = (file, scale if env_scale is None else _number(env_scale, "--env-scale", minimum=0.0),
                    rotate if env_rotate is None else _number(env_rotate, "--env-rotate"), where_map, shown_map)
    scene = builder.build(name, shown, scene_views, environment, metric, path)
    scene.resolution_from = resolution_from
    if map_spec is not None:
        file, scale, rotate, where_map, shown_map = map_spec
        scene.set_environment(Environment.from_map(file, scale=scale, rotate_deg=rotate, where=where_map,
                                                   shown=shown_map))
    if default_light and env is None and not scene.has_lights:
        scene.set_environment(default_sky())
        scene.notices["light"] = (f"{shown} has no lights (no emitter, black environment); lit by the default "
                                  f"sky ({scene.env.describe()}; --env or --env-map to choose)")
        log.info("%s", scene.notices["light"])
    if not scene.views:
        width, height = resolution or default_res
        scene.views[AUTO_VIEW] = auto_view(scene, width, height)
        if default_from is not None:
            resolution_from[AUTO_VIEW] = default_from
        scene.notices["views"] = f"{shown} has no views; using view {AUTO_VIEW!r}, {framing_description()}"
        log.info("%s", scene.notices["views"])
    return scene


def _toml_env_map(value, base_dir: Path, where: str):
    """(file, scale, rotate, where, shown) of a scene file's ``environment_map`` (a path or a table)."""
    table = {"path": value} if isinstance(value, str) else _table(value, where)
    _check_fields(table, ENV_MAP_FIELDS, {"path"}, where)
    relative = _string(table["path"], f"{where}.path")
    scale = _number(table.get("scale", 1.0), f"{where}.scale", minimum=0.0)
    rotate = _number(table.get("rotate", 0.0), f"{where}.rotate")
    return base_dir / relative, scale, rotate, f"{where}.path", relative
