"""Reading and writing triangle meshes: the one OBJ / PLY reader of the toolkit.

Reading (every reader keeps the file's vertices as they are: not merged, not reordered):

- :func:`read_obj`: a Wavefront OBJ's ``v`` and ``f`` records (polygons fan-triangulated,
  negative indices resolved). A file of only ``v x y z`` and ``f a b c`` lines (what
  :func:`write_obj` writes) takes a compiled fast path, others a general parser; both give
  the same numbers (correctly rounded decimal-to-double conversion).
- :func:`read_mesh`: a ``.obj``, ``.ply`` or ``.glb`` file (a scene merged into one mesh): OBJ
  by :func:`read_obj`'s parsers, a binary PLY of triangles read in place by numpy, anything
  else by trimesh.
- :func:`check_arrays`: the checks every reader applies (shapes, finite coordinates within
  :data:`MAX_COORDINATE`, faces indexing vertices, a surface with area), each failure an
  :class:`InputError` naming the file.

A compressed file (gzip, bzip2, xz, zstd, zip) is refused as such ("gzip-compressed;
decompress it"), not read as text that holds no records.

Writing (:func:`obj_bytes`, :func:`write_obj`): byte-deterministic (fixed decimals, no
timestamps), atomic (``hoprep.io``). Vertices are written with 8 decimals: 1e-8 m
resolution, far below any tolerance of the toolkit.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numba
import numpy as np

from hoprep.errors import InputError
from hoprep.geometry._arrays import as_mesh, face_normals, largest_side
from hoprep.io import require_file, write_bytes_atomic

__all__ = ["check_arrays", "obj_bytes", "read_mesh", "read_obj", "write_obj"]


def read_obj(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read the geometry of a Wavefront OBJ file, keeping the file's vertex order.

    Only ``v`` and ``f`` records are used (texture coordinates, normals, groups and materials
    are ignored); polygons are fan-triangulated and negative (relative) indices resolved.
    A dedicated reader rather than ``trimesh.load`` because trimesh may split or reorder
    vertices at texture seams, and the readers must return the file's vertices exactly.
    A plain file (only ``v x y z`` then ``f a b c`` lines) is parsed by a compiled pass
    (:func:`_read_plain_obj`), any other by :func:`_read_general_obj`; the same numbers.

    Returns
    -------
    vertices : (V, 3) float64
    faces : (F, 3) int64, 0-based

    Raises
    ------
    InputError
        Missing or unreadable file, malformed record, no faces, non-finite vertices, or
        faces indexing missing vertices.
    """
    path = require_file(path)
    try:
        plain = _read_plain_obj(path)
    except OSError as exc:
        raise InputError(path, f"cannot read file ({exc})") from exc
    if plain is not None:
        return check_arrays(*plain, path)
    return _read_general_obj(path)


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh (``.ply``, ``.obj``, ``.glb``; a scene is merged into one mesh).

    Returns ``(vertices, faces)`` as :func:`read_obj` does, the file's vertices in its order.

    Raises
    ------
    InputError
        Missing, unreadable or empty file, non-finite vertices, bad faces, or no surface.
    """
    path = require_file(path)
    _refuse_compressed(path)
    try:
        suffix = path.suffix.lower()
        plain = {".obj": _read_plain_obj, ".ply": _read_plain_ply}.get(suffix, lambda _: None)(path)
        if plain is not None:
            verts, faces = plain
        elif suffix == ".obj":
            # the general OBJ parser: the file's v/f records in order, any text encoding
            # (trimesh guesses the encoding of a non-UTF-8 file with an optional package)
            verts, faces = _read_general_obj(path)
        else:
            import trimesh

            # process=False / maintain_order: the file's vertices, not merged, not reordered.
            tm = trimesh.load(path, force="mesh", process=False, maintain_order=True)
            verts, faces = np.asarray(tm.vertices), np.asarray(tm.faces)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types on bad files
        raise InputError(path, f"not a readable mesh ({type(exc).__name__}: {exc})") from exc
    if len(verts) == 0 or len(faces) == 0:
        raise InputError(path, "mesh is empty (no vertices or no faces)")
    return check_arrays(verts, faces, path)


#: Largest absolute coordinate a mesh may hold: a million units (1000 km in metres, 1 km in
#: millimetres) is no hand, object or scene; beyond it a stray vertex (1e30) would make every
#: face look degenerate next to the mesh's extent, and the area check would say so instead.
MAX_COORDINATE = 1e6

# Below this share of its bounding box's squared extent, a mesh's area is rounding noise: a
# collinear mesh stored in float32 has ~1e-5 of it; real hands and objects have ~1, a 1 mm
# thin 10 cm blade 1e-2.
_MIN_AREA_RATIO = 1e-4


def check_arrays(vertices, faces, path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and faces (F, 3) int64 after checking them; errors name ``path``.

    A mesh without surface (every face degenerate: collinear or repeated vertices) is refused
    here, where the file is known, rather than failing later in sampling or distances.
    """
    _check_coordinates(vertices, path)
    try:
        v, f = as_mesh(vertices, faces, name="mesh")
    except InputError as exc:
        raise InputError(path, exc.problem) from exc
    if len(f) and not float(face_normals(v, f)[1].sum()) > _MIN_AREA_RATIO * largest_side(v) ** 2:
        raise InputError(path, "mesh has zero surface area (every face is degenerate, up to rounding)")
    return v, f



