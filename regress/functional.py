"""Pure functions of the regression stage: crop affines, NOCS <-> mm mapping, the training loss.

Crop convention (OpenCV pixel centres at integer coordinates): a square crop of side ``S`` full-image
px whose top-left *pixel corner* is at continuous image coordinates ``(x0 - 0.5, y0 - 0.5)`` is resampled
to ``N x N`` px. With ``k = N / S`` the full-image point ``u`` lands at crop coordinate
``i = k (u - x0 + 0.5) - 0.5``; :func:`crop_affine` returns that as a 2x3 matrix ``crop_from_image``
(what ``cv2.warpAffine`` takes), and :func:`crop_K` the intrinsics of the crop, so that projecting with
``crop_K`` equals projecting with ``K`` and applying the affine. Network outputs at a lower resolution
``n`` use the same box with ``k = n / S``.

Loss (the paper's "Pose Estimation" section):
``L = w1 L_M + w2 (l1 L_mse + l2 L_grad + l3 L_normal)``, with
``L_M`` the MSE between the predicted mask probability and the mask, ``L_mse = ||M (O - O_hat)||^2``,
``L_grad = ||M (dx O_hat - dx O)||^2 + ||M (dy O_hat - dy O)||^2`` by forward finite differences, and
``L_normal = ||M (1 - cos(n(O_hat), n(O)))||^2`` with ``n(o) = [dx o, dy o, -1]`` per NOCS channel.
Each masked sum is divided by the number of masked pixels (a mean over the object), so that the
weights do not depend on the crop size. A finite difference is masked where *both* of its pixels are
on the object (a difference across the silhouette is not a surface gradient). Coordinates are NOCS
in [0, 1]; for the gradient and normal terms the differences are multiplied by ``grad_scale`` (default:
the output size, i.e. NOCS units per crop width) so that the normals are not all ``[0, 0, -1]``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nerfpose.errors import InputError

# --------------------------------------------------------------------------------------------------
# Crops


def square_box(box_xywh, pad: float = 1.2, min_side: float = 8.0) -> tuple[float, float, float]:
    """Square crop around a 2D box: (cx, cy, side) in full-image px.

    Args:
        box_xywh: (4,) ``[x, y, w, h]`` px (BOP's calc_2d_bbox: ``w = x_max - x_min``, pixels x .. x + w
            are inside, the centre is x + w / 2).
        pad: side = pad x max(w, h).
    """
    x, y, w, h = (float(v) for v in box_xywh)
    cx, cy = x + w / 2.0, y + h / 2.0
    return cx, cy, max(pad * max(w, h), min_side)


def crop_affine(cx: float, cy: float, side: float, size: int) -> np.ndarray:
    """``crop_from_image`` (2, 3): full-image px -> crop px for a square of ``side`` px centred at (cx, cy).

    The crop's ``size x size`` pixel centres cover the square exactly (see the module docstring).
    """
    k = size / side
    x0 = cx - (side - 1) / 2.0
    y0 = cy - (side - 1) / 2.0
    return np.array([[k, 0.0, k * (0.5 - x0) - 0.5], [0.0, k, k * (0.5 - y0) - 0.5]])


def crop_K(K: np.ndarray, crop_from_image: np.ndarray) -> np.ndarray:
    """Intrinsics (3, 3) of a crop: ``A3 @ K`` with ``A3`` the affine as a 3x3 matrix."""
    A = np.vstack([np.asarray(crop_from_image, float), [0.0, 0.0, 1.0]])
    return A @ np.asarray(K, float)


def invert_affine(A: np.ndarray) -> np.ndarray:
    """Inverse (2, 3) of a 2x3 affine."""
    A3 = np.vstack([np.asarray(A, float), [0.0, 0.0, 1.0]])
    return np.linalg.inv(A3)[:2]


def apply_affine(A: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Apply a (2, 3) affine to (N, 2) points."""
    uv = np.asarray(uv, float)
    return uv @ np.asarray(A, float)[:, :2].T + np.asarray(A, float)[:, 2]


