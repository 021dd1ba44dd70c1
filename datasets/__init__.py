"""BOP-format file I/O, the dataset registry and the synthetic capture generator.

Floor 1 of the import graph (see docs/architecture.md): numpy, PIL, trimesh; no torch. The synthetic
generator (:mod:`nerfpose.synth.generate`) sits at the top floor and is not imported here.
"""

from nerfpose.datasets.bop_io import (  # noqa: F401
    CaptureCamera,
    DatasetCamera,
    GtInfo,
    GtInstance,
    ModelInfo,
    Results,
    SceneCamera,
    Target,
    load_capture_camera,
    load_dataset_camera,
    load_depth,
    load_json,
    load_mask,
    load_models_info,
    load_ply,
    load_results_csv,
    load_scene_camera,
    load_scene_gt,
    load_scene_gt_info,
    load_test_targets,
    save_capture_camera,
    save_dataset_camera,
    save_depth,
    save_mask,
    save_models_info,
    save_ply,
    save_results_csv,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
    save_test_targets,
)
from nerfpose.datasets.registry import DatasetInfo, get_dataset_info, known_datasets  # noqa: F401
