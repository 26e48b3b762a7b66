"""The geometry and topology of the license-free stand-in hand (a plausible right hand, metres).

Construction (all integer bookkeeping, so the result is exact and deterministic):

1. The palm is the quad grid on the surface of a box, ``NX x NY x NZ`` cells.
2. Rectangular patches of cells are cut out of it: one at the wrist end (perimeter 16 vertices),
   four on the knuckle end (fingers) and one on the thumb side.
3. Every finger patch gets a tube of vertex rings, one ring vertex per patch-boundary vertex, that
   ends in a fan cap (the fingertip vertex; the middle finger has two tip vertices, MANO's 444
   and 445). The wrist patch gets a 16-triangle fan to one centre vertex.

That closed genus-0 mesh has 779 vertices (so 1554 triangles); deleting the wrist centre leaves
MANO's topology: 778 vertices, 1538 faces, one 16-vertex boundary loop. Finally the vertices are
permuted so that the fingertip vertices land on MANO's indices.

Frame (as the MANO right hand): wrist near the origin, fingers along -x, back of the hand +y,
thumb towards +z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hoprep.mano.topology import chain_loops

# Grid of the palm box (cells) and its size in metres.
NX, NY, NZ = 9, 3, 11
PALM_LENGTH_M, PALM_THICKNESS_M, PALM_WIDTH_M = 0.090, 0.026, 0.082

# MANO finger order of the kinematic tree: index, middle, little, ring, thumb (joints 1-15).
FINGERS = ("index", "middle", "little", "ring", "thumb")
TIP_INDEX = {"thumb": (745,), "index": (317,), "middle": (444, 445), "ring": (556,), "little": (673,)}


@dataclass(frozen=True)
class FingerSpec:
    """One finger: where it leaves the palm, its direction and its three segment lengths (m)."""

    name: str
    face: tuple[int, int]            # (axis, side) of the box face the patch is on
    cells: tuple[tuple[int, int], tuple[int, int]]  # cell ranges along the face's two axes
    direction: tuple[float, float, float]
    lengths: tuple[float, float, float]   # base->joint2, joint2->joint3, joint3->tip
    rings: tuple[int, int, int]           # rings per segment (fixes the vertex count)
    radius: tuple[float, float]           # ring radius at the base and at the tip


_KNUCKLE = (0, 1)
FINGER_SPECS = (
    FingerSpec("index", _KNUCKLE, ((0, 3), (0, 2)), (-1.0, 0.0, 0.10), (0.040, 0.025, 0.022),
               (4, 3, 3), (0.0085, 0.0070)),
    FingerSpec("middle", _KNUCKLE, ((0, 3), (3, 5)), (-1.0, 0.0, 0.0), (0.044, 0.028, 0.023),
               (4, 4, 3), (0.0088, 0.0072)),
    FingerSpec("little", _KNUCKLE, ((0, 3), (9, 11)), (-1.0, 0.0, -0.22), (0.033, 0.020, 0.020),
               (3, 3, 2), (0.0072, 0.0060)),
    FingerSpec("ring", _KNUCKLE, ((0, 3), (6, 8)), (-1.0, 0.0, -0.10), (0.041, 0.026, 0.022),
               (4, 3, 3), (0.0082, 0.0068)),
    # The thumb leaves the +z side of the palm near the wrist, towards the fingers and the palm.
    FingerSpec("thumb", (2, 0), ((2, 4), (0, 3)), (-0.70, -0.30, 0.65), (0.020, 0.030, 0.026),
               (3, 3, 2), (0.0100, 0.0078)),
)
WRIST_PATCH = ((0, 0), ((0, 3), (3, 8)))   # face (axis, side), cells along (y, z): perimeter 16


@dataclass
class StandinMesh:
    """The stand-in surface with the bookkeeping the skinning and blend shapes need.

    Attributes
    ----------
    vertices : (778, 3) float64
        Rest-pose positions, metres.
    faces : (1538, 3) int64
        Triangles, outward-oriented; the wrist is left open.
    finger : (778,) int64
        Index into ``FINGERS`` for tube and tip vertices, -1 for palm vertices.
    arc_m : (778,) float64
        Distance along the finger axis from the finger's base (palm: 0).
    radial : (778, 3) float64
        Unit outward direction of the vertex about its finger axis (palm: zero).
    axis_m : (778, 3) float64
        The point of the finger axis the vertex's ring is centred on (palm: the vertex).
    loops : dict
        Vertex index arrays: ``"wrist"`` (the rim), ``"<finger>/base"`` (patch boundary) and
        ``"<finger>/ring<k>"`` for every tube ring, ``"<finger>/tip"``.
    bases : dict
        ``finger -> (base point (3,), unit patch normal (3,), unit final direction (3,))``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    finger: np.ndarray
    arc_m: np.ndarray
    radial: np.ndarray
    axis_m: np.ndarray
    loops: dict
    bases: dict


