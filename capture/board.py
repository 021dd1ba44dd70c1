"""Calibration boards: the ``board.yaml`` schema, OpenCV board objects and the board image.

``board.yaml`` (read with ``yaml.safe_load``)::

    type: charuco            # charuco | aruco_grid
    squares_x: 7             # charuco: chessboard squares in x; aruco_grid: markers in x
    squares_y: 5             # charuco: squares in y;              aruco_grid: markers in y
    square_mm: 40.0          # charuco only: side of a chessboard square
    marker_mm: 20.0          # side of an ArUco marker
    separation_mm: 10.0      # aruco_grid only: gap between markers
    dictionary: DICT_6X6_250 # an OpenCV predefined dictionary name
    legacy_pattern: false    # charuco only: OpenCV < 4.6 layout for even squares_y
    margin_mm: 10.0          # optional: white margin around the pattern when printed

The board frame is OpenCV's board frame in mm: origin at the top-left corner of the pattern (as
``generateImage`` draws it), x to the right along the squares, y down along the rows, z = x × y, which
points INTO the table for a board lying face up. Points above the board therefore have z < 0; the
"up" direction (board normal towards the camera) is −z.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from nerfpose.atomic import write_text
from nerfpose.errors import InputError

BOARD_TYPES = ("charuco", "aruco_grid")
UP_IN_BOARD = np.array([0.0, 0.0, -1.0])  # the board normal pointing away from the table


@dataclass(frozen=True)
class BoardSpec:
    """A printed board. Lengths in mm. See the module docstring for the fields."""

    type: str = "charuco"
    squares_x: int = 7
    squares_y: int = 5
    square_mm: float = 40.0
    marker_mm: float = 20.0
    separation_mm: float = 10.0
    dictionary: str = "DICT_6X6_250"
    legacy_pattern: bool = False
    margin_mm: float = 10.0

    @property
    def size_mm(self) -> tuple[float, float]:
        """(width, height) of the pattern in mm (without margin)."""
        if self.type == "charuco":
            return (self.squares_x * self.square_mm, self.squares_y * self.square_mm)
        w = self.squares_x * self.marker_mm + (self.squares_x - 1) * self.separation_mm
        h = self.squares_y * self.marker_mm + (self.squares_y - 1) * self.separation_mm
        return (w, h)

    @property
    def centre_mm(self) -> np.ndarray:
        """Centre of the pattern in the board frame (3,), mm."""
        w, h = self.size_mm
        return np.array([w / 2.0, h / 2.0, 0.0])

    def to_dict(self) -> dict:
        d = asdict(self)
        if self.type == "aruco_grid":
            d.pop("square_mm")
            d.pop("legacy_pattern")
        else:
            d.pop("separation_mm")
        return d


def dictionary_names() -> list[str]:
    """The OpenCV predefined ArUco dictionary names (``DICT_...``)."""
    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))


def get_dictionary(name: str):
    """OpenCV dictionary object by name (``DICT_6X6_250``); unknown names list the known ones."""
    if not isinstance(name, str) or not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise InputError(f"unknown ArUco dictionary {name!r}; known: {', '.join(dictionary_names())}",
                         field="dictionary")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def _check(spec: BoardSpec, path: str | None) -> BoardSpec:
    def bad(msg: str, fld: str) -> InputError:
        return InputError(msg, file=path, field=fld)

    if spec.type not in BOARD_TYPES:
        raise bad(f"type must be one of {', '.join(BOARD_TYPES)}, got {spec.type!r}", "type")
    for k in ("squares_x", "squares_y"):
        v = getattr(spec, k)
        if isinstance(v, bool) or not isinstance(v, int) or v < (2 if spec.type == "charuco" else 1):
            raise bad(f"must be an integer >= 2 (charuco) / >= 1 (aruco_grid), got {v!r}", k)
    for k in ("square_mm", "marker_mm", "separation_mm", "margin_mm"):
        v = getattr(spec, k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
            raise bad(f"must be a non-negative number (mm), got {v!r}", k)
    if spec.marker_mm <= 0:
        raise bad("must be positive", "marker_mm")
    if spec.type == "charuco" and not spec.marker_mm < spec.square_mm:
        raise bad(f"marker_mm ({spec.marker_mm}) must be smaller than square_mm ({spec.square_mm})", "marker_mm")
    if not isinstance(spec.legacy_pattern, bool):
        raise bad(f"must be true or false, got {spec.legacy_pattern!r}", "legacy_pattern")
    try:
        d = get_dictionary(spec.dictionary)
    except InputError as e:
        raise bad(e.message, "dictionary") from None
    n_markers = (spec.squares_x * spec.squares_y) // 2 if spec.type == "charuco" else spec.squares_x * spec.squares_y
    n_dict = len(d.bytesList)
    if n_markers > n_dict:
        raise bad(f"board needs {n_markers} markers but {spec.dictionary} has only {n_dict}", "dictionary")
    return spec


def board_from_dict(d: dict, path: str | None = None) -> BoardSpec:
    """Validate a board dict (as in board.yaml) -> BoardSpec. Unknown keys are an error."""
    if not isinstance(d, dict):
        raise InputError("board file must hold a mapping of keys", file=path)
    fields = set(BoardSpec.__dataclass_fields__)
    unknown = sorted(set(d) - fields)
    if unknown:
        raise InputError(f"unknown key(s) {unknown}; known: {sorted(fields)}", file=path, field=unknown[0])
    for req in ("type", "squares_x", "squares_y", "marker_mm", "dictionary"):
        if req not in d:
            raise InputError(f"missing key '{req}'", file=path, field=req)
    if d["type"] == "charuco" and "square_mm" not in d:
        raise InputError("missing key 'square_mm' (charuco)", file=path, field="square_mm")
    if d["type"] == "aruco_grid" and "separation_mm" not in d:
        raise InputError("missing key 'separation_mm' (aruco_grid)", file=path, field="separation_mm")
    vals = dict(d)
    for k in ("square_mm", "marker_mm", "separation_mm", "margin_mm"):
        if k in vals and isinstance(vals[k], int) and not isinstance(vals[k], bool):
            vals[k] = float(vals[k])
    return _check(BoardSpec(**vals), path)


def load_board(path: str | os.PathLike) -> BoardSpec:
    """Read and validate ``board.yaml``."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("board file not found", file=path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read board file: {e}", file=path) from None
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as e:
        line = getattr(getattr(e, "problem_mark", None), "line", None)
        raise InputError(f"invalid YAML: {getattr(e, 'problem', e)}", file=path,
                         line=None if line is None else line + 1) from None
    return board_from_dict(d, str(path))


