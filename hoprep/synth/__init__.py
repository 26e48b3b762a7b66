"""The built-in synthetic hand-object benchmark, written in the exact ObMan and DexYCB layouts.

Modules (import them directly; see docs/synth.md):

- :mod:`hoprep.synth.obman`: ``generate(out_dir, num, ...)``, the ObMan layout.
- :mod:`hoprep.synth.dexycb`: ``generate(out_dir, ...)``, the DexYCB layout (short videos).
- :mod:`hoprep.synth.primitives`, :mod:`hoprep.synth.shapes`, :mod:`hoprep.synth.ycb`: analytic
  objects (exact signed distance, NEGATIVE INSIDE; closed-form volume; meshes).
- :mod:`hoprep.synth.grasp`, :mod:`hoprep.synth.scene`, :mod:`hoprep.synth.motion`: hand poses,
  object placement at a target contact gap, camera placement, grasping motion.
- :mod:`hoprep.synth.camera`, :mod:`hoprep.synth.render`: pinhole cameras and the ray-cast
  renderer (no OpenGL); :mod:`hoprep.synth.preview`: preview grids read back from disk;
  :mod:`hoprep.synth.files`: byte-deterministic OBJ / pickle / YAML writers.

Units are metres; frames are OpenCV camera frames unless a name says Blender.
"""
