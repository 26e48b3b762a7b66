"""The MANO hand model: loading (official or license-free stand-in), the numpy layer,
the closed-wrist faces and per-face part labels. See docs/mano.md for the conventions."""

from hoprep.mano.layer import GSDF_TRANSFORM_ORDER, JOINT_NAMES_21, JOINT_REORDER_21
from hoprep.mano.layer import ManoLayer, ManoOutput, rodrigues
from hoprep.mano.loader import TIP_VERTEX_IDS, ManoModel, load_mano, resolve_mano_root
from hoprep.mano.loader import mano_model, standin_cache_dir
from hoprep.mano.standin import write_standin
from hoprep.mano.topology import boundary_loops, closed_faces, face_part_labels

__all__ = ["GSDF_TRANSFORM_ORDER", "JOINT_NAMES_21", "JOINT_REORDER_21", "ManoLayer", "ManoModel",
           "ManoOutput", "TIP_VERTEX_IDS", "boundary_loops", "closed_faces", "face_part_labels",
           "load_mano", "mano_model", "resolve_mano_root", "rodrigues", "standin_cache_dir", "write_standin"]
