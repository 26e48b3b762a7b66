"""The conventions that change a metric's value, gathered in one record.

Every score run writes this record into ``summary.json`` so that a leaderboard only compares
rows computed the same way (docs/hoeval-score.md lists what each field does).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from hoprep.errors import HoprepError

__all__ = ["Conventions", "ALIGN_CHOICES", "JOINT_CHOICES", "CENTER_CHOICES"]

ALIGN_CHOICES = ("scale-translation", "none", "scale-translation-per-part")
JOINT_CHOICES = ("wrist-relative", "absolute")
CENTER_CHOICES = ("camera", "wrist-relative")
INSIDE_CHOICES = ("auto", "winding-number", "pseudonormal")


@dataclass(frozen=True)
class Conventions:
    """Settings of a score run (lengths in metres).

    Attributes
    ----------
    align : str
        ``scale-translation`` (hand ICP, object gets the hand's transform; default),
        ``none`` (camera frame as predicted) or ``scale-translation-per-part``.
    joints : str
        ``wrist-relative`` (default) or ``absolute`` joint errors.
    center : str
        ``camera`` (default) or ``wrist-relative`` object center and corner errors.
    voxel_size_m : float
        Grid spacing of the intersection volume, metres (0.005 = 0.5 cm).
    n_points : int
        Surface samples per mesh (30,000).
    seed : int
        Global seed; each sample's streams derive from (seed, id).
    inside_test : str
        How the contact and volume metrics decide "inside": ``winding-number`` (default:
        generalised winding number ``|w| >= 0.5``, robust for non-watertight predictions,
        docs/metrics.md; exact on closed meshes, :mod:`hoeval.metrics.inside`), or the sign
        of :class:`hoprep.geometry.sdf.MeshDistance`: ``auto`` (pseudo-normal on closed
        oriented meshes, winding number on others) or ``pseudonormal`` (closed meshes only).
    icp_max_iter, icp_tol_m : int, float
        ICP stopping rule: at most this many iterations, or an RMS improvement below
        ``icp_tol_m`` metres.
    iou_points : int
        Uniform samples in the union bounding box for the volumetric IoU (20,000: standard
        error of the IoU below 0.4%).
    pck_max_m : float
        Upper end of the PCK curve whose area is ``auc_pck_0_5cm`` (0.05 m).
    """

    align: str = "scale-translation"
    joints: str = "wrist-relative"
    center: str = "camera"
    voxel_size_m: float = 0.005
    n_points: int = 30_000
    seed: int = 0
    inside_test: str = "winding-number"
    icp_max_iter: int = 100
    icp_tol_m: float = 1e-5
    iou_points: int = 20_000
    pck_max_m: float = 0.05

    def __post_init__(self):
        for field, value, choices in (("align", self.align, ALIGN_CHOICES),
                                      ("joints", self.joints, JOINT_CHOICES),
                                      ("center", self.center, CENTER_CHOICES)):
            if value not in choices:
                raise HoprepError(f"{field} must be one of {', '.join(choices)}; got {value!r}")
        if not self.voxel_size_m > 0:
            raise HoprepError(f"voxel size must be > 0 m, got {self.voxel_size_m}")
        for field in ("n_points", "iou_points", "icp_max_iter"):
            if int(getattr(self, field)) < 1:
                raise HoprepError(f"{field} must be >= 1, got {getattr(self, field)}")
        if self.inside_test not in INSIDE_CHOICES:
            raise HoprepError(f"inside_test must be one of {', '.join(INSIDE_CHOICES)}; "
                              f"got {self.inside_test!r}")

    def as_dict(self) -> dict:
        """The record written to ``summary.json``."""
        return asdict(self)
