"""``build-sdf-samples``: SDF training samples for a dataset split, in the gSDF layout.

>>> from hoprep.pipeline import build_sdf_samples                        # doctest: +SKIP
>>> summary = build_sdf_samples("obman", "data/obman", "train", "out/obman", workers=2)

Modules: :mod:`~hoprep.pipeline.config` (options, output layout), :mod:`~hoprep.pipeline.checking`
(mesh checks, rejections), :mod:`~hoprep.pipeline.stages` (normalise, sample, distances,
labels), :mod:`~hoprep.pipeline.task` (one pair), :mod:`~hoprep.pipeline.build` (the run).
"""

from hoprep.pipeline.config import BuildOptions, CheckOptions, SamplingOptions, output_paths

__all__ = ["BuildOptions", "CheckOptions", "SamplingOptions", "build_sdf_samples", "output_paths"]


def __getattr__(name: str):
    # build_sdf_samples imports the whole pipeline (geometry, datasets, stores): only on use,
    # so that the options types are cheap to import (the CLI reads its defaults from them).
    if name == "build_sdf_samples":
        from hoprep.pipeline.build import build_sdf_samples

        return build_sdf_samples
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
