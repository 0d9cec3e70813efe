"""Write small glTF 2.0 files by hand (JSON + binary buffer, PNG images as data URIs) for tests."""
from __future__ import annotations

import base64
import io
import json
import struct
from pathlib import Path

import numpy as np
from PIL import Image


def png_data_uri(pixels: np.ndarray) -> str:
    """A data URI holding ``pixels`` ((h, w, 3) uint8, row 0 at the top) as a PNG."""
    buffer = io.BytesIO()
    Image.fromarray(np.asarray(pixels, np.uint8), "RGB").save(buffer, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode()


def grid(x0, x1, y0, y1, z, nx, ny, u0=0.0, u1=1.0):
    """A planar nx x ny grid of quads at height z facing +z: (positions, uvs, indices).

    u runs from u0 at x0 to u1 at x1; glTF's v (from the top of the image) from 1 at y0 to 0 at y1.
    """
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    us, vs = np.linspace(u0, u1, nx + 1), np.linspace(1.0, 0.0, ny + 1)
    positions = np.array([[x, y, z] for y in ys for x in xs], np.float32)
    uvs = np.array([[u, v] for v in vs for u in us], np.float32)
    indices = []
    for j in range(ny):
        for i in range(nx):
            a, b = j * (nx + 1) + i, j * (nx + 1) + i + 1
            c, d = a + nx + 1, b + nx + 1
            indices += [a, b, d, a, d, c]  # counter-clockwise seen from +z
    return positions, uvs, np.array(indices, np.uint32)


def gltf_document(material: dict, images: list[np.ndarray], positions, uvs, indices, normals=None):
    """(doc, blob): the JSON document and binary buffer of one mesh with one primitive and one
    material (``material`` may reference ``images[k]`` as texture k), for :func:`save_gltf`.

    Accessors: 0 POSITION, 1 TEXCOORD_0, 2 the uint32 indices, 3 NORMAL (when ``normals`` is
    given). Tests that need a broken or unusual file edit ``doc`` (or the blob) before saving.
    """
    positions = np.asarray(positions, np.float32)
    uvs = np.asarray(uvs, np.float32)
    indices = np.asarray(indices, np.uint32)
    parts = [positions, uvs, indices] + ([np.asarray(normals, np.float32)] if normals is not None else [])
    views, offset = [], 0
    for part in parts:
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": part.nbytes})
        offset += part.nbytes
    blob = b"".join(part.tobytes() for part in parts)
    attributes = {"POSITION": 0, "TEXCOORD_0": 1}
    accessors = [{"bufferView": 0, "componentType": 5126, "count": len(positions), "type": "VEC3",
                  "min": positions.min(0).tolist(), "max": positions.max(0).tolist()},
                 {"bufferView": 1, "componentType": 5126, "count": len(uvs), "type": "VEC2"},
                 {"bufferView": 2, "componentType": 5125, "count": len(indices), "type": "SCALAR"}]
    if normals is not None:
        attributes["NORMAL"] = 3
        accessors.append({"bufferView": 3, "componentType": 5126, "count": len(parts[3]), "type": "VEC3"})
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": 2, "material": 0}]}],
        "materials": [material],
        "buffers": [{"byteLength": len(blob)}],
        "bufferViews": views,
        "accessors": accessors,
    }
    if images:
        doc["images"] = [{"uri": png_data_uri(im)} for im in images]
        doc["textures"] = [{"source": k} for k in range(len(images))]
    used = {ext for ext in material.get("extensions", {})}
    if used:
        doc["extensionsUsed"] = sorted(used)
    return doc, blob


def save_gltf(path: Path, doc: dict, blob: bytes) -> Path:
    """Write ``doc`` and ``blob``: ``.glb`` paths as a binary container (the buffer in its BIN
    chunk), others as a ``.gltf`` with the buffer as a data URI."""
    path = Path(path)
    doc = json.loads(json.dumps(doc))  # a copy: the caller's document stays as it was
    if path.suffix.lower() == ".glb":
        text = json.dumps(doc).encode()
        text += b" " * (-len(text) % 4)
        blob += b"\0" * (-len(blob) % 4)
        body = (struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + blob)
        path.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
    else:
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
        path.write_text(json.dumps(doc))
    return path


def write_gltf(path: Path, material: dict, images: list[np.ndarray], positions, uvs, indices,
               normals=None) -> Path:
    """One mesh, one primitive, one material (:func:`gltf_document`), written by :func:`save_gltf`."""
    return save_gltf(path, *gltf_document(material, images, positions, uvs, indices, normals))
