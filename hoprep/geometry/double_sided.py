"""A cheaper double-sided-triangle test for closed, consistently oriented meshes (the hand).

On a closed, consistently oriented mesh every ray from outside first meets a face from its
front, unless part of the mesh encloses a region of negative winding number (a fold turned
inside out). The ratios of :func:`hoprep.geometry.checks.double_sided_test` are then close
to 0 at any ray resolution: on the synthetic benchmark's posed hands they are at most
1e-4 (pixels) and 2e-3 (triangles, from rays grazing silhouette edges in float32) at the
reference's 400 x 400. :func:`staged_double_sided_test` casts a coarse test first (100
views of 25 x 25 rays, 1/16 of the default's rays) and accepts the mesh when both coarse
ratios are below ``margin`` times their thresholds; otherwise it runs the full test, whose
result is returned. Its decision is the full test's wherever the coarse ratios are within
``(1 - margin)`` times the thresholds of the full ones (docs/geometry.md has the agreement).

A mesh known to be *embedded* (closed, outward, no face crossing another or buried inside
another part: :attr:`hoprep.geometry.MeshDistance.embedded`, which the pipeline has for the
hand) casts no ray at all: every ray from outside meets it first from a face's front, so both
ratios are 0. The report then has ``resolution == 0``.
"""

from __future__ import annotations

import dataclasses

from hoprep.errors import InputError
from hoprep.geometry.checks import DoubleSidedReport, double_sided_test

__all__ = ["COARSE_RESOLUTION", "staged_double_sided_test"]

#: Rays per side of each view of the coarse pass.
COARSE_RESOLUTION = 25


def staged_double_sided_test(vertices, faces, *, closed: bool, embedded: bool = False,
                             n_views: int = 100,
                             resolution: int = 100, max_back_pixel_ratio: float = 0.02,
                             max_back_face_ratio: float = 0.05, normalize: bool = True,
                             coarse_resolution: int = COARSE_RESOLUTION, margin: float = 0.5
                             ) -> DoubleSidedReport:
    """The double-sided test, answered by a coarse pass where that cannot change the decision.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    closed : bool
        The mesh is closed and consistently oriented (``MeshReport.watertight and
        winding_consistent``). Other meshes get the full test directly.
    embedded : bool
        The mesh bounds a solid: closed, outward, and no face crosses another or lies
        buried inside another part (:attr:`hoprep.geometry.MeshDistance.embedded`). Its
        report is answered without rays: ratios 0, passed, ``resolution`` 0 (default False).
    n_views, resolution, max_back_pixel_ratio, max_back_face_ratio, normalize :
        As :func:`hoprep.geometry.checks.double_sided_test` (the full test).
    coarse_resolution : int
        Rays per side of each of the ``n_views`` views of the coarse pass (default 25).
    margin : float
        The coarse pass accepts when both ratios are at most ``margin`` times their
        thresholds (default 0.5, in (0, 1]).

    Returns
    -------
    DoubleSidedReport
        For an embedded mesh the topology's (``resolution == 0``); else the coarse pass's
        report (``resolution == coarse_resolution``) when it accepted, else the full test's.
    """
    if not 0 < margin <= 1:
        raise InputError(None, f"margin must be in (0, 1], got {margin!r}")
    if embedded:
        return DoubleSidedReport(0.0, 0.0, True, n_views, 0)
    full = dict(n_views=n_views, max_back_pixel_ratio=max_back_pixel_ratio,
                max_back_face_ratio=max_back_face_ratio, normalize=normalize)
    if closed and coarse_resolution < resolution:
        coarse = double_sided_test(vertices, faces, resolution=coarse_resolution, **full)
        if (coarse.back_pixel_ratio <= margin * max_back_pixel_ratio
                and coarse.back_face_ratio <= margin * max_back_face_ratio):
            return dataclasses.replace(coarse, passed=True)
    return double_sided_test(vertices, faces, resolution=resolution, **full)
