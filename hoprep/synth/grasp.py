"""Synthetic grasps: a MANO hand pose and an object placed against the palm at a target gap.

The *contact gap* of a hand-object pair is the smallest signed distance from a hand vertex
to the object's analytic surface (metres, negative = that vertex is inside the object, so
``-gap`` is the deepest penetration of the hand's vertices). The object is moved along the
palm normal, from outside the hand towards the palm, until the gap reaches the target; the
first crossing is then refined by bisection to :data:`GAP_TOL_M`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hoprep.errors import HoprepError, InputError
from hoprep.synth.shapes import object_sdf

__all__ = ["GAP_MODES", "GraspOptions", "HandPose", "sample_gap", "sample_hand_pose",
           "palm_frame", "place_object", "contact_gap", "pca_from_full", "mano_layer"]

GAP_TOL_M = 2e-6
# 21-joint order: wrist and the four finger bases (index1, middle1, ring1, little1).
_PALM_JOINTS = (0, 5, 9, 13, 17)
_TIP_JOINTS = (4, 8, 12, 16, 20)
GAP_MODES = ("contact", "penetrating", "separated")


@dataclass(frozen=True)
class GraspOptions:
    """How grasps are drawn (lengths in metres).

    Attributes
    ----------
    share_penetrating, share_separated : float
        Share of pairs whose target gap is drawn from ``penetrating_gap_m`` (slight
        interpenetration) or ``separated_gap_m`` (no touch); the rest are in contact
        (``contact_gap_m``).
    contact_gap_m, penetrating_gap_m, separated_gap_m : (float, float)
        Uniform ranges of the target contact gap per mode.
    curl_range : (float, float)
        The finger pose is ``curl * hands_mean`` (MANO's mean, a relaxed half-closed hand)
        plus noise, with ``curl`` uniform in this range.
    pose_noise : float
        Std of the Gaussian noise added to the PCA coefficients (first component; it decays
        as 1/sqrt(1 + k/4) along the components).
    """

    share_penetrating: float = 0.15
    share_separated: float = 0.15
    contact_gap_m: tuple[float, float] = (-0.0005, 0.0005)
    penetrating_gap_m: tuple[float, float] = (-0.002, -0.0005)
    separated_gap_m: tuple[float, float] = (0.002, 0.010)
    curl_range: tuple[float, float] = (0.6, 1.5)
    pose_noise: float = 0.6

    def __post_init__(self):
        shares = (self.share_penetrating, self.share_separated)
        if min(shares) < 0 or sum(shares) > 1:
            raise InputError(None, f"gap shares must be >= 0 and sum to <= 1, got {shares}")


@dataclass
class HandPose:
    """A sampled hand: ``global_rot`` (3,) axis-angle and ``pca`` (45,) coefficients.

    ``pca`` uses ``flat_hand_mean=True`` (ObMan's ``pca_pose``): full finger pose =
    ``pca @ hands_components``.
    """

    global_rot: np.ndarray
    pca: np.ndarray


def sample_gap(rng: np.random.Generator, opts: GraspOptions) -> tuple[str, float]:
    """Draw ``(mode, target_gap_m)`` with the shares of ``opts``."""
    r = rng.random()
    if r < opts.share_penetrating:
        mode, lo_hi = "penetrating", opts.penetrating_gap_m
    elif r < opts.share_penetrating + opts.share_separated:
        mode, lo_hi = "separated", opts.separated_gap_m
    else:
        mode, lo_hi = "contact", opts.contact_gap_m
    return mode, float(rng.uniform(*lo_hi))


def pca_from_full(model, finger_pose: np.ndarray, flat_hand_mean: bool = True) -> np.ndarray:
    """PCA coefficients (45,) of a 45-value finger axis-angle pose (all 45 components)."""
    target = np.asarray(finger_pose, dtype=np.float64)
    if not flat_hand_mean:
        target = target - model.hands_mean
    # full = coeffs @ components  ->  solve components.T @ coeffs = full
    return np.linalg.solve(np.asarray(model.hands_components).T, target)


def sample_hand_pose(rng: np.random.Generator, model, opts: GraspOptions) -> HandPose:
    """Draw a grasping hand: a scaled mean pose plus PCA noise, and a uniform global rotation."""
    curl = rng.uniform(*opts.curl_range)
    decay = 1.0 / np.sqrt(1.0 + np.arange(45) / 4.0)
    noise = rng.normal(0.0, opts.pose_noise, 45) * decay
    finger = curl * np.asarray(model.hands_mean) + noise @ np.asarray(model.hands_components)
    rot = Rotation.random(random_state=rng).as_rotvec()
    return HandPose(global_rot=rot, pca=pca_from_full(model, finger, flat_hand_mean=True))


@lru_cache(maxsize=8)
def _layer(root: str, side: str, flat_hand_mean: bool):
    from hoprep.mano import ManoLayer, load_mano
    model = load_mano(root, side=side)
    return model, ManoLayer(model, use_pca=True, ncomps=45, flat_hand_mean=flat_hand_mean)


def mano_layer(root: Path, side: str, flat_hand_mean: bool = True):
    """``(model, ManoLayer)`` for the MANO root (cached per process)."""
    return _layer(str(root), side, flat_hand_mean)


def palm_frame(joints: np.ndarray, side_sign: float) -> tuple[np.ndarray, np.ndarray]:
    """Palm centre and unit palm normal (pointing out of the palm side) from 21 joints."""
    j = np.asarray(joints, dtype=np.float64)
    centre = j[list(_PALM_JOINTS)].mean(axis=0)
    n = np.cross(j[5] - j[0], j[17] - j[0]) * side_sign
    return centre, n / np.linalg.norm(n)


@lru_cache(maxsize=8)
def _palm_sign(root: str, side: str) -> float:
    """+1 or -1: the sign that makes :func:`palm_frame`'s normal face the palm side.

    Decided once per model from MANO's mean pose, whose fingers curl towards the palm, so it
    holds for the real model, the stand-in and both sides without hard-coded frames.
    """
    model, layer = _layer(root, side, False)
    joints = layer(np.zeros((1, 48))).joints[0]
    centre, n = palm_frame(joints, 1.0)
    return 1.0 if float(np.mean((joints[list(_TIP_JOINTS)] - centre) @ n)) > 0 else -1.0


def palm_sign(root: Path, side: str) -> float:
    """Cached :func:`_palm_sign` for a MANO root."""
    return _palm_sign(str(root), side)


def contact_gap(desc: dict, hand_verts: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> float:
    """Contact gap (m) of hand vertices and the object placed by ``rest -> x = rot @ p + trans``."""
    local = (np.asarray(hand_verts, dtype=np.float64) - trans) @ rot
    return float(object_sdf(desc, local).min())


def place_object(rng: np.random.Generator, desc: dict, radius_m: float, hand_verts: np.ndarray,
                 centre: np.ndarray, normal: np.ndarray, target_gap: float,
                 tries: int = 8) -> tuple[np.ndarray, np.ndarray, float]:
    """Put the object against the palm side of the hand at ``target_gap`` (module docstring).

    Parameters
    ----------
    desc : dict
        Object description (rest frame, metres).
    radius_m : float
        Radius of a ball about the rest origin that holds the object.
    hand_verts : (778, 3) float
        Hand vertices, same frame as ``centre`` / ``normal``.
    target_gap : float
        Target contact gap, metres.

    Returns
    -------
    rot : (3, 3) float64, trans : (3,) float64, gap : float
        Rest -> hand-frame rotation and translation, and the gap reached.
    """
    for _ in range(tries):
        rot = Rotation.random(random_state=rng).as_matrix()
        gap_at = lambda s: contact_gap(desc, hand_verts, rot, centre + s * normal)  # noqa: E731
        s = radius_m + 0.25
        gap = gap_at(s)
        if gap <= target_gap:
            continue
        # Sphere tracing from outside: the gap is 1-Lipschitz in the offset, so a step of
        # (gap - target) cannot pass the first crossing; the floor bounds the step count.
        while s > -radius_m and gap > target_gap:
            s_prev, s = s, s - max(gap - target_gap, 0.0005)
            gap = gap_at(s)
        if gap > target_gap:
            continue
        lo, hi = s, s_prev
        while hi - lo > GAP_TOL_M / 4:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if gap_at(mid) <= target_gap else (lo, mid)
        trans = centre + hi * normal
        return rot, trans, contact_gap(desc, hand_verts, rot, trans)
    raise HoprepError(f"no placement reaches the target gap {target_gap:.4f} m in {tries} tries")
