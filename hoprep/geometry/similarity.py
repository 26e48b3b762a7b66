"""An object model in its own frame, whatever pose and scale a pair shows it in.

A pair shows an object model moved by a rigid pose (``Record.obj_transform``) and often
rescaled. Taking the pose out and normalising the model on its own (the centre of its
rest-frame bounding box at the origin, its farthest vertex at ``1 / buffer``) gives
coordinates that are the same for every pair showing that model, up to rounding: the frame
in which :mod:`hoprep.pipeline.object_cache` recognises a model and runs its double-sided
test once.
"""

from __future__ import annotations

import numpy as np

from hoprep.constants import RADIUS_BUFFER
from hoprep.errors import InputError
from hoprep.geometry._arrays import as_points, bounds

__all__ = ["model_frame", "model_frame_map"]


def model_frame(vertices, transform, buffer: float = RADIUS_BUFFER) -> np.ndarray:
    """An object's vertices in its own rest frame, centred and scaled into the unit ball.

    Parameters
    ----------
    vertices : (V, 3) float
        The posed object (camera frame, metres).
    transform : (4, 4) float
        Rest frame to camera (``Record.obj_transform``): its 3x3 block a rotation.
    buffer : float
        Radius factor, as :func:`hoprep.geometry.normalize.normalization` (1.03).

    Returns
    -------
    (V, 3) float64
        ``(R^T (v - t) - c) / r``: ``c`` the centre of the rest-frame bounding box, ``r``
        the largest distance from it to a vertex times ``buffer``. Posed and rescaled
        copies of one model give the same values up to rounding (and to the precision of
        the pose: ObMan's float32 affine moves them by ~3e-8).

    Raises
    ------
    InputError
        ``transform`` is not rigid, or the vertices have no extent.
    """
    return model_frame_map(vertices, transform, buffer)[0]


def model_frame_map(vertices, transform, buffer: float = RADIUS_BUFFER):
    """:func:`model_frame` and its map: ``(model vertices, rot, t, center, radius)``.

    A point ``p`` of the camera frame is ``((p - t) @ rot - center) / radius`` in the model
    frame (same parameters and errors as :func:`model_frame`).
    """
    verts = as_points(vertices)
    m = np.asarray(transform, dtype=np.float64)
    if m.shape != (4, 4) or len(verts) == 0:
        raise InputError(None, "model_frame needs vertices and a (4, 4) transform")
    rot, t = m[:3, :3], m[:3, 3]
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
        raise InputError(None, "model_frame needs a rigid transform (a rotation block)")
    rest = (verts - t) @ rot
    center = 0.5 * np.add(*bounds(rest))
    radius = float(np.linalg.norm(rest - center, axis=1).max()) * buffer
    if not radius > 0:
        raise InputError(None, "all object vertices coincide: no extent for a model frame")
    return (rest - center) / radius, rot, t, center, radius
