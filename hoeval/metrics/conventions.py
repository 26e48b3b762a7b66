"""The conventions that change a metric's value, gathered in one record.

Every score run writes this record into ``summary.json`` so that a leaderboard only compares
rows computed the same way (docs/hoeval-score.md lists what each field does).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from hoprep.errors import InputError

__all__ = ["Conventions", "ALIGN_CHOICES", "JOINT_CHOICES", "CENTER_CHOICES", "PROTOCOLS",
           "DEFAULT_PROTOCOL", "for_protocol"]

ALIGN_CHOICES = ("scale-translation", "none", "scale-translation-per-part")
JOINT_CHOICES = ("wrist-relative", "absolute")
CENTER_CHOICES = ("camera", "wrist-relative")
INSIDE_CHOICES = ("auto", "winding-number", "pseudonormal", "libigl")
ICP_KEEP_CHOICES = ("best", "last")
CONTACT_FRAME_CHOICES = ("raw", "aligned")
GRID_DTYPE_CHOICES = ("float64", "float32")
IOU_INSIDE_CHOICES = ("winding-number", "parity")


#: The protocol of ``Conventions()``, :func:`for_protocol`, :func:`hoeval.score.score` and
#: ``hoeval score`` when none is named: gSDF's released chain, the published rows' protocol.
DEFAULT_PROTOCOL = "gsdf"

#: The geometrically exact procedure (docs/hoeval-score.md has the step-by-step table).
_EXACT = {"align": "scale-translation", "joints": "wrist-relative", "center": "camera",
          "voxel_size_m": 0.005, "n_points": 30_000, "inside_test": "winding-number",
          "icp_max_iter": 100, "icp_tol_m": 1e-5, "iou_points": 20_000, "icp_stop_rms_m": 0.0,
          "icp_keep": "best", "contact_frame": "raw", "volume_gate": False,
          "grid_dtype": "float64", "iou_inside": "winding-number"}
#: What each protocol sets: every field of :class:`Conventions` except the run's own (``seed``,
#: ``pck_max_m``, ``protocol``). ``exact`` is the geometrically exact procedure; ``gsdf``
#: reproduces gSDF's released chain (``recon.py``'s ICP and written meshes, ``tools/eval.py``,
#: ``tools/eval_contact.py``); ``halo`` the Occupancy Networks ``im2mesh/eval.py`` settings of
#: the HALO set (100,000 points, no alignment, ray-parity inside test for the IoU).
PROTOCOLS: dict[str, dict] = {
    "exact": _EXACT,
    "gsdf": {**_EXACT, "joints": "absolute", "icp_stop_rms_m": 1e-3, "icp_keep": "last",
             "contact_frame": "aligned", "volume_gate": True, "inside_test": "libigl",
             "grid_dtype": "float32"},
    "halo": {**_EXACT, "align": "none", "n_points": 100_000, "iou_points": 100_000,
             "iou_inside": "parity"},
}


@dataclass(frozen=True)
class Conventions:
    """Settings of a score run (lengths in metres).

    A field left out (None) takes the value of ``protocol``'s preset (:data:`PROTOCOLS`), and
    ``protocol`` defaults to :data:`DEFAULT_PROTOCOL`: ``Conventions()`` is the same record as
    ``for_protocol()`` and as what :func:`hoeval.score.score` and ``hoeval score`` use when no
    protocol is named. "(default)" below marks the ``exact`` preset's value.

    >>> Conventions().protocol, Conventions().inside_test, Conventions(protocol="exact").inside_test
    ('gsdf', 'libigl', 'winding-number')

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
        docs/metric-definitions.md#inside-tests; exact on closed meshes, :mod:`hoprep.geometry.inside`), or the sign
        of :class:`hoprep.geometry.sdf.MeshDistance`: ``auto`` (pseudo-normal on closed
        oriented meshes, winding number on others) or ``pseudonormal`` (closed meshes only).
        ``libigl``: libigl's default signed distance ``(1 - 2w) d`` (gSDF's
        ``igl.signed_distance``): inside where ``w > 0.5`` (``w = -1`` is outside), the
        depth of a vertex is ``(2w - 1) d``.
    icp_max_iter, icp_tol_m : int, float
        ICP stopping rule: at most this many iterations, or an RMS improvement below
        ``icp_tol_m`` metres.
    icp_stop_rms_m : float
        Also stop as soon as the RMS pair distance is below this, metres (gSDF: 0.001, so a
        prediction within 1 mm keeps the initialisation); 0: no such rule.
    icp_keep : str
        ``best`` (the transform of lowest RMS seen) or ``last`` (the transform the loop
        ends with, gSDF's).
    contact_frame : str
        ``raw`` (contact on the predicted meshes as loaded) or ``aligned`` (on the meshes
        moved by the hand's alignment, as gSDF's ``recon.py`` writes them).
    volume_gate : bool
        Zero intersection volume when no hand vertex is inside the object (gSDF).
    grid_dtype : str
        ``float32``: the intersection grid's coordinates accumulated in float32 as gSDF's
        ``uniform_box_sampling`` does; ``float64``: exact multiples of the spacing.
    iou_points : int
        Uniform samples in the union bounding box for the volumetric IoU (20,000;
        seed-to-seed spread in docs/hoeval-score.md).
    iou_inside : str
        Inside test of the IoU: ``winding-number`` (``|w| >= 0.5``) or ``parity`` (an odd
        crossing count, Occupancy Networks' ``check_mesh_contains``).
    protocol : str
        The preset these settings started from (``exact``, ``gsdf``, ``halo``); fields that
        differ from it are listed by :meth:`overridden`.
    pck_max_m : float
        Upper end of the PCK curve whose area is ``auc_pck_0_5cm`` (0.05 m).
    """

    align: str = None
    joints: str = None
    center: str = None
    voxel_size_m: float = None
    n_points: int = None
    seed: int = 0
    inside_test: str = None
    icp_max_iter: int = None
    icp_tol_m: float = None
    iou_points: int = None
    pck_max_m: float = 0.05
    icp_stop_rms_m: float = None
    icp_keep: str = None
    contact_frame: str = None
    volume_gate: bool = None
    grid_dtype: str = None
    iou_inside: str = None
    protocol: str = DEFAULT_PROTOCOL

    def __post_init__(self):
        if self.protocol not in PROTOCOLS:
            raise InputError(None, f"protocol must be one of {', '.join(PROTOCOLS)}; got {self.protocol!r}")
        for name, value in PROTOCOLS[self.protocol].items():
            if getattr(self, name) is None:  # not given: the protocol's value
                object.__setattr__(self, name, value)
        choices_of = {"align": ALIGN_CHOICES, "joints": JOINT_CHOICES, "center": CENTER_CHOICES,
                      "inside_test": INSIDE_CHOICES, "icp_keep": ICP_KEEP_CHOICES,
                      "contact_frame": CONTACT_FRAME_CHOICES, "grid_dtype": GRID_DTYPE_CHOICES,
                      "iou_inside": IOU_INSIDE_CHOICES, "protocol": tuple(PROTOCOLS)}
        for field, choices in choices_of.items():
            value = getattr(self, field)
            if value not in choices:
                raise InputError(None, f"{field} must be one of {', '.join(choices)}; got {value!r}")
        if not self.voxel_size_m > 0:
            raise InputError(None, f"voxel size must be > 0 m, got {self.voxel_size_m}")
        for field in ("n_points", "iou_points", "icp_max_iter"):
            if int(getattr(self, field)) < 1:
                raise InputError(None, f"{field} must be >= 1, got {getattr(self, field)}")
        if not self.icp_stop_rms_m >= 0:
            raise InputError(None, f"icp_stop_rms_m must be >= 0 m, got {self.icp_stop_rms_m}")

    def overridden(self) -> list[str]:
        """The fields whose value differs from the protocol's preset, in field order."""
        preset = PROTOCOLS[self.protocol]
        return [f.name for f in fields(self)
                if f.name in preset and getattr(self, f.name) != preset[f.name]]

    def as_dict(self) -> dict:
        """Every field (``summary.json`` adds the :meth:`overridden` names)."""
        return asdict(self)


def for_protocol(protocol: str = DEFAULT_PROTOCOL, **overrides) -> Conventions:
    """The conventions of a protocol, with some fields set otherwise.

    Parameters
    ----------
    protocol : str
        ``gsdf`` (default), ``exact`` or ``halo`` (:data:`PROTOCOLS`).
    **overrides
        Conventions fields; a value of None keeps the protocol's (so a CLI flag that was not
        given changes nothing).

    Examples
    --------
    >>> c = for_protocol("gsdf", n_points=5000, align=None)
    >>> c.protocol, c.icp_stop_rms_m, c.overridden()
    ('gsdf', 0.001, ['n_points'])
    """
    if protocol not in PROTOCOLS:
        raise InputError(None, f"protocol must be one of {', '.join(PROTOCOLS)}; got {protocol!r}")
    given = {k: v for k, v in overrides.items() if v is not None}
    return Conventions(protocol=protocol, **given)
