"""Per-stream scene files of the BOP-H3 / BOP-Industrial layout (``scene_camera_{stream}.json``, ...).

A classic BOP scene folder has one ``scene_camera.json``, ``scene_gt.json``, ``scene_gt_info.json``,
``scene_gt_coco.json``, ``mask/``, ``mask_visib/`` and ``depth/``. A multi-stream one (HOT3D, IPD,
XYZ-IBD, ITODD-MV) has them once per stream, named ``scene_camera_{stream}.json``, ...,
``mask_visib_{stream}/``, ``depth_{stream}/``, where the stream is what bop_toolkit's
``dataset_params.get_split_params`` calls the ``gt_file_suffix``: the sensor (``photoneo``, ``xyz``,
``3dlong``) or, where a sensor's modalities are annotated apart (HOT3D), the modality (``rgb``,
``gray1``). The toolkit evaluates one stream per scene (``eval_sensor`` / ``eval_modality``):
:data:`TOOLKIT_EVAL_STREAMS` lists it for the datasets it knows.

Which stream a scene is read from (:func:`scene_stream`): ``--stream`` when given; else the classic
files when the folder has them; else the toolkit's eval stream of a known dataset; else the folder's
only stream; a folder with several streams and no choice is an error listing them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from nerfpose.errors import InputError


def _hot3d(scene_id: int) -> str:
    # dataset_params.py: quest3 scenes are evaluated on gray1, aria scenes on rgb.
    if 1288 <= scene_id < 1849 or 0 <= scene_id < 1288:
        return "gray1"
    if 3365 <= scene_id < 3832 or 1849 <= scene_id < 3365:
        return "rgb"
    raise InputError(f"scene {scene_id} is not a HOT3D scene (quest3 0-1848, aria 1849-3831)", field="scene_id")


#: dataset -> its evaluation stream (a name, or scene_id -> name), from bop_toolkit's dataset_params.py.
TOOLKIT_EVAL_STREAMS: dict[str, str | Callable[[int], str]] = {
    "hot3d": _hot3d,
    "ipd": "photoneo",
    "xyzibd": "xyz",
    "itoddmv": "3dlong",
}


def stream_file(scene_dir: str | Path, base: str, stream: str | None) -> Path:
    """``scene_dir/{base}_{stream}.json`` (or ``{base}.json`` for the classic layout, stream None)."""
    return Path(scene_dir) / (f"{base}_{stream}.json" if stream else f"{base}.json")


def stream_dir(scene_dir: str | Path, base: str, stream: str | None) -> Path:
    """``scene_dir/{base}_{stream}`` (``mask_visib_rgb``), or ``scene_dir/{base}`` when stream is None."""
    return Path(scene_dir) / (f"{base}_{stream}" if stream else base)


def streams_in(scene_dir: str | Path) -> list[str]:
    """The streams of a scene folder: the names ``X`` of its ``scene_camera_X.json`` files, sorted."""
    d = Path(scene_dir)
    if not d.is_dir():
        return []
    pre, suf = "scene_camera_", ".json"
    return sorted(p.name[len(pre):-len(suf)] for p in d.iterdir()
                  if p.name.startswith(pre) and p.name.endswith(suf) and len(p.name) > len(pre) + len(suf))


def scene_stream(dataset: str, scene_dir: str | Path, scene_id: int, stream: str | None = None) -> str | None:
    """The stream a scene is read from (None: the classic files); see the module docstring.

    Raises InputError naming the folder when ``stream`` is not in it, or when it has several streams and
    neither ``stream`` nor the toolkit's table picks one.
    """
    d = Path(scene_dir)
    have = streams_in(d)
    if stream:
        if stream not in have:
            raise InputError(f"scene {scene_id} has no stream '{stream}' (no scene_camera_{stream}.json; streams: "
                             f"{', '.join(have) or 'none, classic layout'})", file=d, field="stream")
        return stream
    if (d / "scene_camera.json").is_file() or not have:
        return None
    known = TOOLKIT_EVAL_STREAMS.get(dataset)
    if known is not None:
        s = known(scene_id) if callable(known) else known
        if s in have:
            return s
    if len(have) == 1:
        return have[0]
    raise InputError(f"scene {scene_id} has several streams ({', '.join(have)}) and none is chosen",
                     file=d, field="stream", hint="give --stream NAME")


def stream_image_size(root: str | Path, width: int | None, height: int | None, stream: str | None
                      ) -> tuple[int, int] | None:
    """(W, H) px of a stream: the dataset's size when known (registry / ``camera.json``), else the
    stream's ``camera_{stream}.json`` (BOP-Industrial's per-sensor camera files); None if neither."""
    if width is not None and height is not None:
        return int(width), int(height)
    if stream:
        p = Path(root) / f"camera_{stream}.json"
        if p.is_file():
            from nerfpose.datasets.bop_io import load_dataset_camera

            c = load_dataset_camera(p)
            return int(c.width), int(c.height)
    return None
