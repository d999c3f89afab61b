"""gmsfm-lite: G-MASt3R-SfM, small enough to read and run on a laptop CPU.

Data flows one way: front end -> :class:`Scene` -> GVP (pruning) -> global
alignment (Eq. 1) -> bundle adjustment (Eq. 2) / MSO -> :class:`Reconstruction`
-> metrics, figures, export. The names below are the public API; the modules
(``gmsfm_lite.scene``, ``gmsfm_lite.alignment``, ...) are public too.
"""

__version__ = "0.1.0"

from .alignment import AlignmentConfig, AlignmentResult, global_alignment
from .bundle_adjustment import BAConfig, BAResult, BundleAdjuster, bundle_adjust, start_from_alignment
from .correspondences import Correspondences
from .errors import ConfigError, DatasetError, GmsfmError, OutputExistsError, ReconstructionError, SceneFormatError
from .metrics import auc, evaluate, pair_errors, point_cloud_metrics, pose_metrics, pruning_precision_recall
from .pipeline import METHODS, PipelineConfig, RunResult, run, run_methods
from .pointmaps import focal_from_pointmap, focals_from_scene, intrinsics_from_pointmap, intrinsics_from_scene
from .reconstruction import Reconstruction
from .scene import Scene, read_scene, scene_from_arrays, write_scene
from .synthetic import PRESETS, SynthConfig, load_saved_scene, make_scene, preset, synthesize

__all__ = [
    "__version__", "Scene", "read_scene", "write_scene", "scene_from_arrays",
    "SynthConfig", "PRESETS", "preset", "synthesize", "make_scene", "load_saved_scene",
    "Correspondences", "focal_from_pointmap", "focals_from_scene", "intrinsics_from_pointmap", "intrinsics_from_scene",
    "AlignmentConfig", "AlignmentResult", "global_alignment",
    "BAConfig", "BAResult", "BundleAdjuster", "bundle_adjust", "start_from_alignment",
    "METHODS", "PipelineConfig", "RunResult", "run", "run_methods", "Reconstruction",
    "auc", "evaluate", "pair_errors", "pose_metrics", "point_cloud_metrics", "pruning_precision_recall",
    "GmsfmError", "SceneFormatError", "ConfigError", "ReconstructionError", "OutputExistsError", "DatasetError",
]