# --------------------------------------------------------------------------------------------------
# NOCS mapping


@dataclass(frozen=True)
class NocsMapping:
    """Affine map between NOCS values in [0, 1]^3 and object coordinates in mm.

    ``xyz_mm = offset_mm + nocs * scale_mm`` (per axis). The uint16 PNG stores ``round(nocs * 65535)``.
    """

    offset_mm: tuple[float, float, float]
    scale_mm: tuple[float, float, float]

    def to_mm(self, nocs: np.ndarray) -> np.ndarray:
        """(..., 3) NOCS in [0, 1] -> (..., 3) mm."""
        return np.asarray(self.offset_mm) + np.asarray(nocs, np.float64) * np.asarray(self.scale_mm)

    def to_nocs(self, xyz_mm: np.ndarray) -> np.ndarray:
        """(..., 3) mm -> (..., 3) NOCS."""
        return (np.asarray(xyz_mm, np.float64) - np.asarray(self.offset_mm)) / np.asarray(self.scale_mm)

    def to_json(self) -> dict:
        return {"offset_mm": [float(v) for v in self.offset_mm], "scale_mm": [float(v) for v in self.scale_mm]}

    @classmethod
    def from_bbox(cls, min_xyz, size_xyz, margin: float = 0.0) -> NocsMapping:
        """The usual NOCS: the model's bounding box (grown by ``margin`` of its size each side) -> [0, 1]^3."""
        mn = np.asarray(min_xyz, float)
        sz = np.asarray(size_xyz, float)
        mn = mn - margin * sz
        sz = sz * (1 + 2 * margin)
        return cls(tuple(float(v) for v in mn), tuple(float(v) for v in sz))


def parse_nocs_mapping(d, file=None) -> NocsMapping:
    """Parse a NOCS mapping from a JSON object.

    Accepted forms (the first found): ``{"offset_mm"|"min_mm": [3], "scale_mm": [3] or s}`` (the
    synth's ``synth_info.json``), ``{"min_mm"|"min_xyz": [3], "size_mm"|"size_xyz": [3] or s}``, ``{"center_mm": [3], "scale_mm": s}``
    (then offset = center - scale/2), each either at the top level or under a ``"nocs"`` or
    ``"nocs_mapping"`` key. ``xyz_mm = offset + nocs * scale``.
    """
    if not isinstance(d, dict):
        raise InputError("NOCS mapping must be a JSON object", file=file)
    for key in ("nocs_mapping", "nocs"):
        if isinstance(d.get(key), dict):
            return parse_nocs_mapping(d[key], file)

    def vec(v, name):
        a = np.asarray(v, dtype=float).reshape(-1)
        if a.size == 1:
            a = np.repeat(a, 3)
        if a.size != 3 or not np.all(np.isfinite(a)):
            raise InputError(f"expected 3 finite numbers, got {v!r}", file=file, field=name)
        return a

    for off_k, sc_k in (("offset_mm", "scale_mm"), ("min_mm", "scale_mm"), ("min_mm", "size_mm"),
                        ("min_xyz", "size_xyz"), ("offset", "scale")):
        if off_k in d and sc_k in d:
            off, sc = vec(d[off_k], off_k), vec(d[sc_k], sc_k)
            break
    else:
        if "center_mm" in d and "scale_mm" in d:
            sc = vec(d["scale_mm"], "scale_mm")
            off = vec(d["center_mm"], "center_mm") - sc / 2
        else:
            raise InputError("no NOCS mapping found (expected offset_mm + scale_mm)", file=file, field="nocs")
    if np.any(sc <= 0):
        raise InputError(f"NOCS scale must be positive, got {sc.tolist()}", file=file, field="scale_mm")
    return NocsMapping(tuple(float(v) for v in off), tuple(float(v) for v in sc))