def _check_coordinates(vertices, path: str | Path) -> None:
    """Refuse the first vertex with a NaN, infinite or larger than :data:`MAX_COORDINATE`
    coordinate, naming its value and index (shapes are :func:`as_mesh`'s to check)."""
    v = np.asarray(vertices)
    if v.ndim != 2 or v.shape[1] != 3 or not np.issubdtype(v.dtype, np.number) or not v.size:
        return
    bad = ~(np.abs(v) <= MAX_COORDINATE)  # NaN compares False
    rows = bad.any(axis=1)
    if rows.any():
        i = int(np.argmax(rows))
        x = float(v[i][bad[i]][0])
        value = "NaN" if np.isnan(x) else f"{x:g}"
        n = int(rows.sum())
        first = f", the first of {n}" if n > 1 else ""
        raise InputError(path, f"non-finite or out-of-range coordinate ({value}) at vertex {i} "
                               f"(0-based{first}; a coordinate must be finite and at most "
                               f"{MAX_COORDINATE:.0e} in absolute value)")


#: The first bytes of the compressed formats a mesh file is sometimes left in.
_COMPRESSED = {b"\x1f\x8b": "gzip", b"BZh": "bzip2", b"\xfd7zXZ\x00": "xz",
               b"\x28\xb5\x2f\xfd": "zstd", b"PK\x03\x04": "zip"}


def _refuse_compressed(path: Path, head: bytes | None = None) -> None:
    """An :class:`InputError` when the file starts like a compressed archive."""
    if head is None:
        try:
            with open(path, "rb") as fh:
                head = fh.read(8)
        except OSError as exc:
            raise InputError(path, f"cannot read file ({exc.strerror or exc})") from exc
    for magic, kind in _COMPRESSED.items():
        if head.startswith(magic):
            raise InputError(path, f"{kind}-compressed; decompress it (a mesh file is read as "
                                   "it is)")


def _read_general_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Any OBJ file, checked: :func:`read_obj`'s parser for what the fast path refuses.

    Records split into Python tokens line by line (faces of triangles with positive indices
    by one regular expression, :func:`_triangles_fast`; any other face record by
    :func:`_faces_general`). Errors as :func:`read_obj`'s.
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read file ({exc})") from exc
    _refuse_compressed(path, data[:8])
    # decoded as a text-mode read would: universal newlines
    text = data.decode("utf-8", errors="replace").replace("\r\n", "\n").replace("\r", "\n")
    lines = text.splitlines()
    v_lines = [line[2:] for line in lines if line.startswith("v ")]
    try:
        v = np.array(" ".join(v_lines).split(), dtype=np.float64)
        if v.size != 3 * len(v_lines):  # some records carry a w or colours: keep x y z
            v = np.array([line.split()[:3] for line in v_lines], dtype=np.float64)
        v = v.reshape(-1, 3)
    except ValueError as exc:
        raise InputError(path, "malformed vertex record (expected 3 coordinates)") from exc
    faces = _triangles_fast(text, lines)
    if faces is None:
        faces = _faces_general(lines, path)
    return check_arrays(v, faces, path)


