"""Front ends: real images (or a real MASt3R run) in, a scene file out.

* :mod:`~gmsfm_lite.frontends.classical` — SIFT keypoints, exhaustive matching and
  pointmaps from two-view triangulation: a MASt3R stand-in that runs on any CPU.
* :mod:`~gmsfm_lite.frontends.mast3r_adapter` — the outputs of a real MASt3R run
  made elsewhere (matches per pair, canonical pointmaps per image) as a scene.

Both hand a :class:`~gmsfm_lite.scene.Scene` to the pipeline; ``docs/real-images.md``
says how they differ from MASt3R and how to run them.
"""

from .classical import ClassicalConfig, ClassicalResult, predict_scene, run_classical
from .mast3r_adapter import load_mast3r_folder, save_mast3r_folder, scene_from_mast3r_arrays

__all__ = [
    "ClassicalConfig", "ClassicalResult", "predict_scene", "run_classical",
    "scene_from_mast3r_arrays", "load_mast3r_folder", "save_mast3r_folder",
]
