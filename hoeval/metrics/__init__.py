"""Evaluation metrics of hand-object reconstruction, one module per family, with a registry.

Families (docs/hoeval-score.md gives every definition, convention and unit):

- :mod:`~hoeval.metrics.surface`: Chamfer distance (cm^2), F-scores, Chamfer-L1 (mm),
  normal consistency; :mod:`~hoeval.metrics.align`: the scale-translation ICP;
- :mod:`~hoeval.metrics.joints`: hand joint error, PA-MPJPE, AUC of the PCK curve;
- :mod:`~hoeval.metrics.objpose`: object center and corner errors;
- :mod:`~hoeval.metrics.contact`: contact ratio, penetration depth, intersection volume;
- :mod:`~hoeval.metrics.volume`: volumetric IoU;
- :mod:`~hoeval.metrics.aggregate`: mean, median, bootstrap interval.

Importing this package registers every family (:func:`families`, :func:`metric_specs`).
"""

# Import order is registration order, which is the column order of the reports.
from hoeval.metrics import surface, joints, objpose, contact, volume  # noqa: F401, I001
from hoeval.metrics.conventions import Conventions
from hoeval.metrics.registry import Family, MetricSpec, families, metric_specs, select

__all__ = ["Conventions", "Family", "MetricSpec", "families", "metric_specs", "select"]
