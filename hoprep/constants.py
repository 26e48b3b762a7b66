"""Numbers (and a few names) that several modules share, each defined once (lengths in metres).

The sampling recipe of ``build-sdf-samples`` (docs/sample-format.md#sampling-recipe) is read
by :func:`hoprep.geometry.sampling.sdf_sample_points`, :class:`hoprep.pipeline.config.SamplingOptions`
and the CLI; the "wrong units" limits by the pipeline's mesh checks, ``export-gt`` and hoeval's
mesh reader; the states of a ground-truth export by ``export-gt`` and hoeval's reader of it.
This module imports nothing, so any layer may read it.
"""

#: Points per mesh (hand and object each) of one pair's SDF samples.
NUM_SAMPLES = 20_000
#: Share of the points drawn near the surface (two perturbed copies of the same surface
#: points); the rest is uniform in the cube. The count is
#: :func:`hoprep.geometry.sampling.near_surface_count` (9,400 + 9,400 + 1,200 of 20,000).
NEAR_SURFACE_RATIO = 47 / 50
#: Variances (not standard deviations) of the two Gaussian perturbations, normalised units^2.
VARIANCE_1 = 0.005
VARIANCE_2 = 0.0005
#: Factor on the normalisation radius: the pair ends a little inside the unit ball.
RADIUS_BUFFER = 1.03

#: "Wrong units" limit of the dataset meshes that ``build-sdf-samples`` and ``export-gt``
#: read: a mesh wider than this is taken to be in millimetres (a failure naming the units).
#: Loose on purpose: a metric but implausible object (wider than
#: ``hoprep.pipeline.checking.OBJ_DIAGONAL_RANGE_M``) is a *rejection* with its numbers, so
#: this limit only has to catch a factor of 1000 (a hand is ~0.2 m, 200 in millimetres).
MAX_DATASET_EXTENT_M = 3.0
#: "Wrong units" limit of the meshes ``hoeval`` scores (predictions and the exported ground
#: truth): no plausibility check follows, so it is the tight bound on a hand with a held
#: object (well under 1 m; gSDF's reconstruction grid spans about 0.6 m). A box larger than
#: this fails the sample's mesh with "wrong units?".
MAX_SCORED_EXTENT_M = 1.0
#: Lower "wrong units" limits of the meshes ``hoeval`` scores, per part: a hand narrower than
#: 1 cm or an object narrower than 2 mm (the largest side of the bounding box) is taken to be
#: in kilometres (a 0.2 m hand is 0.0002 km, a 0.1 m object 0.0001). The scale-translation
#: ICP would otherwise scale such a hand by 1000 and score it like a correct one (and the
#: object, moved by the hand's transform, with an absurd Chamfer distance). Loose on
#: purpose, like the upper limit: a bad prediction in metres is scored, not refused (the
#: vertex-wise mean of 17 synthetic training hands in their camera frames, a baseline of
#: ``hogsdf.baselines``, is 4.3 cm across; a marching-cubes fragment is at least a voxel).
MIN_SCORED_HAND_EXTENT_M = 0.01
MIN_SCORED_OBJ_EXTENT_M = 0.002

#: ``gt_info.json -> export_state`` of a finished ``export-gt``. While an export writes (from
#: before its first mesh until its last file) its index holds :data:`GT_EXPORT_IN_PROGRESS`,
#: and ``hoeval`` refuses it: a killed re-export leaves meshes and annotations of two exports.
GT_EXPORT_COMPLETE = "complete"
GT_EXPORT_IN_PROGRESS = "in progress"