_TRIANGLE_RECORD = re.compile(r"^f +\S+ +\S+ +\S+ *$", re.MULTILINE)


def _triangles_fast(text: str, lines: list[str]) -> np.ndarray | None:
    """Faces of a file whose ``f`` records are all triangles with positive indices, parsed
    with one regex and one conversion instead of a Python loop per line; None otherwise."""
    f_lines = [line[2:] for line in lines if line.startswith("f ")]
    if len(_TRIANGLE_RECORD.findall(text)) != len(f_lines):
        return None
    tokens = re.sub(r"/\S*", "", " ".join(f_lines)).split()
    try:
        idx = np.array(tokens, dtype=np.int64)
    except ValueError:
        return None
    if idx.size != 3 * len(f_lines) or (idx.size and idx.min() < 1):
        return None
    return idx.reshape(-1, 3) - 1


def _faces_general(lines: list[str], path: Path) -> np.ndarray:
    """Faces of any OBJ: polygons fan-triangulated, negative indices resolved, line by line."""
    faces: list[list[int]] = []
    n_verts = 0
    for lineno, line in enumerate(lines, start=1):
        if line.startswith("v "):
            n_verts += 1
        elif line.startswith("f "):
            try:
                idx = [int(tok.split("/", 1)[0]) for tok in line.split()[1:]]
            except ValueError as exc:
                raise InputError(path, f"line {lineno}: malformed face record") from exc
            # OBJ indices are 1-based; negative ones count back from the last vertex read.
            idx = [i - 1 if i > 0 else n_verts + i for i in idx]
            faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    return np.array(faces, dtype=np.int64).reshape(-1, 3)



