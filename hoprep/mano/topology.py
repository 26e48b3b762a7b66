"""Mesh topology of the MANO hand: the wrist opening, its closing faces, per-face part labels."""

from __future__ import annotations

import numpy as np

# MANO's 16 joints: 0 wrist; 1-3 index; 4-6 middle; 7-9 little; 10-12 ring; 13-15 thumb.
# Coarse part codes of docs/sample-format.md#part-labels: 0 palm, 1 thumb, 2 index, 3 middle, 4 ring,
# 5 little. MANO finger (index, middle, little, ring, thumb) -> coarse code:
_MANO_FINGER_TO_COARSE = np.array([2, 3, 5, 4, 1])
PALM_CONTACT = 6


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Boundary loops of an oriented triangle mesh.

    Parameters
    ----------
    faces : (F, 3) int
        Consistently oriented triangles.

    Returns
    -------
    list of (n_i,) int64
        One array per loop, ordered so that ``loop[i] -> loop[i + 1]`` is the direction in
        which the mesh's own faces use each boundary edge; each loop starts at its smallest
        vertex index, and loops are sorted by that index.
    """
    faces = np.asarray(faces, dtype=np.int64)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = edges[:, 0] * (edges.max() + 1) + edges[:, 1]
    rkey = edges[:, 1] * (edges.max() + 1) + edges[:, 0]
    boundary = edges[~np.isin(key, rkey)]
    return chain_loops(boundary)


def chain_loops(edges) -> list[np.ndarray]:
    """Chain directed edges ``a -> b`` (each vertex starting at most one) into closed loops.

    Parameters
    ----------
    edges : (E, 2) int or iterable of pairs

    Returns
    -------
    list of (n_i,) int64
        Each loop starts at its smallest vertex and follows the edges; sorted by that vertex.

    Raises
    ------
    ValueError
        A vertex starts two edges, or the edges do not close into loops.
    """
    pairs = [(int(a), int(b)) for a, b in edges]
    nxt = dict(pairs)
    if len(nxt) != len(pairs):
        raise ValueError("the boundary is not manifold (a vertex starts two boundary edges)")
    loops = []
    remaining = set(nxt)
    while remaining:
        start = min(remaining)
        loop = [start]
        while nxt.get(loop[-1], start) != start:
            loop.append(nxt[loop[-1]])
        if loop[-1] not in nxt:
            raise ValueError("the boundary edges do not close into loops")
        remaining.difference_update(loop)
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def _min_angles(points: np.ndarray, tris: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Smallest angle (degrees) of each triangle, negative when it faces against ``normal``."""
    p = points[tris]
    angles = []
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        u, w = p[:, b] - p[:, a], p[:, c] - p[:, a]
        cos = np.einsum("ij,ij->i", u, w) / np.maximum(
            np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1), 1e-300)
        angles.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    smallest = np.min(angles, axis=0)
    facing = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]) @ normal
    return np.where(facing > 0, smallest, -1.0)


def close_loop(loop: np.ndarray, vertices: np.ndarray | None = None) -> np.ndarray:
    """Triangles (n - 2, 3) that close a boundary loop without adding a vertex.

    With ``vertices``, the triangulation is the one whose smallest angle is largest (then the
    largest sum of the triangles' smallest angles; angles rounded to 0.01 degree so that ties
    break the same way on every machine), among those whose triangles all face the rim's
    outward direction (its Newell normal): no sliver, so small deformations of the rim in a
    posed hand cannot turn a cap face around. Exact dynamic programming over the polygon,
    O(n^3). Without ``vertices``, a zig-zag strip (alternating from both ends). Either way the
    triangles use every rim edge in the direction opposite to the mesh's, so the closed mesh
    stays consistently oriented.
    """
    poly = np.asarray(loop, dtype=np.int64)[::-1]
    n = len(poly)
    if vertices is None or n < 4:
        return _strip(poly)
    pts = np.asarray(vertices, dtype=np.float64)[poly]
    normal = np.cross(pts, np.roll(pts, -1, axis=0)).sum(axis=0)
    # best[i][j]: (smallest angle, sum of smallest angles, split k) of the polygon i..j.
    best: dict[tuple[int, int], tuple[float, float, int]] = {
        (i, i + 1): (np.inf, 0.0, -1) for i in range(n - 1)}
    for span in range(2, n):
        for i in range(n - span):
            j = i + span
            ks = np.arange(i + 1, j)
            tris = np.stack([np.full_like(ks, i), ks, np.full_like(ks, j)], axis=1)
            quality = np.round(_min_angles(pts, tris, normal), 2)
            choice = None
            for k, q in zip(ks.tolist(), quality.tolist()):
                left, right = best[(i, k)], best[(k, j)]
                score = (min(q, left[0], right[0]), round(q + left[1] + right[1], 2))
                if choice is None or score > choice[:2]:
                    choice = score + (k,)
            best[(i, j)] = choice
    tris, todo = [], [(0, n - 1)]
    while todo:
        i, j = todo.pop()
        k = best[(i, j)][2]
        if k < 0:
            continue
        tris.append((poly[i], poly[k], poly[j]))
        todo += [(i, k), (k, j)]
    return np.asarray(sorted(tris), dtype=np.int64).reshape(-1, 3)


