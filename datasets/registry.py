"""The dataset registry: one YAML file per known BOP dataset (``datasets/registry/NAME.yaml``).

A known dataset gets the parameters the official BOP toolkit hard-codes (VSD delta, nominal image
size, object and scene ids, model folders, the objects treated as symmetric by ADD-S/AD). An unknown
dataset (e.g. one made by ``nerfpose synth`` or a new capture) works from its own files with BOP
defaults: VSD delta 15 mm, image size from ``camera.json`` (or the first scene_camera/depth image),
object ids from ``models_eval/models_info.json`` and scene ids from the split folder.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from functools import cache
from importlib import resources
from pathlib import Path

from nerfpose.errors import InputError

BOP_DEFAULT_VSD_DELTA_MM = 15.0


@dataclass(frozen=True)
class DatasetInfo:
    """Parameters of one dataset.

    Attributes:
        name: dataset name as in result file names (``lmo``).
        vsd_delta: VSD misalignment tolerance (mm).
        width, height: nominal image size (px), the VSD canvas and MSPD's width normalisation.
        obj_ids: all object ids (per-object recalls are reported for each).
        symmetric_obj_ids: objects the AD error evaluates with ADD-S (toolkit list, not models_info).
        scene_ids: split name -> scene ids, or None to read them from the files.
        known: True when the parameters come from the registry.
    """

    name: str
    vsd_delta: float = BOP_DEFAULT_VSD_DELTA_MM
    width: int | None = None
    height: int | None = None
    obj_ids: tuple[int, ...] = ()
    symmetric_obj_ids: tuple[int, ...] = ()
    scene_ids: dict[str, tuple[int, ...]] | None = None
    models_dir: str = "models"
    models_eval_dir: str = "models_eval"
    camera_file: str = "camera.json"
    depth_ext: str = ".png"
    rgb_ext: str = ".png"
    gray_ext: str = ".png"
    default_split_type: dict[str, str] = field(default_factory=dict)
    targets_file: str = "test_targets_bop19.json"
    title: str = ""
    known: bool = False

    def split_dir_name(self, split: str, split_type: str | None = None) -> str:
        """Folder of a split: ``test`` or ``test_primesense`` (explicit or the dataset's default type)."""
        st = split_type if split_type is not None else self.default_split_type.get(split)
        return f"{split}_{st}" if st else split

    def scenes(self, split: str, root: str | os.PathLike | None = None,
               split_type: str | None = None) -> tuple[int, ...]:
        """Scene ids of a split: from the registry, else the numeric folders under ``root/split``."""
        if self.scene_ids is not None and split in self.scene_ids:
            return tuple(self.scene_ids[split])
        if root is None:
            return ()
        d = Path(root) / self.split_dir_name(split, split_type)
        if not d.is_dir():
            return ()
        return tuple(sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit()))


def _registry_files() -> dict[str, object]:
    base = resources.files("nerfpose.datasets") / "registry"
    return {p.name[:-5]: p for p in base.iterdir() if p.name.endswith(".yaml")}


def known_datasets() -> list[str]:
    """Names of the datasets in the registry, sorted."""
    return sorted(_registry_files())


@cache
def _load_known(name: str) -> DatasetInfo:
    import yaml  # here, not at the top: only a known dataset's lookup reads YAML (eval's start-up)

    p = _registry_files()[name]
    # the safe loader, in C where PyYAML has libyaml (the same documents, several times faster)
    d = yaml.load(p.read_text(encoding="utf-8"), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    scene_ids = d.get("scene_ids")
    return DatasetInfo(
        name=d["name"],
        vsd_delta=float(d.get("vsd_delta", BOP_DEFAULT_VSD_DELTA_MM)),
        width=int(d["im_size"][0]),
        height=int(d["im_size"][1]),
        obj_ids=tuple(d["obj_ids"]),
        symmetric_obj_ids=tuple(d.get("symmetric_obj_ids", [])),
        scene_ids=None if scene_ids is None else {k: tuple(v) for k, v in scene_ids.items()},
        models_dir=d.get("models_dir", "models"),
        models_eval_dir=d.get("models_eval_dir", "models_eval"),
        camera_file=d.get("camera_file", "camera.json"),
        depth_ext=d.get("depth_ext", ".png"),
        rgb_ext=d.get("rgb_ext", ".png"),
        gray_ext=d.get("gray_ext", ".png"),
        default_split_type=dict(d.get("default_split_type") or {}),
        targets_file=d.get("targets_file", "test_targets_bop19.json"),
        title=d.get("title", ""),
        known=True,
    )


def get_dataset_info(name: str, root: str | os.PathLike | None = None, strict: bool = False) -> DatasetInfo:
    """Parameters of dataset ``name``.

    Args:
        name: dataset name (``lmo``, ``tless``...). ``hbs`` maps to ``hb``.
        root: the dataset's own folder (``DATASETS_ROOT/name``); used to fill what an unknown dataset
            does not define (image size, object ids) from its files.
        strict: raise :class:`InputError` listing the known names when ``name`` is unknown (instead
            of falling back to BOP defaults).
    """
    if name == "hbs":
        name = "hb"
    files = _registry_files()
    if name in files:
        return _load_known(name)
    if strict:
        raise InputError(f"unknown dataset '{name}'; known: {', '.join(known_datasets())}", field="dataset")
    info = DatasetInfo(name=name, title=f"{name} (not in the registry: BOP defaults)")
    if root is not None:
        info = _fill_from_files(info, Path(root))
    return info


def _fill_from_files(info: DatasetInfo, root: Path) -> DatasetInfo:
    from nerfpose.datasets.bop_io import load_dataset_camera, load_models_info

    width = height = None
    cam = root / info.camera_file
    if cam.is_file():
        c = load_dataset_camera(cam)
        width, height = c.width, c.height
    obj_ids: tuple[int, ...] = ()
    for sub in (info.models_eval_dir, info.models_dir):
        mi = root / sub / "models_info.json"
        if mi.is_file():
            obj_ids = tuple(load_models_info(mi))
            break
    return replace(info, width=width, height=height, obj_ids=obj_ids)