def _read_plain_obj(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices and faces of an OBJ holding only ``v x y z`` then ``f a b c`` lines, else None.

    That is what ``hoprep export-gt`` writes (:func:`write_obj`). A compiled
    pass checks the layout line by line (a tag, exactly three fields of number characters,
    every ``v`` line before the first ``f`` line), and a second one converts the numbers
    (:func:`_parse_plain_obj`); a number it cannot convert exactly sends the file to numpy's
    conversion, one call per section. About 4x faster than splitting the file into Python
    tokens, which was 2.5x faster than trimesh's per-line regular expressions on a 100k-face
    object, and the same numbers (correctly rounded decimal-to-double conversion, as
    ``float()``). Anything else (normals,
    texture coordinates, ``a/b/c`` faces, quads, comments, blank lines, negative indices,
    CRLF line ends) returns None and goes to the general parser (:func:`_read_general_obj`).
    """
    with open(path, "rb") as fh:
        data = fh.read()
    raw = np.frombuffer(data, dtype=np.uint8)
    n_v, n_f, split = _plain_obj_layout(raw)
    if n_v <= 0 or n_f <= 0:
        return None
    verts, faces, exact = _parse_plain_obj(raw, n_v, n_f)
    if exact:
        return (verts, faces) if faces.min() >= 0 else None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns (does not raise) on an unparsable field
        try:
            verts = np.fromstring(data[:split].replace(b"v", b" "), dtype=np.float64, sep=" ")
            faces = np.fromstring(data[split:].replace(b"f", b" "), dtype=np.int64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    if len(verts) != 3 * n_v or len(faces) != 3 * n_f:
        return None
    faces = faces.reshape(-1, 3) - 1
    return (verts.reshape(-1, 3), faces) if faces.min() >= 0 else None


@numba.njit(cache=True)
def _plain_obj_layout(data: np.ndarray) -> tuple[int, int, int]:
    """``(vertex lines, face lines, byte offset of the first face line)``, or -1s.

    Accepted: lines ``v F F F`` (F: characters of a decimal number) and then ``f I I I`` (I:
    digits), fields separated by spaces, every line ended by a newline.
    """
    n, i = data.shape[0], 0
    n_v = n_f = 0
    split = -1
    while i < n:
        tag = data[i]
        if tag == 118:                               # "v"
            if n_f:
                return -1, -1, -1                    # a vertex after the first face
            n_v += 1
        elif tag == 102:                             # "f"
            if not n_f:
                split = i
            n_f += 1
        else:
            return -1, -1, -1
        i += 1
        fields = 0
        while i < n and data[i] != 10:               # up to the newline
            if data[i] != 32:
                return -1, -1, -1
            while i < n and data[i] == 32:
                i += 1
            if i >= n or data[i] == 10:
                break                                # trailing spaces
            fields += 1
            while i < n and data[i] != 32 and data[i] != 10:
                c = data[i]
                digit = 48 <= c <= 57
                if not (digit or (tag == 118 and (c == 46 or c == 43 or c == 45 or c == 101
                                                  or c == 69))):      # . + - e E
                    return -1, -1, -1
                i += 1
        if fields != 3 or i >= n:                    # three fields, and a newline
            return -1, -1, -1
        i += 1
    return n_v, n_f, split


# Powers of ten exactly representable in float64 (5**22 < 2**53).
_EXACT_POW10 = np.array([float(10 ** k) for k in range(23)])


@numba.njit(cache=True)
def _parse_plain_obj(data: np.ndarray, n_v: int, n_f: int):
    """Convert the fields of a file :func:`_plain_obj_layout` accepted: ``(verts, faces, exact)``.

    A decimal ``[sign] digits [. digits] [(e|E) [sign] digits]`` with at most 15 significant
    digits and a power of ten within 10**±22 is ``m * 10**k`` or ``m / 10**-k`` with both
    operands exact doubles, so the one IEEE operation rounds correctly (Clinger's fast
    path): the double ``float()`` would give. Any other field (more digits, a larger
    exponent, a malformed number) returns ``exact = False``.
    """
    verts = np.empty((n_v, 3))
    faces = np.empty((n_f, 3), dtype=np.int64)
    n, i = data.shape[0], 0
    for row in range(n_v + n_f):
        i += 1                                       # the tag
        for col in range(3):
            while data[i] == 32:
                i += 1
            if row < n_v:
                negative = data[i] == 45
                if data[i] == 45 or data[i] == 43:
                    i += 1
                mantissa, digits, scale, seen_digit, seen_point = 0, 0, 0, False, False
                while i < n and (48 <= data[i] <= 57 or data[i] == 46):
                    if data[i] == 46:
                        if seen_point:
                            return verts, faces, False
                        seen_point = True
                    else:
                        seen_digit = True
                        if mantissa or data[i] != 48:
                            digits += 1
                            if digits > 15:
                                return verts, faces, False
                            mantissa = mantissa * 10 + (data[i] - 48)
                        if seen_point:
                            scale -= 1
                    i += 1
                if not seen_digit:
                    return verts, faces, False
                if i < n and (data[i] == 101 or data[i] == 69):
                    i += 1
                    exp_negative = data[i] == 45
                    if data[i] == 45 or data[i] == 43:
                        i += 1
                    exponent, exp_digits = 0, 0
                    while i < n and 48 <= data[i] <= 57:
                        exponent = min(exponent * 10 + (data[i] - 48), 10000)
                        exp_digits += 1
                        i += 1
                    if exp_digits == 0:
                        return verts, faces, False
                    scale += -exponent if exp_negative else exponent
                if i < n and data[i] != 32 and data[i] != 10:
                    return verts, faces, False       # e.g. a sign inside the number
                if mantissa == 0:
                    value = 0.0
                elif scale >= 0:
                    if scale > 22:
                        return verts, faces, False
                    value = float(mantissa) * _EXACT_POW10[scale]
                else:
                    if scale < -22:
                        return verts, faces, False
                    value = float(mantissa) / _EXACT_POW10[-scale]
                verts[row, col] = -value if negative else value
            else:
                index = 0
                while i < n and 48 <= data[i] <= 57:
                    index = min(index * 10 + (data[i] - 48), 1 << 40)
                    i += 1
                faces[row - n_v, col] = index - 1
        while data[i] != 10:                          # trailing spaces
            i += 1
        i += 1
    return verts, faces, True


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}


def _read_plain_ply(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices and faces of a binary PLY of triangles (what trimesh and gSDF write), else None.

    Accepted: ``format binary_little_endian`` or ``binary_big_endian``, an ``element vertex``
    of scalar properties including x, y and z, then an ``element face`` with the single
    property ``list <count> <index> vertex_indices`` (or ``vertex_index``), every count 3,
    and nothing after the faces. The arrays are read in place by numpy (about 10x faster
    than trimesh's loader, which also hashes them). Anything else (ASCII, quads, more
    elements, texture coordinates) returns None and goes to trimesh.
    """
    with open(path, "rb") as fh:
        data = fh.read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        return None
    lines = data[:end].decode("ascii", "replace").split("\n")[1:]
    order, elements = None, []
    for line in lines:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3:
            order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(words[1])
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            elements[-1][2].append(words[1:])
        else:
            return None
    if order is None or [e[0] for e in elements] != ["vertex", "face"]:
        return None
    (_, n_v, v_props), (_, n_f, f_props) = elements
    try:
        v_dtype = np.dtype([(name, order + _PLY_TYPES[kind]) for kind, name in v_props])
        (kind, count_t, index_t, name), = f_props
        if kind != "list" or name not in ("vertex_indices", "vertex_index"):
            return None
        f_dtype = np.dtype([("n", order + _PLY_TYPES[count_t]),
                            ("i", order + _PLY_TYPES[index_t], 3)])
    except (KeyError, TypeError, ValueError):  # unknown type, a list vertex property, ...
        return None
    body = end + len(b"end_header\n")
    if not {"x", "y", "z"} <= set(v_dtype.names) or n_v == 0 or n_f == 0 \
            or len(data) != body + n_v * v_dtype.itemsize + n_f * f_dtype.itemsize:
        return None
    vertex = np.frombuffer(data, v_dtype, n_v, body)
    face = np.frombuffer(data, f_dtype, n_f, body + n_v * v_dtype.itemsize)
    if not np.all(face["n"] == 3):
        return None
    verts = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float64)
    return verts, face["i"].astype(np.int64)




