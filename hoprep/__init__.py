"""hoprep: data preparation for SDF-based hand-object reconstruction.

Reads ObMan and DexYCB (or the built-in synthetic benchmark in their layouts), builds hand
meshes from MANO parameters, and writes SDF training samples in the layout the gSDF /
AlignSDF / Grasping Field training codes read. Units are metres everywhere inside the library.
"""

__version__ = "0.1.0"
