"""``build-sdf-samples``: SDF training samples for a dataset split, in the gSDF layout.

>>> from hoprep.pipeline import build_sdf_samples                        # doctest: +SKIP
>>> summary = build_sdf_samples("obman", "data/obman", "train", "out/obman", workers=2)

Modules: :mod:`~hoprep.pipeline.config` (options, output layout), :mod:`~hoprep.pipeline.checking`
(mesh checks, rejections), :mod:`~hoprep.pipeline.stages` (normalise, sample, distances,
labels), :mod:`~hoprep.pipeline.task` (one pair), :mod:`~hoprep.pipeline.build` (the run).
"""

from hoprep.pipeline.build import build_sdf_samples
from hoprep.pipeline.config import BuildOptions, CheckOptions, SamplingOptions, output_paths

__all__ = ["BuildOptions", "CheckOptions", "SamplingOptions", "build_sdf_samples", "output_paths"]