class _Builder:
    """Grows a polygon mesh (triangles and quads) together with per-vertex bookkeeping."""

    def __init__(self):
        self.points: list[np.ndarray] = []
        self.finger: list[int] = []
        self.arc: list[float] = []
        self.radial: list[np.ndarray] = []
        self.axis: list[np.ndarray] = []
        self.polys: list[tuple[int, ...]] = []

    def add(self, p, finger=-1, arc=0.0, radial=(0.0, 0.0, 0.0), axis=None) -> int:
        self.points.append(np.asarray(p, dtype=np.float64))
        self.finger.append(finger)
        self.arc.append(float(arc))
        self.radial.append(np.asarray(radial, dtype=np.float64))
        self.axis.append(self.points[-1] if axis is None else np.asarray(axis, dtype=np.float64))
        return len(self.points) - 1

    def tube(self, loop: list[int], ring_points: np.ndarray, finger: int, arc: float,
             radial: np.ndarray, axis: np.ndarray) -> list[int]:
        """Add one ring joined to ``loop`` by quads; return the new ring (same orientation).

        ``loop[i] -> loop[i+1]`` is the direction in which the existing faces use each edge,
        so the new quad must use it backwards.
        """
        ring = [self.add(p, finger, arc, r, axis) for p, r in zip(ring_points, radial)]
        n = len(loop)
        for i in range(n):
            j = (i + 1) % n
            self.polys.append((loop[j], loop[i], ring[i], ring[j]))
        return ring

    def fan(self, loop: list[int], centre: int) -> None:
        n = len(loop)
        for i in range(n):
            self.polys.append((loop[(i + 1) % n], loop[i], centre))


def _palm_position(g: np.ndarray) -> np.ndarray:
    """Map integer box-grid coordinates (i, j, k) to metres (a proper rotation: no flip)."""
    i, j, k = (g[:, m].astype(np.float64) for m in range(3))
    # Fraction of the width across the palm; on the wrist face the opening takes 90 % of it and
    # the columns beside it are squeezed, so the rim looks like a forearm cut, as in MANO.
    lo, hi = WRIST_PATCH[1][1]
    uniform = k / NZ - 0.5
    squeezed = np.interp(k, [0, lo, hi, NZ], [-0.5, -0.45, 0.45, 0.5])
    frac = np.where(i == 0, squeezed, uniform)
    # Towards the wrist the palm narrows and thickens.
    toward_wrist = np.clip(1.0 - i / 4.0, 0.0, 1.0) ** 2
    u, w = _round_cross_section(2.0 * (j / NY - 0.5), -2.0 * frac)
    x = -i / NX * PALM_LENGTH_M
    y = 0.5 * u * PALM_THICKNESS_M * (1.0 + 0.35 * toward_wrist)
    z = 0.5 * w * PALM_WIDTH_M * (1.0 - 0.30 * toward_wrist)
    return np.stack([x, y, z], axis=1)


