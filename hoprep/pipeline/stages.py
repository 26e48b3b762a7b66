"""The per-pair stages of ``build-sdf-samples``, each a function from plain data to plain data.

normalise -> sample -> distances and labels -> (the task writes the files). Mesh checking
lives in :mod:`hoprep.pipeline.checking`; orchestration in :mod:`hoprep.pipeline.task`.
All sample arrays are in the pair's normalised frame; distances are NEGATIVE INSIDE.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from hoprep.errors import InputError
from hoprep.geometry import apply_normalization, normalization
from hoprep.constants import RADIUS_BUFFER
from hoprep.geometry import MeshDistance, TriangleTree, morton_order, near_surface_count, sdf_sample_points
from hoprep.pipeline.config import SamplingOptions
from hoprep.store import split_samples


@dataclass
class NormalisedPair:
    """A hand-object pair mapped to the unit ball (``x_n = (x + offset) * scale``).

    Attributes
    ----------
    hand_verts, obj_verts : (V, 3) float64, normalised units
    hand_faces, obj_faces : (F, 3) int64
    offset : (3,) float32, metres
    scale : (1,) float32, 1/metres
    """

    hand_verts: np.ndarray
    hand_faces: np.ndarray
    obj_verts: np.ndarray
    obj_faces: np.ndarray
    offset: np.ndarray
    scale: np.ndarray


def normalise_pair(hand_verts: np.ndarray, hand_faces: np.ndarray, obj_verts: np.ndarray,
                   obj_faces: np.ndarray, buffer: float = RADIUS_BUFFER) -> NormalisedPair:
    """Normalise both meshes with the pair's one transform (docs/sample-format.md#normalisation).

    The saved float32 offset and scale are the ones applied, so loaders that invert with the
    saved values recover the sampled points exactly.
    """
    offset, scale = normalization(hand_verts, obj_verts, buffer=buffer)
    return NormalisedPair(apply_normalization(hand_verts, offset, scale), np.asarray(hand_faces),
                          apply_normalization(obj_verts, offset, scale), np.asarray(obj_faces),
                          offset, scale)


def sample_points(verts: np.ndarray, faces: np.ndarray, rng: np.random.Generator,
                  opts: SamplingOptions) -> tuple[np.ndarray, np.ndarray]:
    """The SDF points of one normalised mesh: ``(points (n, 3), source_face (n,), -1 = uniform)``."""
    near = near_surface_count(opts.num_samples, opts.near_surface_ratio)
    return sdf_sample_points(verts, faces, rng, n_total=opts.num_samples, var1=opts.variance_1,
                             var2=opts.variance_2, n_uniform=opts.num_samples - near,
                             bound=opts.cube_half_size)


@dataclass
class PairSamples:
    """The two per-mesh sample dicts (the npz contract) and the sign methods that made them."""

    hand: dict[str, np.ndarray]
    obj: dict[str, np.ndarray]
    sign_methods: dict[str, str]


def pair_samples(pair: NormalisedPair, hand_points: np.ndarray, hand_source: np.ndarray,
                 obj_points: np.ndarray, hand_labels: np.ndarray, obj_distance=None,
                 hand_md: MeshDistance | None = None) -> PairSamples:
    """Exact signed distances of both point sets to both meshes, and the hand-part labels.

    Parameters
    ----------
    pair : NormalisedPair
    hand_points : (n, 3) float
        Points sampled around the hand; ``hand_source`` (n,) int their source hand face, -1
        for uniform points.
    obj_points : (m, 3) float
        Points sampled around the object.
    hand_labels : (F_hand, 4) int
        Part labels per hand face (``hoprep.mano.face_part_labels``).
    obj_distance : MeshDistance-like or None
        The object's distance structure in the pair's normalised frame, built once per
        object (``ObjectHandle.distance``); None builds one on ``pair.obj_verts``.

    Returns
    -------
    PairSamples
        Hand points carry the labels of their source face (uniform points: of the nearest hand
        face); object points carry the labels of their nearest hand face in ``_other``. The
        nearest hand face of a point whose closest hand point is a vertex or an edge (all the
        faces touching it equally near) is the lowest-numbered face touching it
        (:class:`~hoprep.geometry.SignedDistance`'s ``face``).

    Both meshes' closest triangles are exact in float64 (:class:`~hoprep.geometry.TriangleTree`:
    the hand's tree is built per pair, ~1 ms on MANO's 1,552 faces, bench/bench_sdf.py's
    ``tree build``; the object's comes with
    ``obj_distance``); each point set is sorted along a Morton curve once for its queries.
    """
    hand_labels = np.asarray(hand_labels)
    if len(hand_labels) != len(pair.hand_faces):
        raise InputError(None, f"{len(hand_labels)} hand-part label rows for "
                               f"{len(pair.hand_faces)} hand faces")
    if hand_md is None:
        hand_md = hand_distance(pair.hand_verts, pair.hand_faces)
    obj_md = obj_distance or MeshDistance(pair.obj_verts, pair.obj_faces)
    hand_order = morton_order(np.ascontiguousarray(hand_points.T))
    obj_order = morton_order(np.ascontiguousarray(obj_points.T))
    h_self = hand_md.signed_distance(hand_points, visit=hand_order)
    h_other = obj_md.signed_distance(hand_points, visit=hand_order)
    o_self = obj_md.signed_distance(obj_points, visit=obj_order)
    o_other = hand_md.signed_distance(obj_points, visit=obj_order)
    hand_face = np.where(hand_source >= 0, hand_source, h_self.face)
    zeros_h = np.zeros((len(hand_points), 4), np.int32)
    zeros_o = np.zeros((len(obj_points), 4), np.int32)
    hand = split_samples(hand_points, h_self.distance, h_other.distance, hand_labels[hand_face], zeros_h)
    obj = split_samples(obj_points, o_self.distance, o_other.distance, zeros_o, hand_labels[o_other.face])
    return PairSamples(hand, obj, {"hand": hand_md.sign_method, "obj": obj_md.sign_method})


# The welding of the last hand built in this process (MANO's topology is fixed: the next
# hand's is the same unless its vertices weld otherwise, which Welding.welds checks).
_HAND_TOPOLOGY: dict[int, object] = {}


def hand_distance(verts: np.ndarray, faces: np.ndarray) -> MeshDistance:
    """The hand's distance structure: exact float64 closest triangles
    (:class:`~hoprep.geometry.TriangleTree`, built on this pose) and the welding of the
    previous hand of the same face count when it welds these vertices exactly."""
    verts, faces = np.asarray(verts, np.float64), np.asarray(faces, np.int64)
    md = MeshDistance(verts, faces, topology=_HAND_TOPOLOGY.get(len(faces)),
                      closest_triangles=TriangleTree(verts, faces))
    _HAND_TOPOLOGY.clear()
    _HAND_TOPOLOGY[len(faces)] = md.topology
    return md


@lru_cache(maxsize=4)
def hand_part_labels(mano_root: str | None, side: str) -> np.ndarray:
    """``face_part_labels`` of the MANO model (cached per process): (1552, 4) int32."""
    from hoprep.mano import face_part_labels, mano_model

    return face_part_labels(mano_model(mano_root, side=side))
