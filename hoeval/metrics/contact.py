"""Contact and physical plausibility of a predicted hand-object pair (gSDF's eval_contact).

- ``min_sd``: the minimum over the hand's vertices of their signed distance to the object
  mesh (NEGATIVE INSIDE). Contact when ``min_sd <= 0``; penetration depth ``|min_sd|`` then,
  else 0.
- Intersection volume: a regular grid of spacing ``h`` over the intersection of the two
  meshes' axis-aligned bounding boxes, padded by one voxel on each side; the grid points inside
  both meshes times ``h^3``.

Inside is decided by the ``inside_test`` convention: by default the generalised winding number
``|w| >= 0.5`` (non-watertight predictions are handled; exact on closed meshes,
:mod:`hoprep.geometry.inside`), and :func:`winding_contact_measures` computes the three numbers
from inside tests first; otherwise the sign of the mesh's
:class:`~hoprep.geometry.sdf.MeshDistance` (:func:`contact_measures`).

Under ``contact_frame="raw"`` (``--protocol exact``) they are computed on the predicted meshes
as predicted; under ``"aligned"`` (``--protocol gsdf``) on the meshes moved by the hand's
alignment, as gSDF's ``recon.py`` writes them for ``eval_contact.py``. The winding number is
invariant under ``x -> s x + t`` (``s > 0``), so the aligned measures are the raw meshes' inside
tests at the aligned grid mapped back, with the depth times ``s``. gSDF's other steps are
conventions too: ``volume_gate`` (zero volume when no hand vertex is inside the object),
``inside_test="libigl"`` (libigl's default signed distance ``(1 - 2w) d``) and
``grid_dtype="float32"`` (its grid accumulated in float32). Metres inside; cm, cm^3 and % at
the reporting edge.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from hoeval.metrics.registry import MetricSpec, register
from hoprep.geometry import (WINDING_NUMBER, MeshDistance, bounds, farthest_surface_distance,
                             weighted_surface_distance)

__all__ = ["inside_mesh", "min_signed_distance", "penetration_depth_m",
           "aabb_intersection_grid", "intersection_volume_m3", "contact_measures",
           "winding_contact_measures", "evaluate_contact", "LIBIGL"]

# The inside_test convention of libigl's default signed distance (gSDF's eval_contact.py).
LIBIGL = "libigl"
# Above this many query points an inside test uses the winding number (see inside_mesh).
WINDING_BATCH = 20_000

# An inside test, (N, 3) -> (N,) bool (e.g. SampleContext.inside on one mesh).
WindingInside = Callable[[np.ndarray], np.ndarray]


def min_signed_distance(hand_vertices: np.ndarray, obj: MeshDistance) -> float:
    """Minimum signed distance (metres, NEGATIVE INSIDE) of the hand vertices to the object.

    Parameters
    ----------
    hand_vertices : (V, 3) float64
        Predicted hand vertices, metres.
    obj : MeshDistance
        Distance queries on the predicted object mesh.
    """
    return float(np.min(obj.signed_distance(hand_vertices).distance))


def penetration_depth_m(min_sd: float) -> float:
    """``|min_sd|`` when the hand touches or enters the object (``min_sd <= 0``), else 0."""
    return abs(min_sd) if min_sd <= 0 else 0.0


def aabb_intersection_grid(verts_a: np.ndarray, verts_b: np.ndarray,
                           voxel_size_m: float, dtype: str = "float64") -> np.ndarray:
    """Grid points over the intersection of two bounding boxes, padded by one voxel.

    Parameters
    ----------
    verts_a, verts_b : (Va, 3), (Vb, 3) float64
        Vertices of the two meshes, metres.
    voxel_size_m : float
        Grid spacing ``h``, metres.
    dtype : str
        ``float64``: the exact multiples above. ``float32``: gSDF's ``uniform_box_sampling``:
        ``int(((hi + h) - (lo - h)) / h) + 1`` points per axis, each coordinate the previous
        one plus ``h`` in float32 from ``float32(lo - h)``; (0, 3) unless the boxes overlap
        with a positive extent on every axis.

    Returns
    -------
    (N, 3) float64
        Points ``lo - h + k * h`` for ``k = 0 .. floor((hi - lo + 2h) / h)`` on each axis,
        ``[lo, hi]`` the box intersection; (0, 3) when the boxes do not overlap.

    Examples
    --------
    >>> a = np.array([[0.0, 0, 0], [1, 1, 1]]); b = a + 0.5
    >>> aabb_intersection_grid(a, b, 0.5).shape    # [0.5, 1] padded to [0, 1.5]: 4 per axis
    (64, 3)
    """
    if not voxel_size_m > 0:
        raise ValueError(f"voxel size must be > 0 m, got {voxel_size_m}")
    (lo_a, hi_a), (lo_b, hi_b) = bounds(verts_a), bounds(verts_b)
    lo, hi = np.maximum(lo_a, lo_b), np.minimum(hi_a, hi_b)
    if np.any(lo > hi):
        return np.zeros((0, 3))
    h = voxel_size_m
    if dtype == "float32":
        if not np.all(hi > lo):
            return np.zeros((0, 3))
        counts = np.array([int(((hi[k] + h) - (lo[k] - h)) / h) + 1 for k in range(3)])
    else:
        # The small epsilon keeps a grid line that lands on the padded bound by rounding.
        counts = np.floor((hi - lo + 2 * h) / h + 1e-9).astype(int) + 1
    if np.prod(counts.astype(np.float64)) > 5e7:
        raise ValueError(f"intersection grid of {counts.tolist()} points at {h} m is too "
                         "large; use a larger voxel size")
    if dtype == "float32":
        axes = [np.add.accumulate(np.concatenate([[lo[k] - h], np.full(counts[k] - 1, h)])
                                  .astype(np.float32), dtype=np.float32).astype(np.float64)
                for k in range(3)]
    else:
        axes = [lo[k] - h + h * np.arange(counts[k]) for k in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def inside_mesh(mesh: MeshDistance, points: np.ndarray) -> np.ndarray:
    """(N,) bool: points strictly inside a mesh, by its signed distance's sign.

    The sign is the mesh's own method (:class:`hoprep.geometry.sdf.MeshDistance`, chosen by
    the ``inside_test`` convention: winding number by default; ``auto`` gives the exact
    pseudo-normal on closed oriented meshes). Batches over ``WINDING_BATCH`` points go to the
    winding number directly (no closest-point query; it agrees with the pseudo-normal on
    closed meshes).
    """
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    if len(points) > WINDING_BATCH:
        return mesh.contains(points)
    return mesh.signed_distance(points).distance < 0


def intersection_volume_m3(hand: MeshDistance, obj: MeshDistance, voxel_size_m: float) -> float:
    """Volume inside both meshes on the padded bounding-box-intersection grid, m^3.

    Only grid points inside the hand are tested against the object (the expensive test runs
    on the few points that can count).

    Parameters
    ----------
    hand, obj : MeshDistance
        The two meshes (metres).
    voxel_size_m : float
        Grid spacing, metres (0.005 in the gSDF evaluation, 0.001 in HALO's).
    """
    grid = aabb_intersection_grid(hand.vertices, obj.vertices, voxel_size_m)
    in_hand = grid[inside_mesh(hand, grid)]
    return int(np.count_nonzero(inside_mesh(obj, in_hand))) * voxel_size_m ** 3


def contact_measures(hand: MeshDistance, obj: MeshDistance,
                     voxel_size_m: float) -> tuple[float, float]:
    """``(min_sd_m, intersection_volume_m3)`` of a hand-object pair in one object query.

    Equal to :func:`min_signed_distance` and :func:`intersection_volume_m3`, but the hand's
    vertices and the grid points inside the hand go to the object in a single signed-distance
    call, so an open object pays for its winding-number structure once.
    """
    grid = aabb_intersection_grid(hand.vertices, obj.vertices, voxel_size_m)
    in_hand = grid[inside_mesh(hand, grid)]
    if len(in_hand) > WINDING_BATCH:
        return (min_signed_distance(hand.vertices, obj),
                int(np.count_nonzero(inside_mesh(obj, in_hand))) * voxel_size_m ** 3)
    n = len(hand.vertices)
    sd = obj.signed_distance(np.concatenate([hand.vertices, in_hand])).distance
    return float(sd[:n].min()), int(np.count_nonzero(sd[n:] < 0)) * voxel_size_m ** 3


def winding_contact_measures(hand_vertices: np.ndarray, obj_vertices: np.ndarray,
                             hand_inside: WindingInside, obj_inside: WindingInside,
                             obj_depth: Callable[[np.ndarray], float],
                             voxel_size_m: float, frame=None, gate: bool = False,
                             grid_dtype: str = "float64") -> tuple[bool, float, float]:
    """``(touching, penetration_depth_m, intersection_volume_m3)`` by inside tests first.

    The same numbers as :func:`contact_measures` when both meshes' sign is the winding
    number, computed in the order that needs least: the hand's vertices and the grid
    points inside the hand go to the object's inside test in one call; ``obj_depth`` is
    asked only for the vertices inside it: their largest distance to the object's surface
    is ``|min_sd|`` (typically :func:`farthest_surface_distance`). Without such a vertex
    there is no contact and no distance is computed. (A vertex exactly on the surface but
    with ``|w| < 0.5`` would have ``min_sd = 0``, contact; here it is not inside: a set of
    measure zero.)

    Parameters
    ----------
    hand_vertices, obj_vertices : (Vh, 3), (Vo, 3) float64
        Predicted hand and object vertices, metres.
    hand_inside, obj_inside : callable
        Inside tests of the two meshes, (N, 3) -> (N,) bool.
    obj_depth : callable
        (N, 3) points -> their largest unsigned distance to the object mesh, metres.
    voxel_size_m : float
        Grid spacing of the intersection volume, metres (in the measured frame).
    frame : Similarity or None
        Measure the pair moved by ``x -> frame.scale * x + frame.shift`` (None: as given):
        the grid is laid over the moved meshes and mapped back for the inside tests (which
        the move does not change), and the depth is ``frame.scale`` times the one found.
    gate : bool
        Zero volume when no hand vertex is inside the object (gSDF's ``eval_contact.py``).
    grid_dtype : str
        The grid's arithmetic (:func:`aabb_intersection_grid`).
    """
    scale, shift = (1.0, np.zeros(3)) if frame is None else (frame.scale, frame.shift)
    moved = frame is not None and (scale != 1.0 or np.any(shift != 0))
    if moved:
        grid = aabb_intersection_grid(hand_vertices * scale + shift, obj_vertices * scale + shift,
                                      voxel_size_m, grid_dtype)
        grid = (grid - shift) / scale
    else:
        grid = aabb_intersection_grid(hand_vertices, obj_vertices, voxel_size_m, grid_dtype)
    in_hand = grid[hand_inside(grid)] if len(grid) else grid
    n = len(hand_vertices)
    in_obj = obj_inside(np.concatenate([hand_vertices, in_hand]))
    volume = int(np.count_nonzero(in_obj[n:])) * voxel_size_m ** 3
    entering = hand_vertices[in_obj[:n]]
    if len(entering) == 0:
        return False, 0.0, 0.0 if gate else volume
    return True, scale * float(obj_depth(entering)), volume


@register("contact",
          [MetricSpec("contact_ratio_pct", "%", True,
                      "hand touches or enters the object (100 or 0 per sample)"),
           MetricSpec("pen_depth_cm", "cm", False, "penetration depth |min signed distance|"),
           MetricSpec("intersect_vol_cm3", "cm^3", False, "hand-object intersection volume")],
          ("voxel_size_m", "inside_test", "contact_frame", "volume_gate", "grid_dtype"))
def evaluate_contact(sample) -> dict:
    """Contact metrics of the predicted pair (sample: a SampleContext); %, cm, cm^3."""
    names = ("contact_ratio_pct", "pen_depth_cm", "intersect_vol_cm3")

    def compute():
        conv = sample.conv
        if conv.inside_test in (WINDING_NUMBER, LIBIGL):
            obj = sample.mesh("pred", "obj")
            touching, depth, volume = winding_contact_measures(
                sample.mesh("pred", "hand").vertices, obj.vertices,
                *_inside_and_depth(sample, obj), conv.voxel_size_m, sample.contact_frame(),
                conv.volume_gate, conv.grid_dtype)
        else:
            if conv.contact_frame != "raw" or conv.volume_gate or conv.grid_dtype != "float64":
                raise ValueError(f"inside_test {conv.inside_test!r} measures raw meshes only "
                                 "(contact_frame raw, no volume gate, float64 grid)")
            min_sd, volume = contact_measures(
                sample.mesh_distance("pred", "hand"), sample.mesh_distance("pred", "obj"),
                sample.conv.voxel_size_m)
            touching, depth = min_sd <= 0, penetration_depth_m(min_sd)
        return {"contact_ratio_pct": 100.0 if touching else 0.0,
                "pen_depth_cm": 100.0 * depth,
                "intersect_vol_cm3": 1e6 * volume}
    return sample.guard(names, compute)


def _inside_and_depth(sample, obj):
    """The hand and object inside tests and the depth function of the convention."""
    if sample.conv.inside_test == WINDING_NUMBER:
        return (lambda p: sample.inside("pred", "hand", p),
                lambda p: sample.inside("pred", "obj", p),
                lambda p: farthest_surface_distance(
                    obj.vertices, obj.faces, p, sample.surface_distance_bound("pred", "obj", p)))
    # libigl's default signed distance (1 - 2w) d: inside where w > 0.5, depth (2w - 1) d.
    # winding_contact_measures asks the object about the hand's vertices first, in one call
    # with the grid points, and then for the depth of those of them inside: their winding
    # numbers are that call's (kept here, not computed twice).
    n_hand = len(sample.mesh("pred", "hand").vertices)
    seen = {}

    def obj_inside(p):
        seen["w"] = sample.winding("pred", "obj", p)
        return seen["w"] > 0.5

    def depth(p):
        w = seen["w"][:n_hand]
        weights = 2.0 * w[w > 0.5] - 1.0
        if len(weights) != len(p):
            weights = 2.0 * sample.winding("pred", "obj", p) - 1.0
        return weighted_surface_distance(obj.vertices, obj.faces, p, weights,
                                         sample.surface_distance_bound("pred", "obj", p))
    return lambda p: sample.winding("pred", "hand", p) > 0.5, obj_inside, depth
