"""Print a board (board.yaml) at true scale: a PNG with DPI metadata or a PDF page of the exact size.

The board's parameters are written in the bottom margin. Print at 100 % ("actual size"), then measure
one square: it must be square_mm (charuco) or marker_mm (aruco_grid) long.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from nerfpose.atomic import atomic_open
from nerfpose.errors import InputError

from .board import BoardSpec, board_image, load_board

MM_PER_INCH = 25.4


def render_print(spec: BoardSpec, dpi: float = 300.0, text_mm: float = 8.0) -> np.ndarray:
    """(H, W) uint8 page image: margin, the pattern at ``dpi`` and a strip of ``text_mm`` with the parameters.

    One pixel is 25.4 / dpi mm, so the pattern is exactly ``spec.size_mm`` when printed at ``dpi``.
    """
    ppm = dpi / MM_PER_INCH
    img = board_image(spec, ppm, margin=False)
    m = int(round(spec.margin_mm * ppm))
    strip = int(round(text_mm * ppm))
    h, w = img.shape
    page = np.full((h + 2 * m + strip, w + 2 * m), 255, np.uint8)
    page[m:m + h, m:m + w] = img
    if spec.type == "charuco":
        txt = (f"ChArUco {spec.squares_x}x{spec.squares_y} squares, square {spec.square_mm:g} mm, marker "
               f"{spec.marker_mm:g} mm, {spec.dictionary}, legacy_pattern {str(spec.legacy_pattern).lower()}")
    else:
        txt = (f"ArUco grid {spec.squares_x}x{spec.squares_y} markers, marker {spec.marker_mm:g} mm, "
               f"separation {spec.separation_mm:g} mm, {spec.dictionary}")
    txt += f" | print at 100 % ({dpi:g} dpi); pattern {spec.size_mm[0]:g} x {spec.size_mm[1]:g} mm"
    font = cv2.FONT_HERSHEY_SIMPLEX
    avail_w = page.shape[1] - 2 * max(m, int(2 * ppm))
    target_h = max(int(0.45 * strip), 6)
    (tw, th), _ = cv2.getTextSize(txt, font, 1.0, 1)
    scale = min(target_h / th, avail_w / tw)
    thick = max(1, int(round(scale * 1.5)))
    (tw, th), _ = cv2.getTextSize(txt, font, scale, thick)
    y = m + h + (strip + th) // 2 + max(m - strip, 0) // 2
    y = min(y, page.shape[0] - 2)
    cv2.putText(page, txt, (max(m, int(2 * ppm)), y), font, scale, 0, thick, cv2.LINE_AA)
    return page


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("board", type=Path, help="board.yaml")
    p.add_argument("--out", type=Path, required=True, help="output .png or .pdf")
    p.add_argument("--dpi", type=float, default=300.0, help="print resolution (default 300)")


def run(args: argparse.Namespace) -> int:
    from PIL import Image

    spec = load_board(args.board)
    ext = args.out.suffix.lower()
    if ext not in (".png", ".pdf"):
        raise InputError("output must end in .png or .pdf", file=args.out)
    if not (50 <= args.dpi <= 2400):
        raise InputError(f"--dpi must be in [50, 2400], got {args.dpi}", field="dpi")
    page = render_print(spec, args.dpi)
    im = Image.fromarray(page, mode="L")
    with atomic_open(args.out, "wb") as f:
        if ext == ".png":
            im.save(f, format="PNG", dpi=(args.dpi, args.dpi))
        else:
            im.save(f, format="PDF", resolution=args.dpi)
    h, w = page.shape
    print(f"wrote {args.out}: {w}x{h} px = {w / args.dpi * MM_PER_INCH:.1f} x {h / args.dpi * MM_PER_INCH:.1f} mm "
          f"at {args.dpi:g} dpi")
    return 0
