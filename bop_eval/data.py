"""The dataset side of an evaluation: targets, GT instances, cameras and models, as flat arrays."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from nerfpose.bop_eval.models import EvalModel, build_model
from nerfpose.bop_eval.symmetry import MAX_SYM_DISC_STEP
from nerfpose.datasets.bop_io import (
    Target,
    load_models_info,
    load_scene_camera,
    load_scene_gt,
    load_scene_gt_info,
    load_test_targets,
)
from nerfpose.datasets.registry import DatasetInfo, get_dataset_info
from nerfpose.datasets.streams import scene_stream, stream_dir, stream_file, stream_image_size
from nerfpose.errors import InputError

log = logging.getLogger(__name__)


@dataclass
class EvalData:
    """Targets and GT of one dataset split.

    Images are the target images in the toolkit's order (scenes, then images, by first appearance
    in the targets file). GT instances of every target image are listed in gt_id order.

    Attributes:
        info: registry parameters (VSD delta, image size, object / scene ids).
        root: dataset folder (``DATASETS_ROOT/NAME``). split_dir: ``root/test`` (or ``test_TYPE``).
        targets: the targets file entries. targets_path: its path.
        im_scene, im_id: (I,) ids of the target images. im_K: (I, 3, 3). im_depth_scale: (I,).
        gt_image: (G,) image index. gt_id: (G,) position in scene_gt. gt_obj: (G,).
        gt_R: (G, 3, 3). gt_t: (G, 3) mm. gt_visib: (G,) visib_fract.
        quota: (image index, obj_id) -> inst_count.
        models_info: obj_id -> ModelInfo.
    """

    info: DatasetInfo
    root: Path
    split_dir: Path
    targets: list[Target]
    targets_path: Path
    im_scene: np.ndarray
    im_id: np.ndarray
    im_K: np.ndarray
    im_depth_scale: np.ndarray
    gt_image: np.ndarray
    gt_id: np.ndarray
    gt_obj: np.ndarray
    gt_R: np.ndarray
    gt_t: np.ndarray
    gt_visib: np.ndarray
    quota: dict[tuple[int, int], int]
    models_info: dict
    models_dir: Path
    max_sym_disc_step: float = MAX_SYM_DISC_STEP
    #: scene_id -> the stream its files were read from (None: classic layout); nerfpose.datasets.streams.
    scene_streams: dict[int, str | None] = field(default_factory=dict)
    _models: dict[int, EvalModel] = field(default_factory=dict, repr=False)

    @property
    def image_index(self) -> dict[tuple[int, int], int]:
        return {(int(s), int(i)): k for k, (s, i) in enumerate(zip(self.im_scene, self.im_id))}

    @property
    def width(self) -> int:
        return int(self.info.width)

    @property
    def height(self) -> int:
        return int(self.info.height)

    def obj_ids(self) -> list[int]:
        """Every object of the dataset (registry, else models_info)."""
        return list(self.info.obj_ids) if self.info.obj_ids else sorted(self.models_info)

    def scene_ids(self, split: str, split_type: str | None) -> list[int]:
        ids = self.info.scenes(split, self.root, split_type)
        return list(ids) if ids else sorted(set(int(s) for s in self.im_scene))

    def model(self, obj_id: int) -> EvalModel:
        """The evaluation model of ``obj_id`` (loaded on first use)."""
        m = self._models.get(obj_id)
        if m is None:
            if obj_id not in self.models_info:
                raise InputError(f"object {obj_id} has no entry in models_info.json",
                                 file=self.models_dir / "models_info.json", field=str(obj_id))
            m = build_model(obj_id, self.models_dir / f"obj_{obj_id:06d}.ply", self.models_info[obj_id],
                            self.max_sym_disc_step)
            self._models[obj_id] = m
        return m

    def depth_path(self, k: int) -> Path:
        sdir = self.split_dir / f"{int(self.im_scene[k]):06d}"
        st = self.scene_streams.get(int(self.im_scene[k]))
        ddir = stream_dir(sdir, "depth", st) if st and stream_dir(sdir, "depth", st).is_dir() else sdir / "depth"
        return ddir / f"{int(self.im_id[k]):06d}{self.info.depth_ext}"


def dataset_split(datasets_root: str | Path, dataset: str, split: str, split_type: str | None,
                  targets: str | Path | None) -> tuple[Path, DatasetInfo, Path, Path, list]:
    """-> (dataset folder, its DatasetInfo, split folder, targets file, targets list) of ``DATASET/SPLIT``.

    ``hbs`` reads the ``hb`` folder; the targets file defaults to the dataset's (``test_targets_bop19.json``).
    Raises :class:`InputError` naming the missing dataset or split folder.
    """
    root = Path(datasets_root) / ("hb" if dataset == "hbs" else dataset)
    if not root.is_dir():
        raise InputError(f"dataset folder not found (datasets root {datasets_root}, dataset '{dataset}')",
                         file=root, field="dataset")
    info = get_dataset_info(dataset, root)
    split_dir = root / info.split_dir_name(split, split_type)
    if not split_dir.is_dir():
        raise InputError("split folder not found", file=split_dir, field="split")
    targets_path = Path(targets) if targets is not None else root / info.targets_file
    return root, info, split_dir, targets_path, load_test_targets(targets_path)


def load_eval_data(datasets_root: str | Path, dataset: str, split: str = "test", split_type: str | None = None,
                   targets: str | Path | None = None, max_sym_disc_step: float = MAX_SYM_DISC_STEP,
                   stream: str | None = None) -> EvalData:
    """Read the targets, the GT of every target image and models_info of a dataset.

    Args:
        datasets_root: folder holding ``DATASET/`` folders. dataset: name (``lmo``...).
        split: ``test``. split_type: e.g. ``primesense`` for ``test_primesense``.
        targets: targets file (default: ``DATASET/test_targets_bop19.json``).
        stream: per-stream layout (``scene_gt_{stream}.json``...): the stream to read; None: as
            :func:`nerfpose.datasets.streams.scene_stream` picks (classic files, the toolkit's eval stream).
    """
    root, info, split_dir, targets_path, tlist = dataset_split(datasets_root, dataset, split, split_type, targets)
    models_dir = root / info.models_eval_dir
    models_info = load_models_info(models_dir / "models_info.json")

    # Order of scenes and images as the toolkit's nested dicts (first appearance).
    scene_images: dict[int, dict[int, None]] = {}
    quota_si: dict[tuple[int, int, int], int] = {}
    for t in tlist:
        scene_images.setdefault(t.scene_id, {})[t.im_id] = None
        quota_si[(t.scene_id, t.im_id, t.obj_id)] = t.inst_count

    im_scene, im_id, im_K, im_ds = [], [], [], []
    g_img, g_id, g_obj, g_R, g_t, g_vis = [], [], [], [], [], []
    streams: dict[int, str | None] = {}
    for scene_id, ims in scene_images.items():
        sdir = split_dir / f"{scene_id:06d}"
        if not sdir.is_dir():
            raise InputError(f"scene {scene_id} of the targets file has no folder", file=sdir,
                             field="scene_id", hint=f"targets: {targets_path}")
        st = scene_stream(dataset, sdir, scene_id, stream)
        streams[scene_id] = st
        f_gt, f_gti, f_cam = (stream_file(sdir, b, st) for b in ("scene_gt", "scene_gt_info", "scene_camera"))
        gt = load_scene_gt(f_gt)
        gti = load_scene_gt_info(f_gti)
        cams = load_scene_camera(f_cam)
        for im in ims:
            for fpath, d in ((f_gt, gt), (f_gti, gti), (f_cam, cams)):
                if im not in d:
                    raise InputError(f"target image {im} (scene {scene_id}) is missing", file=fpath,
                                     field=str(im))
            if len(gti[im]) != len(gt[im]):
                raise InputError(f"image {im}: {len(gti[im])} entries but {f_gt.name} has {len(gt[im])}",
                                 file=f_gti, field=str(im))
            k = len(im_scene)
            im_scene.append(scene_id)
            im_id.append(im)
            im_K.append(cams[im].K)
            im_ds.append(cams[im].depth_scale)
            for j, (g, gi) in enumerate(zip(gt[im], gti[im])):
                g_img.append(k)
                g_id.append(j)
                g_obj.append(g.obj_id)
                g_R.append(g.R)
                g_t.append(g.t)
                g_vis.append(gi.visib_fract)
    if info.width is None or info.height is None:
        # Per-stream datasets: the size of the streams' camera_{stream}.json, one size for all scenes.
        sizes = {st: stream_image_size(root, None, None, st) for st in set(streams.values())}
        if None in sizes.values() or len(set(sizes.values())) != 1:
            known = {k: v for k, v in sizes.items() if v is not None}
            raise InputError("image size unknown: the dataset is not in the registry and has no camera.json"
                             + (f" (streams with different sizes: {known}; evaluate them apart with --stream)"
                                if len(set(known.values())) > 1 else ""), file=root / info.camera_file)
        w, h = next(iter(sizes.values()))
        info = replace(info, width=w, height=h)
    index = {(s, i): k for k, (s, i) in enumerate(zip(im_scene, im_id))}
    quota = {(index[(s, i)], o): n for (s, i, o), n in quota_si.items()}
    return EvalData(
        info=info, root=root, split_dir=split_dir, targets=tlist, targets_path=targets_path,
        im_scene=np.array(im_scene, np.int64), im_id=np.array(im_id, np.int64),
        im_K=np.array(im_K, np.float64).reshape(-1, 3, 3), im_depth_scale=np.array(im_ds, np.float64),
        gt_image=np.array(g_img, np.int64), gt_id=np.array(g_id, np.int64), gt_obj=np.array(g_obj, np.int64),
        gt_R=np.array(g_R, np.float64).reshape(-1, 3, 3), gt_t=np.array(g_t, np.float64).reshape(-1, 3),
        gt_visib=np.array(g_vis, np.float64), quota=quota, models_info=models_info, models_dir=models_dir,
        max_sym_disc_step=max_sym_disc_step, scene_streams=streams,
    )
