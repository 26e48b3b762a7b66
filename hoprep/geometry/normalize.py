"""Normalisation of a hand-object pair to the unit cube (docs/sample-format.md#normalisation).

``center`` is the centre of the axis-aligned bounding box of all hand and object vertices,
``radius`` the largest distance from it to a vertex times ``buffer`` (1.03); then
``offset = -center``, ``scale = 1 / radius`` and a point maps as ``x_n = (x + offset) * scale``.
Distances convert as ``sdf_m = sdf_n / scale``.

The reference preprocessing takes the z maximum of the box from the hand's *y* maximum, which
shifts the centre along z (and so the radius). That is a defect, not a convention: this
module uses the true box. Files made by the reference therefore differ slightly in ``offset``
and ``scale``, but each file's own pair is self-consistent, which is all loaders need.
"""

from __future__ import annotations

import numpy as np

from hoprep.constants import RADIUS_BUFFER
from hoprep.errors import InputError
from hoprep.geometry._arrays import as_points, bounds

__all__ = ["apply", "distance_to_metres", "invert", "normalization"]


def normalization(hand_vertices, obj_vertices, buffer: float = RADIUS_BUFFER
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Offset and scale that map a hand-object pair into the unit ball.

    Parameters
    ----------
    hand_vertices : (V1, 3) float
        Hand vertices, metres.
    obj_vertices : (V2, 3) float
        Object vertices, metres.
    buffer : float
        Factor (> 0) on the radius (default 1.03: the pair ends a little inside the ball).

    Returns
    -------
    offset : (3,) float32
        Minus the centre of the joint bounding box, metres.
    scale : (1,) float32
        One over the buffered radius, 1/metres.

    Examples
    --------
    >>> off, s = normalization([[0, 0, 0], [2, 0, 0]], [[1, 1, 0]], buffer=1.0)
    >>> off.tolist(), s.tolist()
    ([-1.0, -0.5, -0.0], [0.8944271802902222])
    """
    allv = np.concatenate([as_points(hand_vertices, "hand_vertices"),
                           as_points(obj_vertices, "obj_vertices")])
    if len(allv) == 0:
        raise InputError(None, "normalization needs at least one vertex")
    if not buffer > 0:
        raise InputError(None, f"buffer must be > 0, got {buffer!r}")
    center = 0.5 * np.add(*bounds(allv))
    radius = np.linalg.norm(allv - center, axis=1).max() * buffer
    if not radius > 0:
        raise InputError(None, "all vertices coincide: the pair has no extent to normalise")
    return (-center).astype(np.float32), np.array([1.0 / radius], dtype=np.float32)


def apply(points, offset, scale) -> np.ndarray:
    """Map points from metres to normalised units: ``(x + offset) * scale``, (N, 3) float64.

    Use the float32 ``offset`` and ``scale`` as saved, so that loaders that invert with
    the saved values recover exactly the points that were sampled.
    """
    off, s = _check(offset, scale)
    return (as_points(points) + off) * s


def invert(points_n, offset, scale) -> np.ndarray:
    """Map normalised points back to metres: ``x_n / scale - offset``, (N, 3) float64."""
    off, s = _check(offset, scale)
    return as_points(points_n, "points_n") / s - off


def distance_to_metres(sdf_n, scale) -> np.ndarray:
    """Convert normalised signed distances to metres: ``sdf_n / scale`` (float64)."""
    _, s = _check(np.zeros(3), scale)
    return np.asarray(sdf_n, dtype=np.float64) / s


def _check(offset, scale) -> tuple[np.ndarray, float]:
    off = np.asarray(offset, dtype=np.float64).reshape(-1)
    s = np.asarray(scale, dtype=np.float64).reshape(-1)
    if off.shape != (3,) or s.shape != (1,) or not s[0] > 0 or not np.isfinite(off).all():
        raise InputError(None, f"offset must be (3,) finite and scale (1,) > 0, got "
                         f"{off.shape} and {s.tolist()}")
    return off, float(s[0])