def obj_bytes(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None,
              uvs: np.ndarray | None = None, decimals: int = 8) -> bytes:
    """Wavefront OBJ text of a triangle mesh (one object, 1-based indices).

    ``normals`` (V, 3) and ``uvs`` (V, 2), when given, are per vertex and share the vertex
    index in every ``f v/vt/vn`` triple.
    """
    fmt = f"%.{decimals}f"
    parts = [_rows(f"v {fmt} {fmt} {fmt}\n", vertices)]
    if uvs is not None:
        parts.append(_rows("vt %.6f %.6f\n", uvs))
    if normals is not None:
        parts.append(_rows("vn %.6f %.6f %.6f\n", normals))
    f1 = np.asarray(faces, dtype=np.int64) + 1
    if normals is not None and uvs is not None:
        parts.append(_rows("f %d/%d/%d %d/%d/%d %d/%d/%d\n", np.repeat(f1, 3, axis=1)))
    else:
        parts.append(_rows("f %d %d %d\n", f1))
    return "".join(parts).encode("ascii")


def _rows(line_fmt: str, arr) -> str:
    """Format every row of ``arr`` with ``line_fmt`` (one C-level % over the whole array)."""
    a = np.asarray(arr)
    values = a.ravel().tolist()
    return (line_fmt * len(a)) % tuple(values)


def write_obj(path: str | Path, vertices, faces, normals=None, uvs=None) -> None:
    """Write an OBJ file atomically (see :func:`obj_bytes`)."""
    write_bytes_atomic(path, obj_bytes(vertices, faces, normals, uvs))