def _round_cross_section(u: np.ndarray, w: np.ndarray, power: float = 3.0):
    """Map the square [-1, 1]^2 onto the superellipse |u|^p + |w|^p <= 1, ray by ray.

    The map is homogeneous of degree one, so the box's end faces shrink with their rims and
    the palm loses its sharp edges without any vertex changing side.
    """
    extent = np.maximum(np.abs(u), np.abs(w))
    safe = np.where(extent > 0, extent, 1.0)
    on_square_u, on_square_w = u / safe, w / safe
    k = (np.abs(on_square_u) ** power + np.abs(on_square_w) ** power) ** (-1.0 / power)
    return u * k, w * k


_FACE_AXES = {0: (1, 2), 1: (2, 0), 2: (0, 1)}   # (b, c) with e_b x e_c = e_a


def _box_quads(b: _Builder) -> dict:
    """Add the palm box's surface vertices and quads; return ``{(axis, side, cb, cc): poly}``."""
    shape = (NX + 1, NY + 1, NZ + 1)
    grid = np.indices(shape).reshape(3, -1).T
    on_surface = ((grid == 0) | (grid == np.array(shape) - 1)).any(axis=1)
    grid = grid[on_surface]
    index = -np.ones(shape, dtype=np.int64)
    pos = _palm_position(grid)
    for g, p in zip(grid, pos):
        index[tuple(g)] = b.add(p)
    cells = {}
    dims = (NX, NY, NZ)
    for axis in range(3):
        ax_b, ax_c = _FACE_AXES[axis]
        for side in (0, 1):
            for cb in range(dims[ax_b]):
                for cc in range(dims[ax_c]):
                    corner = np.zeros(3, dtype=np.int64)
                    corner[axis] = side * dims[axis]
                    corner[ax_b], corner[ax_c] = cb, cc
                    eb, ec = np.eye(3, dtype=np.int64)[ax_b], np.eye(3, dtype=np.int64)[ax_c]
                    quad = [corner, corner + eb, corner + eb + ec, corner + ec]
                    ids = tuple(int(index[tuple(q)]) for q in quad)
                    cells[(axis, side, cb, cc)] = ids if side == 1 else ids[::-1]
    return cells


def _cut_patch(cells: dict, face: tuple[int, int], ranges) -> list[int]:
    """Remove a rectangle of cells; return its boundary loop as the remaining faces use it."""
    axis, side = face
    (b0, b1), (c0, c1) = ranges
    removed = [cells.pop((axis, side, cb, cc)) for cb in range(b0, b1) for cc in range(c0, c1)]
    directed = {(q[m], q[(m + 1) % 4]) for q in removed for m in range(4)}
    # Boundary edges of the patch, reversed: that is how the faces around the hole use them.
    loops = chain_loops(sorted((b, a) for (a, b) in directed if (b, a) not in directed))
    if len(loops) != 1:
        raise AssertionError("patch boundary is not a single loop")
    return loops[0].tolist()