def load_nocs_mapping(path) -> NocsMapping:
    """Read a NOCS mapping JSON file (see :func:`parse_nocs_mapping`)."""
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("NOCS mapping file not found", file=path) from None
    except json.JSONDecodeError as e:
        raise InputError(f"invalid JSON: {e.msg}", file=path, line=e.lineno) from None
    return parse_nocs_mapping(d, file=path)


def decode_nocs_png(im: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """uint16 / uint8 (H, W, 3) NOCS image (RGB = xyz) -> ((H, W, 3) float32 in [0, 1], (H, W) bool valid).

    A pixel is invalid where all three channels are 0 (background).
    """
    im = np.asarray(im)
    if im.ndim != 3 or im.shape[2] < 3:
        raise ValueError(f"NOCS image must be (H, W, 3), got {im.shape}")
    im = im[..., :3]
    mx = 65535.0 if im.dtype == np.uint16 else 255.0
    valid = np.any(im > 0, axis=-1)
    return (im.astype(np.float32) / mx), valid


def encode_nocs_png(nocs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W, 3) NOCS in [0, 1] + (H, W) valid -> uint16 (H, W, 3) image (0 outside ``valid``)."""
    v = np.clip(np.round(np.asarray(nocs, np.float64) * 65535), 1, 65535).astype(np.uint16)
    return np.where(np.asarray(valid)[..., None], v, 0).astype(np.uint16)


# --------------------------------------------------------------------------------------------------
# Loss (torch)


@dataclass(frozen=True)
class LossWeights:
    """Weights of ``L = w1 L_M + w2 (l1 L_mse + l2 L_grad + l3 L_normal)``."""

    w1: float = 1.0
    w2: float = 1.0
    l1: float = 1.0
    l2: float = 0.1
    l3: float = 0.5


def _masked_sums(x, m, per_sample: bool):
    """``(x * m)`` summed and ``m`` counted over everything, or per sample ((B,) each)."""
    if per_sample:
        return (x * m).flatten(1).sum(1), m.flatten(1).sum(1)
    return (x * m).sum(), m.sum()


def _nocs_terms(nocs_pred, nocs_gt, m, gs: float, nocs_norm: str, per_sample: bool = False):
    """The NOCS loss terms (mse, grad, normal) of :func:`regression_loss`: scalars (masked means over the
    batch), or with ``per_sample`` (B,) masked means per sample and (B,) pixel counts of each term's mask
    (for a pixel-weighted mean over samples, which equals the batch's masked mean)."""
    import torch

    if nocs_norm == "l2":
        e = ((nocs_pred - nocs_gt) ** 2).sum(1, keepdim=True)
    elif nocs_norm == "l1":
        e = (nocs_pred - nocs_gt).abs().sum(1, keepdim=True)
    else:
        raise ValueError(f"nocs_norm must be 'l2' or 'l1', got {nocs_norm!r}")

    def dx(o):
        return (o[..., :, 1:] - o[..., :, :-1]) * gs

    def dy(o):
        return (o[..., 1:, :] - o[..., :-1, :]) * gs

    mx = m[..., :, 1:] * m[..., :, :-1]
    my = m[..., 1:, :] * m[..., :-1, :]
    gxp, gxt = dx(nocs_pred), dx(nocs_gt)
    gyp, gyt = dy(nocs_pred), dy(nocs_gt)
    # Normals on the common (H-1, W-1) grid, per NOCS channel: n = [dx o, dy o, -1].
    mn = mx[..., :-1, :] * my[..., :, :-1]

    def normal(gx, gy):
        gx, gy = gx[..., :-1, :], gy[..., :, :-1]
        return torch.stack([gx, gy, -torch.ones_like(gx)], dim=2)  # (B, 3ch, 3, H-1, W-1)

    cos = torch.nn.functional.cosine_similarity(normal(gxp, gyp), normal(gxt, gyt), dim=2, eps=1e-8)
    parts = [(e, m), (((gxp - gxt) ** 2).sum(1, keepdim=True), mx), (((gyp - gyt) ** 2).sum(1, keepdim=True), my),
             (((1 - cos) ** 2).mean(1, keepdim=True), mn)]
    sums = [_masked_sums(x, mm, per_sample) for x, mm in parts]
    means = [s / (n + 1.0) for s, n in sums]
    l_mse, l_grad, l_normal = means[0], means[1] + means[2], means[3]
    if not per_sample:
        return l_mse, l_grad, l_normal
    return (l_mse, l_grad, l_normal), sums[0][1]


def regression_loss(mask_logit, nocs_pred, mask_gt, nocs_gt, weights: LossWeights = LossWeights(),
                    grad_scale: float | None = None, nocs_valid=None, nocs_norm: str = "l2",
                    nocs_alt=None, alt_weight: float = 0.2) -> dict:
    """The paper's loss (``nocs_norm="l2"``, the default).

    Args:
        mask_logit: (B, 1, H, W) predicted mask logits (the mask probability is ``sigmoid``).
        nocs_pred: (B, 3, H, W) predicted NOCS in [0, 1].
        mask_gt: (B, 1, H, W) float {0, 1} visible mask.
        nocs_gt: (B, 3, H, W) target NOCS in [0, 1].
        weights: :class:`LossWeights`.
        grad_scale: factor on finite differences (default ``W``).
        nocs_valid: optional (B, 1, H, W) mask of valid NOCS targets (default ``mask_gt``).
        nocs_norm: ``"l2"`` (the paper: squared error summed over the 3 channels) or ``"l1"`` (absolute
            error summed over the channels, an option; the grad and normal terms are unchanged).
        nocs_alt: optional (K, B, 3, H, W) other targets of the same pixels: the target under the
            object's near symmetries (:mod:`nerfpose.regress.symmetry`). Each sample's NOCS term is then
            ``(min over {target, alternatives} + alt_weight * target's) / (1 + alt_weight)``: the
            network may commit to either of two targets its input cannot yet tell apart (a plain
            regression predicts their middle, a squashed object), while ``alt_weight`` keeps pulling
            it to the true one. Samples are weighted by their valid pixels (as the batch mean is).
    Returns:
        dict of scalar tensors: ``loss, mask, mse, grad, normal``; with ``nocs_alt`` also ``alt``,
        the fraction of samples whose best target was an alternative.
    """
    import torch

    mask_logit = mask_logit.float()
    nocs_pred = nocs_pred.float()
    m = (mask_gt if nocs_valid is None else nocs_valid).float()
    gs = float(nocs_pred.shape[-1] if grad_scale is None else grad_scale)
    l_mask = torch.mean((torch.sigmoid(mask_logit) - mask_gt.float()) ** 2)
    out = {}
    if nocs_alt is None or len(nocs_alt) == 0:
        l_mse, l_grad, l_normal = _nocs_terms(nocs_pred, nocs_gt, m, gs, nocs_norm)
    else:
        terms, n_px = [], None
        for tgt in [nocs_gt, *nocs_alt]:
            t, n_px = _nocs_terms(nocs_pred, tgt.float(), m, gs, nocs_norm, per_sample=True)
            terms.append(torch.stack(t))  # (3, B)
        T = torch.stack(terms)  # (1 + K, 3, B)
        lw = torch.tensor([weights.l1, weights.l2, weights.l3], device=T.device, dtype=T.dtype)
        best = (T * lw.view(1, 3, 1)).sum(1).argmin(0)  # (B,)
        sel = T.gather(0, best.view(1, 1, -1).expand(1, 3, -1))[0]  # (3, B)
        comb = (sel + alt_weight * T[0]) / (1.0 + alt_weight)
        w = n_px / (n_px.sum() + 1.0)
        l_mse, l_grad, l_normal = ((comb * w.view(1, -1)).sum(1))
        out["alt"] = (best > 0).float().mean()
    l_nocs = weights.l1 * l_mse + weights.l2 * l_grad + weights.l3 * l_normal
    loss = weights.w1 * l_mask + weights.w2 * l_nocs
    return {"loss": loss, "mask": l_mask, "mse": l_mse, "grad": l_grad, "normal": l_normal, **out}
