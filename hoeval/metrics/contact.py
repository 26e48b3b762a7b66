"""Contact and physical plausibility of a predicted hand-object pair (gSDF's eval_contact).

- ``min_sd``: the minimum over the hand's vertices of their signed distance to the object
  mesh (NEGATIVE INSIDE). Contact when ``min_sd <= 0``; penetration depth ``|min_sd|`` then,
  else 0.
- Intersection volume: a regular grid of spacing ``h`` over the intersection of the two
  meshes' axis-aligned bounding boxes, padded by one voxel on each side; the grid points inside
  both meshes times ``h^3``.

Inside is decided by the ``inside_test`` convention: by default the generalised winding number
``|w| >= 0.5`` (non-watertight predictions are handled; exact on closed meshes,
:mod:`hoeval.metrics.inside`), and :func:`winding_contact_measures` computes the three numbers
from inside tests first; otherwise the sign of the mesh's
:class:`~hoprep.geometry.sdf.MeshDistance` (:func:`contact_measures`).

Both are computed on the predicted meshes as predicted (no alignment: a scale would change the
depth and the volume). Metres inside; cm, cm^3 and % at the reporting edge.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from hoeval.metrics.registry import MetricSpec, register
from hoprep.geometry.sdf import WINDING_NUMBER, MeshDistance
from hoprep.geometry._arrays import bounds

__all__ = ["inside_mesh", "min_signed_distance", "penetration_depth_m",
           "aabb_intersection_grid", "intersection_volume_m3", "contact_measures",
           "winding_contact_measures", "evaluate_contact"]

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
                           voxel_size_m: float) -> np.ndarray:
    """Grid points over the intersection of two bounding boxes, padded by one voxel.

    Parameters
    ----------
    verts_a, verts_b : (Va, 3), (Vb, 3) float64
        Vertices of the two meshes, metres.
    voxel_size_m : float
        Grid spacing ``h``, metres.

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
    # The small epsilon keeps a grid line that lands on the padded bound by float rounding.
    counts = np.floor((hi - lo + 2 * h) / h + 1e-9).astype(int) + 1
    if np.prod(counts.astype(np.float64)) > 5e7:
        raise ValueError(f"intersection grid of {counts.tolist()} points at {h} m is too "
                         "large; use a larger voxel size")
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
                             obj_distance: Callable[[np.ndarray], np.ndarray],
                             voxel_size_m: float) -> tuple[bool, float, float]:
    """``(touching, penetration_depth_m, intersection_volume_m3)`` by inside tests first.

    The same numbers as :func:`contact_measures` when both meshes' sign is the winding
    number, computed in the order that needs least: the hand's vertices and the grid
    points inside the hand go to the object's inside test in one call; the distances to
    the object (``obj_distance``: unsigned, (N, 3) -> (N,), typically a
    :class:`~hoprep.geometry.sdf.MeshDistance` built on demand) are asked only for the
    vertices inside it, whose largest distance is ``|min_sd|``. Without such a vertex there
    is no contact and no distance is computed. (A vertex exactly on the surface but with
    ``|w| < 0.5`` would have ``min_sd = 0``, contact; here it is not inside: a set of
    measure zero.)

    Parameters
    ----------
    hand_vertices, obj_vertices : (Vh, 3), (Vo, 3) float64
        Predicted hand and object vertices, metres.
    hand_inside, obj_inside : callable
        Inside tests of the two meshes, (N, 3) -> (N,) bool.
    obj_distance : callable
        Unsigned distance to the object mesh, metres.
    voxel_size_m : float
        Grid spacing of the intersection volume, metres.
    """
    grid = aabb_intersection_grid(hand_vertices, obj_vertices, voxel_size_m)
    in_hand = grid[hand_inside(grid)] if len(grid) else grid
    n = len(hand_vertices)
    in_obj = obj_inside(np.concatenate([hand_vertices, in_hand]))
    volume = int(np.count_nonzero(in_obj[n:])) * voxel_size_m ** 3
    entering = hand_vertices[in_obj[:n]]
    if len(entering) == 0:
        return False, 0.0, volume
    return True, float(np.max(obj_distance(entering))), volume


@register("contact",
          [MetricSpec("contact_ratio_pct", "%", True,
                      "hand touches or enters the object (100 or 0 per sample)"),
           MetricSpec("pen_depth_cm", "cm", False, "penetration depth |min signed distance|"),
           MetricSpec("intersect_vol_cm3", "cm^3", False, "hand-object intersection volume")],
          ("voxel_size_m", "inside_test"))
def evaluate_contact(sample) -> dict:
    """Contact metrics of the predicted pair (sample: a SampleContext); %, cm, cm^3."""
    names = ("contact_ratio_pct", "pen_depth_cm", "intersect_vol_cm3")

    def compute():
        if sample.conv.inside_test == WINDING_NUMBER:
            touching, depth, volume = winding_contact_measures(
                sample.mesh("pred", "hand").vertices, sample.mesh("pred", "obj").vertices,
                lambda p: sample.inside("pred", "hand", p),
                lambda p: sample.inside("pred", "obj", p),
                lambda p: sample.mesh_distance("pred", "obj").closest(p)[0],
                sample.conv.voxel_size_m)
        else:
            min_sd, volume = contact_measures(
                sample.mesh_distance("pred", "hand"), sample.mesh_distance("pred", "obj"),
                sample.conv.voxel_size_m)
            touching, depth = min_sd <= 0, penetration_depth_m(min_sd)
        return {"contact_ratio_pct": 100.0 if touching else 0.0,
                "pen_depth_cm": 100.0 * depth,
                "intersect_vol_cm3": 1e6 * volume}
    return sample.guard(names, compute)
