"""Surface metrics from nearest-neighbour distances: Chamfer, F-score, Chamfer-L1, normals.

All functions take the two directional nearest-neighbour results between a ground-truth
point set G and a predicted point set P (both sampled uniformly by area, metres):

- ``sq_gp`` (NG,): squared distance of each GT point to its nearest predicted point, m^2;
- ``sq_pg`` (NP,): the reverse.

Conventions (docs/metric-definitions.md#chamfer-distance): Chamfer is the SUM of the two directional means of SQUARED
distances, in cm^2 (gSDF / AlignSDF / Grasping Field); the F-score uses a strict ``<``;
Chamfer-L1 is the mean of the two directional means of unsquared distances, in mm (HALO /
occupancy networks); normal consistency is the mean absolute cosine, both directions averaged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from hoeval.metrics.registry import MetricSpec, register
from hoprep.geometry import PointTree

__all__ = ["NNDistances", "nn_distances", "chamfer_cm2", "fscore", "fscore_curve",
           "chamfer_l1_mm", "normal_consistency", "evaluate_surface", "evaluate_surface_halo",
           "FSCORE_CURVE_MM"]

M2_TO_CM2 = 1.0e4
M_TO_MM = 1.0e3


@dataclass(frozen=True)
class NNDistances:
    """Both directions of nearest-neighbour matching between GT and prediction.

    Attributes
    ----------
    sq_gp, idx_gp : (NG,) float64, (NG,) int64
        Squared distance (m^2) from each GT point to the prediction, and the matched index.
    sq_pg, idx_pg : (NP,) float64, (NP,) int64
        The same from each predicted point to the GT.
    """

    sq_gp: np.ndarray
    idx_gp: np.ndarray
    sq_pg: np.ndarray
    idx_pg: np.ndarray


def nn_distances(gt_tree: PointTree, pred_tree: PointTree, scale: float = 1.0,
                 shift: np.ndarray | None = None) -> NNDistances:
    """Match GT and predicted points both ways, the prediction mapped by ``scale * p + shift``.

    Parameters
    ----------
    gt_tree, pred_tree : PointTree
        Trees on the GT and on the (untransformed) predicted points.
    scale : float
        Positive scale applied to the prediction (the alignment's).
    shift : (3,) float64 or None
        Translation applied to the prediction after scaling, metres.
    """
    sq_gp, idx_gp = pred_tree.query(gt_tree, scale, shift)
    sq_pg, idx_pg = gt_tree.query_moved(pred_tree, scale, shift)
    return NNDistances(sq_gp, idx_gp, sq_pg, idx_pg)


def chamfer_cm2(sq_gp: np.ndarray, sq_pg: np.ndarray) -> float:
    """Chamfer distance ``mean(d_gp^2) + mean(d_pg^2)`` in cm^2.

    Parameters
    ----------
    sq_gp, sq_pg : (NG,), (NP,) float64
        Squared nearest-neighbour distances in m^2.

    Examples
    --------
    >>> chamfer_cm2(np.array([1e-4]), np.array([4e-4]))   # 1 cm and 2 cm
    5.0
    """
    return float((np.mean(sq_gp) + np.mean(sq_pg)) * M2_TO_CM2)


def fscore(sq_gp: np.ndarray, sq_pg: np.ndarray, threshold_m: float) -> float:
    """F-score at ``threshold_m``: harmonic mean of precision and recall (0 when both are 0).

    Recall is the share of GT points closer than the threshold to the prediction, precision
    the share of predicted points closer than it to the GT (strict ``<``).

    Examples
    --------
    >>> fscore(np.array([0.0, 1.0]), np.array([0.0]), 0.5)   # recall 0.5, precision 1
    0.6666666666666666
    """
    if not threshold_m > 0:
        raise ValueError(f"threshold must be > 0 m, got {threshold_m}")
    t2 = threshold_m * threshold_m
    recall = float(np.mean(sq_gp < t2))
    precision = float(np.mean(sq_pg < t2))
    if precision + recall == 0.0:
        return 0.0
    return 2.0 * precision * recall / (precision + recall)


def fscore_curve(sq_gp: np.ndarray, sq_pg: np.ndarray,
                 thresholds_mm=None) -> np.ndarray:
    """F-score at each threshold, from the same distances (no further neighbour query).

    Parameters
    ----------
    sq_gp, sq_pg : (NG,), (NP,) float64
        Squared nearest-neighbour distances in m^2.
    thresholds_mm : sequence of float or None
        Thresholds in mm (default :data:`FSCORE_CURVE_MM`: 0.5 to 20 mm in 0.5 mm steps).

    Returns
    -------
    (K,) float64
        :func:`fscore` at each threshold: non-decreasing in the threshold, and equal to the
        table's F-scores (1, 5, 10 mm are on the default grid).
    """
    thresholds = FSCORE_CURVE_MM if thresholds_mm is None else thresholds_mm
    t2 = np.array([(mm * 1e-3) * (mm * 1e-3) for mm in thresholds], dtype=np.float64)
    if not (t2 > 0).all():
        raise ValueError(f"thresholds must be > 0 mm, got {list(thresholds)}")
    # Counted in one pass per direction (thresholds sorted); the shares are count / n, the
    # same numbers as fscore's np.mean of the comparisons.
    order = np.argsort(t2, kind="stable")
    recall = np.empty(len(t2))
    precision = np.empty(len(t2))
    recall[order] = _count_below(np.ascontiguousarray(sq_gp, dtype=np.float64), t2[order])
    precision[order] = _count_below(np.ascontiguousarray(sq_pg, dtype=np.float64), t2[order])
    recall /= len(sq_gp)
    precision /= len(sq_pg)
    total = precision + recall
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total == 0.0, 0.0, 2.0 * precision * recall / total)


@numba.njit(cache=True)
def _count_below(values: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """(K,) float64: ``#{values < thresholds[k]}`` for ascending ``thresholds``.

    Each value is placed by counting the thresholds ``<=`` it (one comparison per
    threshold, which the compiler turns into vector instructions: faster than a search
    for the 40 of the curve), then the counts are accumulated: strict ``<`` as in
    :func:`fscore`.
    """
    k = thresholds.shape[0]
    hist = np.zeros(k + 1, dtype=np.int64)
    for i in range(values.shape[0]):
        x = values[i]
        below = 0
        for j in range(k):
            below += thresholds[j] <= x
        hist[below if x == x else k] += 1   # NaN is below no threshold, as in fscore
    counts = np.empty(k)
    total = 0
    for j in range(k):
        total += hist[j]
        counts[j] = total
    return counts


def chamfer_l1_mm(sq_gp: np.ndarray, sq_pg: np.ndarray) -> float:
    """Chamfer-L1 ``0.5 * (mean(d_gp) + mean(d_pg))`` with unsquared distances, in mm.

    Examples
    --------
    >>> chamfer_l1_mm(np.array([1e-6]), np.array([9e-6]))   # 1 mm and 3 mm
    2.0
    """
    return float(0.5 * (np.mean(np.sqrt(sq_gp)) + np.mean(np.sqrt(sq_pg))) * M_TO_MM)


def normal_consistency(gt_normals: np.ndarray, pred_normals: np.ndarray,
                       nn: NNDistances) -> float:
    """Mean absolute cosine between matched normals, both directions averaged.

    Parameters
    ----------
    gt_normals : (NG, 3) float64
        Unit normal of the face each GT point was sampled on.
    pred_normals : (NP, 3) float64
        The same for the predicted points (an isotropic scale and a translation leave them
        unchanged, so the alignment does not touch them).
    nn : NNDistances
        The matching.

    Returns
    -------
    float
        In [0, 1]; 1 for identical surfaces. The absolute value makes it blind to face
        orientation, as in the occupancy-network definition.
    """
    gt_n = np.ascontiguousarray(gt_normals, dtype=np.float64)
    pred_n = np.ascontiguousarray(pred_normals, dtype=np.float64)
    mean_gp = _mean_abs_cosine(gt_n, pred_n, np.asarray(nn.idx_gp, dtype=np.int64))
    mean_pg = _mean_abs_cosine(pred_n, gt_n, np.asarray(nn.idx_pg, dtype=np.int64))
    return float(0.5 * (mean_gp + mean_pg))


@numba.njit(cache=True)
def _mean_abs_cosine(a: np.ndarray, b: np.ndarray, match: np.ndarray) -> float:
    """``mean_i |a[i] . b[match[i]]|`` in one pass (sums in blocks of 256 terms)."""
    n = a.shape[0]
    total = 0.0
    for b0 in range(0, n, 256):
        part = 0.0
        for i in range(b0, min(b0 + 256, n)):
            j = match[i]
            part += abs(a[i, 0] * b[j, 0] + a[i, 1] * b[j, 1] + a[i, 2] * b[j, 2])
        total += part
    return total / n


# -- registered families ------------------------------------------------------------------
# F-score thresholds of the benchmark tables: hand 1 and 5 mm, object 5 and 10 mm.
FSCORE_THRESHOLDS_MM = {"hand": (1, 5), "obj": (5, 10)}
# The report's F-score curve: 40 thresholds, 0.5 to 20 mm (exact multiples of 0.5, so the
# table's thresholds are on it and give the same values).
FSCORE_CURVE_MM = tuple(0.5 * k for k in range(1, 41))
_SURFACE_CONVENTIONS = ("align", "n_points", "seed", "icp_max_iter", "icp_tol_m",
                        "icp_stop_rms_m", "icp_keep")


def _surface_specs():
    specs = []
    for part, label in (("hand", "hand"), ("obj", "object")):
        specs.append(MetricSpec(f"cd_{part}_cm2", "cm^2", False,
                                f"{label} Chamfer distance (squared, summed both ways)"))
    for part, label in (("hand", "hand"), ("obj", "object")):
        for mm in FSCORE_THRESHOLDS_MM[part]:
            specs.append(MetricSpec(f"fs_{part}_{mm}mm", "1", True, f"{label} F-score at {mm} mm"))
    return specs


@register("surface", _surface_specs(), _SURFACE_CONVENTIONS)
def evaluate_surface(sample) -> dict:
    """Chamfer distances and F-scores of hand and object (sample: a SampleContext).

    Also leaves each part's F-score curve (:func:`fscore_curve`) in ``sample.curves``.
    """
    out = {}
    for part in ("hand", "obj"):
        names = [f"cd_{part}_cm2"] + [f"fs_{part}_{mm}mm" for mm in FSCORE_THRESHOLDS_MM[part]]

        def compute(part=part, names=names):
            nn = sample.distances(part)
            vals = {names[0]: chamfer_cm2(nn.sq_gp, nn.sq_pg)}
            for name, mm in zip(names[1:], FSCORE_THRESHOLDS_MM[part]):
                vals[name] = fscore(nn.sq_gp, nn.sq_pg, mm * 1e-3)
            sample.curves[part] = fscore_curve(nn.sq_gp, nn.sq_pg)
            return vals
        out.update(sample.guard(names, compute))
    return out


@register("surface_halo",
          [MetricSpec("cdl1_hand_mm", "mm", False, "hand Chamfer-L1 (unsquared, halved)"),
           MetricSpec("cdl1_obj_mm", "mm", False, "object Chamfer-L1 (unsquared, halved)"),
           MetricSpec("nc_hand", "1", True, "hand normal consistency"),
           MetricSpec("nc_obj", "1", True, "object normal consistency")],
          _SURFACE_CONVENTIONS)
def evaluate_surface_halo(sample) -> dict:
    """Chamfer-L1 and normal consistency of hand and object (sample: a SampleContext)."""
    out = {}
    for part in ("hand", "obj"):
        def compute(part=part):
            nn = sample.distances(part)
            gt, pred = sample.surface("gt", part), sample.surface("pred", part)
            return {f"cdl1_{part}_mm": chamfer_l1_mm(nn.sq_gp, nn.sq_pg),
                    f"nc_{part}": normal_consistency(gt.normals, pred.normals, nn)}
        out.update(sample.guard([f"cdl1_{part}_mm", f"nc_{part}"], compute))
    return out
