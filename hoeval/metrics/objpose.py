"""Object pose metrics: center error and box-corner error (metres in, metres out).

The center is the center of the object's axis-aligned bounding box in its rest frame, mapped
to the camera frame; corners are the 8 corners of that box in the same order as the GT's.
"""

from __future__ import annotations

import numpy as np

from hoeval.metrics.joints import finite_array, finite_points
from hoeval.metrics.registry import MetricSpec, register

__all__ = ["evaluate_object_pose", "check_center", "check_corners", "center_error_m",
           "corner_error_m"]


def check_center(center, name: str = "center") -> np.ndarray:
    """Return ``center`` as (3,) float64 of finite values, else raise ValueError."""
    return finite_array(center, (3,), name)


def check_corners(corners, name: str = "corners") -> np.ndarray:
    """Return ``corners`` as (8, 3) float64 of finite values, else raise ValueError."""
    return finite_points(corners, 8, name)


def _reference(wrist: np.ndarray | None, mode: str, who: str) -> np.ndarray:
    if mode == "camera":
        return np.zeros(3)
    if mode != "wrist-relative":
        raise ValueError(f"mode must be 'camera' or 'wrist-relative', got {mode!r}")
    if wrist is None:
        raise ValueError(f"wrist-relative object error needs the {who} wrist")
    return np.asarray(wrist, dtype=np.float64)


def center_error_m(pred: np.ndarray, gt: np.ndarray, mode: str = "camera",
                   pred_wrist: np.ndarray | None = None,
                   gt_wrist: np.ndarray | None = None) -> float:
    """L2 distance between predicted and GT object centers, metres.

    Parameters
    ----------
    pred, gt : (3,) float64
        Centers, camera frame, metres.
    mode : str
        ``camera`` (as given; default) or ``wrist-relative`` (each minus its own wrist).
    pred_wrist, gt_wrist : (3,) float64 or None
        The wrists (joint 0), needed in ``wrist-relative`` mode.

    Examples
    --------
    >>> center_error_m(np.array([0.03, 0.04, 0.0]), np.zeros(3))
    0.05
    """
    rel_p = pred - _reference(pred_wrist, mode, "predicted")
    rel_g = gt - _reference(gt_wrist, mode, "GT")
    return float(np.linalg.norm(rel_p - rel_g))


def corner_error_m(pred: np.ndarray, gt: np.ndarray, mode: str = "camera",
                   pred_wrist: np.ndarray | None = None,
                   gt_wrist: np.ndarray | None = None) -> float:
    """Mean L2 distance over the 8 corresponding box corners, metres.

    Parameters
    ----------
    pred, gt : (8, 3) float64
        Corners in the same order, camera frame, metres.
    mode, pred_wrist, gt_wrist
        As in :func:`center_error_m`.
    """
    rel_p = pred - _reference(pred_wrist, mode, "predicted")
    rel_g = gt - _reference(gt_wrist, mode, "GT")
    return float(np.mean(np.linalg.norm(rel_p - rel_g, axis=1)))


@register("object_pose",
          [MetricSpec("e_obj_center_cm", "cm", False, "object center error"),
           MetricSpec("e_obj_corners_cm", "cm", False, "mean object box-corner error")],
          ("center",))
def evaluate_object_pose(sample) -> dict:
    """Object center and corner errors of one sample (sample: a SampleContext), cm."""
    mode = sample.conv.center

    def wrists():
        if mode == "camera":
            return None, None
        return sample.item("pred", "joints")[0], sample.item("gt", "joints")[0]

    def center():
        pw, gw = wrists()
        err = center_error_m(check_center(sample.item("pred", "center")),
                             check_center(sample.item("gt", "center")), mode, pw, gw)
        return {"e_obj_center_cm": 100.0 * err}

    def corners():
        pw, gw = wrists()
        err = corner_error_m(check_corners(sample.item("pred", "corners")),
                             check_corners(sample.item("gt", "corners")), mode, pw, gw)
        return {"e_obj_corners_cm": 100.0 * err}
    return {**sample.guard(["e_obj_center_cm"], center),
            **sample.guard(["e_obj_corners_cm"], corners)}
