"""Volumetric IoU between a predicted and a GT solid, by uniform samples (as HALO does).

Points are drawn uniformly in the union of the two solids' bounding boxes; each is tested
against both meshes with the generalised winding number (``|w| >= 0.5``: robust for open
predictions and for GT meshes that are not watertight, as ShapeNet's often are; exact on
closed meshes, :mod:`hoprep.geometry.inside`);
``IoU = |inside both| / |inside either|``.
The draw is seeded per sample, so the estimate is reproducible; its standard error is about
``sqrt(IoU (1 - IoU) / n_union)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from hoprep.geometry import bounds, in_box

from hoeval.metrics.registry import MetricSpec, register

__all__ = ["volumetric_iou", "union_box_samples", "iou_from_inside", "IouSamples",
           "iou_samples", "evaluate_iou"]

InsideTest = Callable[[np.ndarray], np.ndarray]


def union_box_samples(bounds_a: np.ndarray, bounds_b: np.ndarray, n_points: int,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform samples in the union bounding box, and which lie in each box.

    Returns
    -------
    points : (n, 3) float64
    in_box_a, in_box_b : (n,) bool
        A point outside a solid's bounding box is outside the solid: only the points of a
        box need that solid's inside test.
    """
    lo = np.minimum(bounds_a[0], bounds_b[0])
    hi = np.maximum(bounds_a[1], bounds_b[1])
    points = rng.uniform(lo, hi, size=(int(n_points), 3))
    return points, in_box(points, bounds_a), in_box(points, bounds_b)


def iou_from_inside(in_box_a: np.ndarray, inside_a: np.ndarray, in_box_b: np.ndarray,
                    inside_b: np.ndarray) -> float:
    """IoU from the inside tests of the points in each box (``inside_a``: (in_box_a.sum(),)).

    Raises
    ------
    ValueError
        When no sample falls inside either solid (IoU undefined).
    """
    in_a, in_b = np.zeros(len(in_box_a), bool), np.zeros(len(in_box_b), bool)
    in_a[in_box_a], in_b[in_box_b] = inside_a, inside_b
    union = int(np.count_nonzero(in_a | in_b))
    if union == 0:
        raise ValueError("no sample inside either solid: IoU undefined")
    return float(np.count_nonzero(in_a & in_b) / union)


def volumetric_iou(bounds_a: np.ndarray, inside_a: InsideTest, bounds_b: np.ndarray,
                   inside_b: InsideTest, n_points: int, rng: np.random.Generator) -> float:
    """IoU of two solids, from ``n_points`` uniform samples in their union bounding box.

    Parameters
    ----------
    bounds_a, bounds_b : (2, 3) float64
        ``[min corner, max corner]`` of each solid, metres.
    inside_a, inside_b : callable
        ``(N, 3) float64 -> (N,) bool`` inside tests.
    n_points : int
        Uniform samples.
    rng : numpy.random.Generator

    Returns
    -------
    float
        In [0, 1].

    Raises
    ------
    ValueError
        When no sample falls inside either solid (IoU undefined).

    Examples
    --------
    >>> ball = lambda c: (lambda p: np.linalg.norm(p - c, axis=1) < 1.0)
    >>> box = np.array([[-1.0, -1, -1], [1, 1, 1]])
    >>> iou = volumetric_iou(box, ball(0.0), box, ball(0.0), 1000, np.random.default_rng(0))
    >>> iou
    1.0
    """
    points, box_a, box_b = union_box_samples(bounds_a, bounds_b, n_points, rng)
    return iou_from_inside(box_a, inside_a(points[box_a]), box_b, inside_b(points[box_b]))


def _bounds(vertices: np.ndarray) -> np.ndarray:
    return np.stack(bounds(vertices))


@dataclass(frozen=True)
class IouSamples:
    """The IoU samples of one part, and the queries each mesh's inside test gets.

    Attributes
    ----------
    in_box_pred, in_box_gt : (n,) bool
        Samples in the aligned prediction's / the GT's bounding box.
    pred_query : (in_box_pred.sum(), 3) float64
        Those samples mapped back into the prediction's own frame (inside-ness is invariant
        under ``x -> s x + t``, ``s > 0``, so the predicted mesh is tested as loaded).
    gt_query : (in_box_gt.sum(), 3) float64
    """

    in_box_pred: np.ndarray
    in_box_gt: np.ndarray
    pred_query: np.ndarray
    gt_query: np.ndarray


def iou_samples(pred_vertices: np.ndarray, gt_vertices: np.ndarray, scale: float,
                shift: np.ndarray, n_points: int, rng: np.random.Generator) -> IouSamples:
    """Samples in the union box of the GT and the prediction mapped by ``scale * x + shift``."""
    # The box of the mapped vertices is the mapped box (x -> s x + t, s > 0, is monotone
    # in floating point too), without mapping every vertex.
    pred_box = _bounds(pred_vertices) * scale + shift
    points, box_pred, box_gt = union_box_samples(pred_box, _bounds(gt_vertices), n_points, rng)
    return IouSamples(box_pred, box_gt, (points[box_pred] - shift) / scale, points[box_gt])


@register("iou",
          [MetricSpec("iou_hand", "1", True, "hand volumetric IoU"),
           MetricSpec("iou_obj", "1", True, "object volumetric IoU")],
          ("align", "iou_points", "iou_inside", "seed"))
def evaluate_iou(sample) -> dict:
    """Volumetric IoU of hand and object after the alignment (sample: a SampleContext).

    The inside tests go through ``sample.inside``, which evaluates the predicted meshes'
    samples together with the contact family's queries (one libigl set-up per mesh).
    """
    out = {}
    for part in ("hand", "obj"):
        def compute(part=part):
            s = sample.iou_samples(part)
            return {f"iou_{part}": iou_from_inside(
                s.in_box_pred, sample.iou_inside("pred", part, s.pred_query),
                s.in_box_gt, sample.iou_inside("gt", part, s.gt_query))}
        out.update(sample.guard([f"iou_{part}"], compute))
    return out