def _strip(poly: np.ndarray) -> np.ndarray:
    """Zig-zag strip triangulation of a polygon given in closing order."""
    i, j = 0, len(poly) - 1
    tris = []
    while j - i >= 2:
        tris.append((poly[i], poly[i + 1], poly[j]))
        i += 1
        if j - i >= 2:
            tris.append((poly[i], poly[j - 1], poly[j]))
            j -= 1
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def closed_faces(faces: np.ndarray, vertices: np.ndarray | None = None) -> np.ndarray:
    """The faces plus those closing the mesh's single boundary loop (MANO: 1538 + 14 = 1552).

    ``vertices`` (the rest pose; MANO: ``v_template``) choose the closing triangles without
    slivers (:func:`close_loop`); without them the closing is a zig-zag strip.

    Raises
    ------
    ValueError
        The mesh does not have exactly one boundary loop.
    """
    loops = boundary_loops(faces)
    if len(loops) != 1:
        raise ValueError(f"expected one boundary loop (the wrist), found {len(loops)}")
    return np.concatenate([np.asarray(faces, dtype=np.int64), close_loop(loops[0], vertices)])


def face_part_labels(model) -> np.ndarray:
    """Per-face part labels of the closed hand, derived from the skinning weights.

    Parameters
    ----------
    model : ManoModel
        Uses ``model.weights`` (778, 16), ``model.faces`` (1538, 3), ``model.faces_closed``.

    Returns
    -------
    (len(faces_closed), 4) int32
        Column 0: coarse part (0 palm, 1 thumb, 2 index, 3 middle, 4 ring, 5 little);
        column 1: fine part, 0 palm, else ``3 * (coarse - 1) + segment + 1`` with segment
        0 distal (the tip), 1 middle, 2 proximal, as the Grasping Field / gSDF face-label
        table numbers them, so 1-3 thumb ... 13-15 little; column 2: contact
        region, 1-5 the finger (thumb ... little), 6 palm, 0 on the wrist-closing faces;
        column 3: 1 on the wrist-closing faces. A face belongs to the joint with the largest
        summed weight over its three vertices (ties: the lower joint index).
    """
    weights = np.asarray(model.weights)
    n_open = len(model.faces)
    closed = np.asarray(model.faces_closed)
    joint = np.argmax(weights[closed].sum(axis=1), axis=1)
    finger = (joint - 1) // 3
    on_finger = joint > 0
    coarse = np.where(on_finger, _MANO_FINGER_TO_COARSE[np.clip(finger, 0, 4)], 0)
    # MANO lists each finger's joints base to distal; the reference numbers segments from the tip.
    segment = 2 - (joint - 1) % 3
    fine = np.where(on_finger, 3 * (coarse - 1) + segment + 1, 0)
    contact = np.where(on_finger, coarse, PALM_CONTACT)
    labels = np.stack([coarse, fine, contact, np.zeros_like(coarse)], axis=1)
    labels[n_open:] = (0, 0, 0, 1)
    return labels.astype(np.int32)
