"""Volumetric IoU between a predicted and a GT solid, by uniform samples (as HALO does).

Points are drawn uniformly in the union of the two solids' bounding boxes; each is tested
against both meshes with the generalised winding number (``|w| >= 0.5``: robust for open
predictions and for GT meshes that are not watertight, as ShapeNet's often are);
``IoU = |inside both| / |inside either|``.
The draw is seeded per sample, so the estimate is reproducible; its standard error is about
``sqrt(IoU (1 - IoU) / n_union)``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from hoeval.metrics.registry import MetricSpec, register
from hoprep.geometry.sdf import contains
from hoprep.seeding import rng_for

__all__ = ["volumetric_iou", "evaluate_iou"]

InsideTest = Callable[[np.ndarray], np.ndarray]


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
    lo = np.minimum(bounds_a[0], bounds_b[0])
    hi = np.maximum(bounds_a[1], bounds_b[1])
    points = rng.uniform(lo, hi, size=(int(n_points), 3))
    # A point outside a solid's bounding box is outside the solid: only the rest is tested.
    in_a = _inside_within(points, bounds_a, inside_a)
    in_b = _inside_within(points, bounds_b, inside_b)
    union = int(np.count_nonzero(in_a | in_b))
    if union == 0:
        raise ValueError("no sample inside either solid: IoU undefined")
    return float(np.count_nonzero(in_a & in_b) / union)


def _inside_within(points: np.ndarray, bounds: np.ndarray, inside: InsideTest) -> np.ndarray:
    """``inside(points)``, asked only for the points in ``bounds`` (the others are outside)."""
    mask = np.all((points >= bounds[0]) & (points <= bounds[1]), axis=1)
    result = np.zeros(len(points), dtype=bool)
    result[mask] = inside(points[mask])
    return result


def _bounds(vertices: np.ndarray) -> np.ndarray:
    return np.stack([vertices.min(axis=0), vertices.max(axis=0)])


@register("iou",
          [MetricSpec("iou_hand", "1", True, "hand volumetric IoU"),
           MetricSpec("iou_obj", "1", True, "object volumetric IoU")],
          ("align", "iou_points", "seed"))
def evaluate_iou(sample) -> dict:
    """Volumetric IoU of hand and object after the alignment (sample: a SampleContext)."""
    out = {}
    for part in ("hand", "obj"):
        def compute(part=part):
            gt = sample.mesh("gt", part)
            pred = sample.mesh("pred", part)
            align = sample.alignment(part)

            # Inside-ness is invariant under x -> s x + t (s > 0): test the samples mapped
            # back into the prediction's own frame.
            def inside_pred(points):
                return contains(pred.vertices, pred.faces, (points - align.shift) / align.scale)

            def inside_gt(points):
                return contains(gt.vertices, gt.faces, points)
            rng = rng_for(sample.conv.seed, f"hoeval/iou/{sample.id}/{part}")
            iou = volumetric_iou(_bounds(align.apply(pred.vertices)), inside_pred,
                                 _bounds(gt.vertices), inside_gt, sample.conv.iou_points, rng)
            return {f"iou_{part}": iou}
        out.update(sample.guard([f"iou_{part}"], compute))
    return out
