"""Hand joint metrics: mean joint error, PA-MPJPE and the AUC of the PCK curve.

Joints are (21, 3) float64 in metres, camera frame, joint 0 the wrist (docs/conventions.md).
Results leave these functions in metres; the score layer converts to cm.
"""

from __future__ import annotations

import numpy as np

from hoeval.metrics.registry import MetricSpec, register

__all__ = ["evaluate_joints", "check_joints", "joint_errors_m", "procrustes_errors_m", "pck_auc"]

WRIST = 0


def finite_array(values, shape: tuple, name: str) -> np.ndarray:
    """Return ``values`` as float64 of ``shape`` and finite values, else raise ValueError."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def finite_points(values, count: int, name: str) -> np.ndarray:
    """Return ``values`` as (count, 3) float64 of finite values, else raise ValueError."""
    return finite_array(values, (count, 3), name)


def check_joints(joints, name: str = "joints") -> np.ndarray:
    """Return ``joints`` as (21, 3) float64 of finite values, else raise ValueError."""
    return finite_points(joints, 21, name)


def joint_errors_m(pred: np.ndarray, gt: np.ndarray, mode: str = "wrist-relative") -> np.ndarray:
    """Per-joint L2 errors, metres.

    Parameters
    ----------
    pred, gt : (21, 3) float64
        Predicted and GT joints, metres.
    mode : str
        ``wrist-relative`` (each set minus its own wrist; the gSDF paper's E_h) or
        ``absolute`` (camera frame as given).

    Returns
    -------
    (21,) float64
        The wrist's error is 0 in ``wrist-relative`` mode and is kept in the mean (21 joints),
        as the reference evaluations average over all 21.

    Examples
    --------
    >>> gt = np.zeros((21, 3)); pred = gt + [0.01, 0, 0]
    >>> joint_errors_m(pred, gt, "absolute").mean().round(12), joint_errors_m(pred, gt).mean()
    (np.float64(0.01), np.float64(0.0))
    """
    if mode == "wrist-relative":
        pred = pred - pred[WRIST]
        gt = gt - gt[WRIST]
    elif mode != "absolute":
        raise ValueError(f"mode must be 'wrist-relative' or 'absolute', got {mode!r}")
    return np.linalg.norm(pred - gt, axis=1)


def procrustes_errors_m(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-joint errors after the similarity (rotation, scale, translation) fit of pred to gt.

    The least-squares similarity (Umeyama's closed form, reflections excluded).

    Parameters
    ----------
    pred, gt : (J, 3) float64
        Joints, metres.

    Returns
    -------
    (J,) float64
        Errors in metres; their mean is the sample's PA-MPJPE.

    Examples
    --------
    >>> rng = np.random.default_rng(0); gt = rng.normal(size=(21, 3))
    >>> rot = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> bool(procrustes_errors_m(2 * gt @ rot.T + 1, gt).max() < 1e-12)
    True
    """
    mu_p, mu_g = pred.mean(axis=0), gt.mean(axis=0)
    p, g = pred - mu_p, gt - mu_g
    var_p = float(np.sum(p * p))
    if not var_p > 0:
        return np.linalg.norm(gt - mu_p, axis=1)
    u, sig, vt = np.linalg.svd(g.T @ p)
    d = np.ones(3)
    d[-1] = np.sign(np.linalg.det(u @ vt)) or 1.0
    rot = (u * d) @ vt
    scale = float(np.sum(sig * d)) / var_p
    aligned = scale * p @ rot.T + mu_g
    return np.linalg.norm(aligned - gt, axis=1)


def pck_auc(errors_m: np.ndarray, max_m: float = 0.05, n_steps: int = 101) -> float:
    """Area under the PCK curve over thresholds ``0 .. max_m``, normalised to [0, 1].

    Parameters
    ----------
    errors_m : (J,) float64
        Per-joint errors, metres.
    max_m : float
        Largest threshold (0.05 m = 5 cm).
    n_steps : int
        Thresholds, evenly spaced, both ends included; trapezoidal rule.

    Returns
    -------
    float
        1 when every error is 0, 0 when every error is >= ``max_m``. Averaging the per-sample
        values equals the AUC of the PCK pooled over samples (each has the same joint count).

    Examples
    --------
    >>> pck_auc(np.array([0.0, 0.06]))   # one joint always within, one never
    0.5
    """
    thresholds = np.linspace(0.0, max_m, n_steps)
    pck = np.mean(errors_m[None, :] <= thresholds[:, None], axis=1)
    return float(np.trapezoid(pck, thresholds) / max_m)


@register("hand_joints",
          [MetricSpec("e_hand_cm", "cm", False, "mean hand joint error (21 joints)"),
           MetricSpec("pa_mpjpe_cm", "cm", False, "joint error after Procrustes with scale"),
           MetricSpec("auc_pck_0_5cm", "1", True, "area under the PCK curve, 0-5 cm")],
          ("joints", "pck_max_m"))
def evaluate_joints(sample) -> dict:
    """Joint metrics of one sample (sample: a SampleContext); cm at this edge."""
    names = ("e_hand_cm", "pa_mpjpe_cm", "auc_pck_0_5cm")

    def compute():
        pred = check_joints(sample.item("pred", "joints"), "predicted joints")
        gt = check_joints(sample.item("gt", "joints"), "GT joints")
        errors = joint_errors_m(pred, gt, sample.conv.joints)
        return {"e_hand_cm": 100.0 * errors.mean(),
                "pa_mpjpe_cm": 100.0 * procrustes_errors_m(pred, gt).mean(),
                "auc_pck_0_5cm": pck_auc(errors, sample.conv.pck_max_m)}
    return sample.guard(names, compute)
