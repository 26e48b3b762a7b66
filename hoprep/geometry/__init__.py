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
- :mod:`hoprep.geometry.double_sided`: :func:`staged_double_sided_test` (closed meshes: a
  coarse pass decides where it cannot change the decision).
- :mod:`hoprep.geometry.similarity`: :func:`model_frame` (an object in its own rest frame,
  normalised on its own).

Units are metres unless a function says it works in normalised units. docs/geometry.md
states the conventions and the measured reasons behind each method choice.
"""
