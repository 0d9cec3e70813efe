"""glTF 2.0 (.gltf/.glb), checked as JSON and read through trimesh; metallic-roughness mapped
to Lambert + GGX (assets/README.md)."""
from __future__ import annotations

import json
import logging
import math
import re
import struct
from pathlib import Path

import numpy as np

from .. import lobes as L
from ..errors import SceneError
from ..scene import check_coordinates
from .materials import (GLTF_DIELECTRIC_F0, GLTF_MIN_ALPHA, MaterialSpec, MeshData,
                        conserve_energy, default_material, face_normals)

log = logging.getLogger("tracer.scene")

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
    """Map a glTF metallic-roughness material to Lambert + GGX (assets/README.md, "glTF 2.0").

    ``material`` is trimesh's (for the decoded images), ``header`` the material's own JSON
    object (for exact factors and the extensions trimesh drops).  Metallic and the base colour
    are applied per texel: the diffuse texture is baked to base (1 - metallic) (1 - F0) and the
    glossy-reflectance texture to metallic base + (1 - metallic) F0.  Roughness is one GGX alpha
    per material: the median of the texture's roughness, with a warning when it varies.  The
    emission texture is kept per texel (times emissiveFactor and KHR_materials_emissive_strength).
    """
    from trimesh.visual.material import PBRMaterial

    from ..textures import image_to_linear, image_values, resample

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