def save_board(path: str | os.PathLike, spec: BoardSpec) -> None:
    """Write ``board.yaml`` (atomic)."""
    header = "# nerfpose board: lengths in mm; board frame = OpenCV's (origin top-left, x right, y down, z into the table)\n"
    write_text(path, header + yaml.safe_dump(spec.to_dict(), sort_keys=False))


def make_cv_board(spec: BoardSpec):
    """The OpenCV board object (``cv2.aruco.CharucoBoard`` or ``cv2.aruco.GridBoard``), lengths in mm."""
    d = get_dictionary(spec.dictionary)
    if spec.type == "charuco":
        b = cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), float(spec.square_mm), float(spec.marker_mm), d)
        b.setLegacyPattern(bool(spec.legacy_pattern))
        return b
    return cv2.aruco.GridBoard((spec.squares_x, spec.squares_y), float(spec.marker_mm), float(spec.separation_mm), d)


def board_image(spec: BoardSpec, px_per_mm: float = 10.0, margin: bool = False) -> np.ndarray:
    """OpenCV's own image of the board pattern, (H, W) uint8 (black 0, white 255).

    Pixel (col u, row v) of the returned image covers board coordinates
    ``[u / px_per_mm, (u + 1) / px_per_mm) x [v / px_per_mm, (v + 1) / px_per_mm)`` mm (its centre at
    ``(u + 0.5) / px_per_mm``); with ``margin=True`` a white margin of ``spec.margin_mm`` surrounds the
    pattern and the mapping shifts by it.
    """
    w_mm, h_mm = spec.size_mm
    w = int(round(w_mm * px_per_mm))
    h = int(round(h_mm * px_per_mm))
    img = make_cv_board(spec).generateImage((w, h), marginSize=0, borderBits=1)
    if margin and spec.margin_mm > 0:
        m = int(round(spec.margin_mm * px_per_mm))
        img = np.pad(img, m, constant_values=255)
    return img


def charuco_corners_mm(spec: BoardSpec) -> np.ndarray:
    """Board-frame positions (N, 3) mm of the ChArUco chessboard corners, in OpenCV's id order."""
    if spec.type != "charuco":
        raise InputError("chessboard corners exist only for type: charuco", field="type")
    return np.asarray(make_cv_board(spec).getChessboardCorners(), dtype=np.float64).reshape(-1, 3)


def marker_corners_mm(spec: BoardSpec) -> tuple[np.ndarray, np.ndarray]:
    """Marker ids (M,) and their corners (M, 4, 3) mm in the board frame (OpenCV's corner order)."""
    b = make_cv_board(spec)
    ids = np.asarray(b.getIds()).ravel()
    corners = np.asarray(b.getObjPoints(), dtype=np.float64).reshape(-1, 4, 3)
    return ids, corners
