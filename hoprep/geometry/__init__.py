"""Geometry core: ray casting, exact signed distances, sampling, normalisation, mesh checks.

Modules (import them directly; this package imports nothing heavy on its own):

- :mod:`hoprep.geometry.raycast`: :class:`RayScene`, first hits against one or several meshes
  (Embree, float32 inside, float64 ray parameter out).
- :mod:`hoprep.geometry.sdf`: :func:`signed_distance`, :class:`MeshDistance`,
  :func:`winding_number`, :func:`contains` (exact distances, NEGATIVE INSIDE).
- :mod:`hoprep.geometry.sampling`: :func:`sample_surface`, :func:`sdf_sample_points`.
- :mod:`hoprep.geometry.normalize`: :func:`normalization`, :func:`apply`, :func:`invert`.
- :mod:`hoprep.geometry.checks`: :func:`check_mesh`, :func:`clean_mesh`,
  :func:`double_sided_test`.

Units are metres unless a function says it works in normalised units. docs/geometry.md
states the conventions and the measured reasons behind each method choice.
"""