def smoothstep(t: np.ndarray | float) -> np.ndarray:
    """3t^2 - 2t^3 on [0, 1], clamped outside: a C1 ramp from 0 to 1."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _ring_arcs(spec: FingerSpec) -> np.ndarray:
    """Arc lengths of the tube rings; a ring lies exactly on each of the two distal joints."""
    (l1, l2, l3), (n1, n2, n3) = spec.lengths, spec.rings
    cap = 0.35 * spec.radius[1]
    return np.concatenate([l1 * np.arange(1, n1 + 1) / n1,
                           l1 + l2 * np.arange(1, n2 + 1) / n2,
                           l1 + l2 + (l3 - cap) * np.arange(1, n3 + 1) / n3])


_TURN_M = 0.02   # arc over which a finger turns from its patch normal to its direction


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector ``a`` to unit vector ``b`` (not -a)."""
    v, c = np.cross(a, b), float(a @ b)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def _finger_axis(base: np.ndarray, normal: np.ndarray, direction: np.ndarray, arcs: np.ndarray):
    """Points and unit tangents of a finger's axis at the given arc lengths.

    The axis leaves the palm along the patch normal and turns smoothly to ``direction`` over
    ``_TURN_M``, so a finger leaving the palm at a slant (the thumb) does not cut into it.
    """
    grid = np.linspace(0.0, arcs.max(), 512)
    blend = smoothstep(grid / _TURN_M)[:, None]
    tangent = (1.0 - blend) * normal + blend * direction
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    steps = 0.5 * (tangent[1:] + tangent[:-1]) * np.diff(grid)[:, None]
    points = base + np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    at = np.stack([np.interp(arcs, grid, points[:, m]) for m in range(3)], axis=1)
    tan = np.stack([np.interp(arcs, grid, tangent[:, m]) for m in range(3)], axis=1)
    return at, tan / np.linalg.norm(tan, axis=1, keepdims=True)


