"""gmsfm-lite: G-MASt3R-SfM, small enough to read and run on a laptop CPU.

Data flows one way: front end -> :class:`Scene` -> GVP (pruning) -> global
alignment (Eq. 1) -> bundle adjustment (Eq. 2) / MSO -> :class:`Reconstruction`
-> metrics, figures, export. The names below are the public API; the modules
(``gmsfm_lite.scene``, ``gmsfm_lite.alignment``, ...) are public too.

The first import of one of its modules that compute applies the package's thread policy
(:func:`gmsfm_lite.parallel.apply_thread_policy`: one torch thread unless
``$GMSFM_TORCH_THREADS`` says otherwise), so every caller runs with the same setting.
"""

__version__ = "0.1.0"

import sys

#: modules that import neither torch nor OpenCV: the command line's entry and its Ctrl-C handler
_LIGHT = {f"{__name__}.{m}" for m in ("cli", "cli_args", "errors", "pairing", "parallel")}


class _PolicyFirst:
    """A finder that applies the thread policy before the first other module of the package loads (then leaves)."""

    @staticmethod
    def find_spec(name, path=None, target=None):
        if name.startswith(f"{__name__}.") and name not in _LIGHT:
            from .parallel import ensure_thread_policy  # here: multiprocessing's import is slow for the CLI's start

            ensure_thread_policy()  # before any work, whoever imports the package (a bad setting: every time)
            sys.meta_path.remove(_PolicyFirst)
        return None  # the usual finders load the module


sys.meta_path.insert(0, _PolicyFirst)


# The names load on first use (PEP 562), so that ``import gmsfm_lite.cli`` costs milliseconds, not the
# seconds of importing torch: the command line's Ctrl-C handler is in place before any heavy import.
_HOME = {
    "alignment": "AlignmentConfig AlignmentResult global_alignment",
    "bundle_adjustment": "BAConfig BAResult BundleAdjuster bundle_adjust start_from_alignment",
    "correspondences": "Correspondences",
    "errors": "ConfigError DatasetError GmsfmError OutputExistsError ReconstructionError SceneFormatError",
    "folds": "FoldCheckConfig StackedPair fold_bridge pair_overlaps refuted_edges stacked_pairs",
    "loops": "loop_consensus",
    "metrics": "auc evaluate pair_errors point_cloud_metrics pose_metrics pruning_precision_recall",
    "pairing": "default_pair_graph parse_pair_graph select_pairs",
    "pipeline": "METHODS PipelineConfig RunResult run run_methods",
    "pointmaps": "focal_from_pointmap focals_from_scene intrinsics_from_pointmap intrinsics_from_scene",
    "reconstruction": "Reconstruction",
    "scene": "Scene read_scene scene_from_arrays write_scene",
    "synthetic": "PRESETS SynthConfig in_capture_order load_saved_scene make_scene preset synthesize",
}
_MODULE_OF = {name: module for module, names in _HOME.items() for name in names.split()}


def __getattr__(name: str):
    import importlib.util

    if name in _MODULE_OF:
        value = getattr(importlib.import_module(f".{_MODULE_OF[name]}", __name__), name)
    elif importlib.util.find_spec(f"{__name__}.{name}") is not None:  # gmsfm_lite.gvp and the like
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))


__all__ = [
    "__version__", "Scene", "read_scene", "write_scene", "scene_from_arrays",
    "SynthConfig", "PRESETS", "preset", "synthesize", "make_scene", "load_saved_scene", "in_capture_order",
    "default_pair_graph", "parse_pair_graph", "select_pairs",
    "Correspondences", "focal_from_pointmap", "focals_from_scene", "intrinsics_from_pointmap", "intrinsics_from_scene",
    "AlignmentConfig", "AlignmentResult", "global_alignment",
    "BAConfig", "BAResult", "BundleAdjuster", "bundle_adjust", "start_from_alignment",
    "METHODS", "PipelineConfig", "RunResult", "run", "run_methods", "Reconstruction",
    "auc", "evaluate", "pair_errors", "pose_metrics", "point_cloud_metrics", "pruning_precision_recall",
    "GmsfmError", "SceneFormatError", "ConfigError", "ReconstructionError", "OutputExistsError", "DatasetError",
]
