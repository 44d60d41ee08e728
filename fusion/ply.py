"""Binary little-endian PLY with per-vertex properties, written and read with numpy.

Open3D 0.20 drops custom vertex attributes when it writes a mesh PLY, so the mesh is written here. Layout:
vertex properties x, y, z (float), nx, ny, nz (float, when the mesh has normals), red, green, blue (uchar),
then each entry of ``SemanticMesh.properties`` in order (``label`` uchar, ``segment`` int, the others float); faces as
``list uchar int vertex_indices``. Open3D, pyvista (VTK) and MeshLab read it; the extra properties are
standard PLY scalar properties that readers which know them keep.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from inference.errors import InputError
from scenes.formats.files import atomic_write
from fusion.mesh import SemanticMesh

_TYPES = {"char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4", "uint": "<u4",
          "float": "<f4", "double": "<f8", "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
          "int32": "<i4", "uint32": "<u4", "float32": "<f4", "float64": "<f8"}
_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
          "f4": "float", "f8": "double"}
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_MAX_HEADER = 1 << 16
_FACE = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
WRITE_CHUNK = 1 << 16
"""Vertices (and faces) whose records ``write_ply`` builds and writes at a time."""


def _vertex_dtype(mesh: SemanticMesh) -> tuple[np.dtype, list[tuple[str, np.ndarray]]]:
    n = len(mesh.vertices)
    cols: list[tuple[str, np.ndarray]] = []
    for i, c in enumerate("xyz"):
        cols.append((c, mesh.vertices[:, i].astype("<f4", copy=False)))
    if mesh.normals is not None:
        for i, c in enumerate(("nx", "ny", "nz")):
            cols.append((c, mesh.normals[:, i].astype("<f4", copy=False)))
    for i, c in enumerate(("red", "green", "blue")):
        cols.append((c, mesh.colors[:, i].astype("u1", copy=False)))
    for name, values in mesh.properties.items():
        v = np.asarray(values)
        if not _IDENT.match(name) or name in {c for c, _ in cols}:
            raise InputError(f"PLY property name {name!r} must be a new identifier")
        if v.shape != (n,):
            raise InputError(f"PLY property {name!r}: expected ({n},) values, got {v.shape}")
        if v.dtype.newbyteorder("<").str[1:] not in _NAMES:
            raise InputError(f"PLY property {name!r}: unsupported dtype {v.dtype}")
        cols.append((name, v.astype(v.dtype.newbyteorder("<"), copy=False)))
    return np.dtype([(c, a.dtype) for c, a in cols]), cols


def write_ply(path: str | Path, mesh: SemanticMesh) -> Path:
    """Write ``mesh`` as binary little-endian PLY, atomically (see ``scenes.formats.files.atomic_write``); returns the path."""
    tri = np.asarray(mesh.triangles)
    if tri.ndim != 2 or (tri.size and tri.shape[1] != 3):
        raise InputError(f"triangles must be (T, 3), got {tri.shape}")
    if tri.size and (tri.min() < 0 or tri.max() >= len(mesh.vertices)):
        raise InputError("triangles index vertices that do not exist")
    dtype, cols = _vertex_dtype(mesh)
    n = len(mesh.vertices)
    lines = ["ply", "format binary_little_endian 1.0", "comment touchmap semantic mesh", f"element vertex {n}"]
    lines += [f"property {_NAMES[dtype[name].str[1:]]} {name}" for name in dtype.names]
    lines += [f"element face {len(tri)}", "property list uchar int vertex_indices", "end_header"]
    header = ("\n".join(lines) + "\n").encode("ascii")

    def write(f) -> None:  # records built WRITE_CHUNK at a time: a room mesh's 150 MB of them never at once
        f.write(header)
        for s in range(0, n, WRITE_CHUNK):
            vertex = np.empty(min(WRITE_CHUNK, n - s), dtype=dtype)
            for name, values in cols:
                vertex[name] = values[s:s + WRITE_CHUNK]
            f.write(vertex.view(np.uint8))
        for s in range(0, len(tri), WRITE_CHUNK):
            face = np.empty(len(tri[s:s + WRITE_CHUNK]), dtype=_FACE)
            face["n"] = 3
            face["i"] = tri[s:s + WRITE_CHUNK]
            f.write(face.view(np.uint8))

    return atomic_write(path, write)


def _parse_header(raw: bytes, where: str) -> tuple[int, list[tuple[str, int, list]]]:
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise InputError(f"{where}: not a PLY file (no 'ply' ... 'end_header' header)")
    try:
        lines = raw[:end].decode("ascii").splitlines()[1:]
    except UnicodeDecodeError:
        raise InputError(f"{where}: PLY header is not ASCII") from None
    elements: list[tuple[str, int, list]] = []
    fmt = None
    for line in lines:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            fmt = tok[1:2]
        elif tok[0] == "element" and len(tok) == 3 and tok[2].isdigit():
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property" and elements and len(tok) == 3 and tok[1] in _TYPES:
            elements[-1][2].append((tok[2], _TYPES[tok[1]]))
        elif (tok[0] == "property" and elements and len(tok) == 5 and tok[1] == "list"
              and tok[2] in _TYPES and tok[3] in _TYPES):
            elements[-1][2].append((tok[4], (_TYPES[tok[2]], _TYPES[tok[3]])))
        else:
            raise InputError(f"{where}: cannot read PLY header line {line!r}")
    if fmt != ["binary_little_endian"]:
        raise InputError(f"{where}: only binary_little_endian PLY is read here, got format {fmt}")
    return end + len(b"end_header\n"), elements


def read_ply(path: str | Path) -> SemanticMesh:
    """Read a binary little-endian PLY of triangles (as ``write_ply`` writes): vertex x, y, z, optional
    nx, ny, nz and red, green, blue, every other vertex property into ``properties``. Any fault raises
    ``InputError`` naming the file."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise InputError(f"{p}: cannot read ({e.strerror})") from None
    start, elements = _parse_header(data[:_MAX_HEADER], str(p))
    vertex = faces = None
    pos = start
    for name, count, props in elements:
        if name == "face":
            if len(props) != 1 or not isinstance(props[0][1], tuple):
                raise InputError(f"{p}: faces must have exactly one list property")
            cnt, idx = props[0][1]
            rec = np.dtype([("n", cnt), ("i", idx, (3,))])
            if pos + count * rec.itemsize > len(data):
                raise InputError(f"{p}: file is truncated (faces)")
            f = np.frombuffer(data, dtype=rec, count=count, offset=pos)
            if count and not np.all(f["n"] == 3):
                raise InputError(f"{p}: only triangle faces are supported")
            faces = f["i"].astype(np.int32)
            pos += count * rec.itemsize
            continue
        if any(isinstance(t, tuple) for _, t in props):
            raise InputError(f"{p}: element {name!r} has list properties; only faces may")
        rec = np.dtype([(n, t) for n, t in props])
        if pos + count * rec.itemsize > len(data):
            raise InputError(f"{p}: file is truncated ({name})")
        arr = np.frombuffer(data, dtype=rec, count=count, offset=pos)
        pos += count * rec.itemsize
        if name == "vertex":
            vertex = arr
    if vertex is None or not {"x", "y", "z"} <= set(vertex.dtype.names or ()):
        raise InputError(f"{p}: no vertex element with x, y, z")
    names = list(vertex.dtype.names)
    xyz = np.stack([vertex[c] for c in "xyz"], axis=1).astype(np.float32)
    normals = (np.stack([vertex[c] for c in ("nx", "ny", "nz")], axis=1).astype(np.float32)
               if {"nx", "ny", "nz"} <= set(names) else None)
    colors = (np.stack([vertex[c] for c in ("red", "green", "blue")], axis=1).astype(np.uint8)
              if {"red", "green", "blue"} <= set(names) else np.full((len(xyz), 3), 128, dtype=np.uint8))
    fixed = {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue"}
    props = {n: vertex[n].astype(vertex.dtype[n].newbyteorder("=")) for n in names if n not in fixed}
    tri = faces if faces is not None else np.zeros((0, 3), dtype=np.int32)
    if tri.size and (tri.min() < 0 or tri.max() >= len(xyz)):
        raise InputError(f"{p}: faces index vertices that do not exist")
    return SemanticMesh(xyz, tri, colors, normals, props)