def _loop_polar(loop_pos: np.ndarray, base: np.ndarray, palm_centre: np.ndarray):
    """Outward patch normal, an in-plane frame (e1, e2), and each loop vertex's angle/radius.

    Angles are unwrapped so that they increase (or decrease) monotonically along the loop.
    """
    offsets = loop_pos - base
    normal = np.linalg.svd(offsets)[2][2]
    normal *= np.sign(normal @ (base - palm_centre))
    e1 = offsets[0] - (offsets[0] @ normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    angle = np.unwrap(np.arctan2(offsets @ e2, offsets @ e1))
    radius = np.linalg.norm(offsets - np.outer(offsets @ normal, normal), axis=1)
    return normal, e1, e2, angle, radius


def _add_finger(b: _Builder, cells: dict, f: int, spec: FingerSpec, loops: dict, bases: dict,
                palm_centre: np.ndarray) -> None:
    loop = _cut_patch(cells, spec.face, spec.cells)
    loop_pos = np.array([b.points[v] for v in loop])
    base = loop_pos.mean(axis=0)
    normal, e1, e2, angle, rho = _loop_polar(loop_pos, base, palm_centre)
    direction = np.asarray(spec.direction) / np.linalg.norm(spec.direction)
    n = len(loop)
    uniform = angle[0] + np.sign(angle[-1] - angle[0]) * 2.0 * np.pi * np.arange(n) / n
    length = float(sum(spec.lengths))
    arcs = _ring_arcs(spec)
    centres, tangents = _finger_axis(base, normal, direction, np.append(arcs, length))
    r0, r1 = spec.radius
    loops[f"{spec.name}/base"], bases[spec.name] = loop, (base, normal, direction)
    ring = loop
    for k, s in enumerate(arcs):
        radius = r0 + (r1 - r0) * s / length
        # Rounded tip: the last rings shrink like a hemisphere of the tip radius.
        over = max(0.0, s - (length - r1)) / r1
        radius *= np.sqrt(max(0.0, 1.0 - over * over))
        # Near the palm a ring keeps the patch's outline, then becomes round; blending in polar
        # coordinates keeps the angles monotone, so the tube never folds.
        t = smoothstep(s / 0.012)
        phi = (1.0 - t) * angle + t * uniform
        rot = _rotation_between(normal, tangents[k])
        radial = (np.outer(np.cos(phi), e1) + np.outer(np.sin(phi), e2)) @ rot.T
        pts = centres[k] + (((1.0 - t) * rho + t * radius)[:, None]) * radial
        ring = b.tube(ring, pts, f, s, radial, centres[k])
        loops[f"{spec.name}/ring{k}"] = ring
    _cap(b, ring, f, spec, centres[-1], tangents[-1], length, loops)


def _cap(b: _Builder, ring: list[int], f: int, spec: FingerSpec, tip: np.ndarray,
         tangent: np.ndarray, length: float, loops: dict) -> None:
    """Close a finger with its tip vertex (a fan), or two tip vertices for the middle finger."""
    if len(TIP_INDEX[spec.name]) == 1:
        centre = b.add(tip, f, length, tangent, tip)
        b.fan(ring, centre)
        loops[f"{spec.name}/tip"] = [centre]
        return
    # MANO's middle finger has two tip vertices (444, 445): each fans half of the last ring.
    n = len(ring)
    half = n // 2
    side = np.mean([b.points[v] for v in ring[1:half]], axis=0) - tip
    side -= (side @ tangent) * tangent
    side /= np.linalg.norm(side)
    tip_a = b.add(tip + 0.0015 * side, f, length, tangent, tip)
    tip_b = b.add(tip - 0.0015 * side, f, length, tangent, tip)
    for i in range(n):
        b.polys.append((ring[(i + 1) % n], ring[i], tip_a if i < half else tip_b))
    b.polys.append((ring[half], tip_a, tip_b))
    b.polys.append((ring[0], tip_b, tip_a))
    loops[f"{spec.name}/tip"] = [tip_a, tip_b]


def _triangulate(polys: list[tuple[int, ...]]) -> np.ndarray:
    tris = []
    for p in polys:
        tris.append((p[0], p[1], p[2]))
        if len(p) == 4:
            tris.append((p[0], p[2], p[3]))
    return np.asarray(tris, dtype=np.int64)


def build_standin_mesh() -> StandinMesh:
    """Build the stand-in right hand: 778 vertices, 1538 faces, a 16-vertex wrist opening.

    Returns
    -------
    StandinMesh
        Geometry (metres) and the bookkeeping used for weights, regressor and blend shapes.
    """
    b = _Builder()
    cells = _box_quads(b)
    loops: dict = {}
    bases: dict = {}
    rim = _cut_patch(cells, *WRIST_PATCH)
    centre = b.add(np.mean([b.points[v] for v in rim], axis=0))
    b.fan(rim, centre)
    palm_centre = np.mean(b.points, axis=0)
    for f, spec in enumerate(FINGER_SPECS):
        _add_finger(b, cells, f, spec, loops, bases, palm_centre)
    b.polys.extend(cells.values())
    faces = _triangulate(b.polys)
    # The grid points inside the cut patches belong to no face any more.
    used = np.unique(faces)
    n_closed = len(used)
    if n_closed != 779 or len(faces) != 2 * n_closed - 4 or len(rim) != 16:
        raise AssertionError(f"stand-in construction gave {n_closed} vertices, {len(faces)} faces")
    # Drop the wrist centre, then move the fingertip vertices onto MANO's indices.
    faces = faces[~(faces == centre).any(axis=1)]
    tips = {}
    for spec in FINGER_SPECS:
        for target, old in zip(TIP_INDEX[spec.name], loops[f"{spec.name}/tip"]):
            tips[target] = old
    others = iter(v for v in used.tolist() if v != centre and v not in tips.values())
    new_to_old = np.array([tips[n] if n in tips else next(others) for n in range(n_closed - 1)])
    old_to_new = -np.ones(len(b.points), dtype=np.int64)
    old_to_new[new_to_old] = np.arange(n_closed - 1)
    loops = {name: old_to_new[np.asarray(ids, dtype=np.int64)] for name, ids in loops.items()}
    loops["wrist"] = old_to_new[np.asarray(rim, dtype=np.int64)]
    points = np.asarray(b.points)[new_to_old]
    return StandinMesh(vertices=points, faces=old_to_new[faces],
                       finger=np.asarray(b.finger, dtype=np.int64)[new_to_old],
                       arc_m=np.asarray(b.arc)[new_to_old],
                       radial=np.asarray(b.radial)[new_to_old],
                       axis_m=np.asarray(b.axis)[new_to_old], loops=loops, bases=bases)
