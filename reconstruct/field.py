"""The object field: a dense density grid and a plain RGB grid in a tight box, plus an occupancy grid.

Frames: the grid lives in the NeRF frame (``nerf``), metric (mm), in the axis-aligned box
``[lo, hi]``; voxel centres at ``lo + i * voxel`` (cubic voxels). One tensor of 4 channels holds the
density logit (channel 0) and the colour logits (channels 1-3); it is read by trilinear
interpolation (``align_corners=True`` in ``grid_sample`` terms). Density ``sigma = softplus(raw) /
sigma_ref_mm`` in 1/mm, colour ``sigmoid(logits)`` in [0, 1]. Optionally (``colour_upsample`` k > 1)
the colour lives in its own grid over the same box with voxels k times smaller (a texture is finer
than the geometry needs); its gradient is kept sparse (only the rows a batch touched, see
:meth:`GridField.take_grads`), so its size does not slow a step down.

Also here: the visual hull of the masks (initialisation and box), computed in the world frame.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch
import torch.nn.functional as F


def grid_shape(lo: np.ndarray, hi: np.ndarray, n_max: int) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int]]:
    """Cubic voxels for the box ``[lo, hi]`` with ``n_max`` voxels along its longest side.

    Returns:
        (lo, hi', (nz, ny, nx)) with ``hi'`` grown so that every side is a whole number of voxels.
    """
    lo = np.asarray(lo, np.float64)
    ext = np.asarray(hi, np.float64) - lo
    vox = ext.max() / (n_max - 1)
    n = np.maximum(np.ceil(ext / vox - 1e-6).astype(int) + 1, 2)
    hi = lo + (n - 1) * vox
    return lo, hi, (int(n[2]), int(n[1]), int(n[0]))


def softplus_inv(y: torch.Tensor) -> torch.Tensor:
    """The raw value whose softplus is ``y`` (> 0), elementwise."""
    return torch.where(y > 20, y, torch.log(torch.expm1(y.clamp_min(1e-30))))


def box_morph(m: torch.Tensor, r: int, dilate: bool = True) -> torch.Tensor:
    """Dilation (or erosion) of a bool grid ``m`` (nz, ny, nx) by a cube of ``2 r + 1`` voxels, as three
    passes of shifted ORs (ANDs) along the axes: the same as ``max_pool3d(m, 2 r + 1, 1, r)`` (voxels
    beyond the grid count as unset for a dilation and as set for an erosion, as max-pooling's padding
    does), at a small fraction of max-pooling's time: it runs on every coarse-to-fine step's grids."""
    for dim in range(m.dim()):
        out = m.clone()
        n = m.shape[dim]
        for s in range(1, min(r, n - 1) + 1):
            hi, lo = out.narrow(dim, s, n - s), out.narrow(dim, 0, n - s)
            if dilate:
                hi |= m.narrow(dim, 0, n - s)
                lo |= m.narrow(dim, s, n - s)
            else:
                hi &= m.narrow(dim, 0, n - s)
                lo &= m.narrow(dim, s, n - s)
        m = out
    return m


class RowGrads:
    """Gradient rows of a (V, C) grid accumulated by :class:`_SinkGather`: a persistent (V, C) buffer
    and a touched-row mask, emptied by :meth:`take` at a cost that grows with the rows touched, not V
    (no dense gradient is allocated, zeroed or scanned per step)."""

    def __init__(self, n: int, c: int, dtype: torch.dtype, device) -> None:
        self.buf = torch.zeros(n, c, dtype=dtype, device=device)
        self.touched = torch.zeros(n, dtype=torch.bool, device=device)

    def add(self, idx: torch.Tensor, g: torch.Tensor) -> None:
        """Accumulate gradients ``g`` (N, C) of rows ``idx`` (N,) (repeats allowed)."""
        self.buf.index_add_(0, idx, g)
        self.touched[idx] = True

    def take(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """(rows (U,) ascending, summed gradients (U, C)) since the last call, or None; resets them."""
        rows = torch.nonzero(self.touched)[:, 0]
        if len(rows) == 0:
            return None
        g = self.buf.index_select(0, rows)
        self.buf.index_fill_(0, rows, 0.0)
        self.touched[rows] = False
        return rows, g


class _SinkGather(torch.autograd.Function):
    """``values[idx]`` whose backward adds into a :class:`RowGrads` instead of ``values.grad``."""

    @staticmethod
    def forward(ctx, values: torch.Tensor, idx: torch.Tensor, sink: RowGrads) -> torch.Tensor:
        ctx.save_for_backward(idx)
        ctx.sink = sink
        return values.index_select(0, idx.reshape(-1)).view(idx.shape + values.shape[1:])

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (idx,) = ctx.saved_tensors
        ctx.sink.add(idx.reshape(-1), grad.reshape((-1,) + grad.shape[idx.dim():]))
        return None, None, None


class LazyAdam:
    """Adam over the rows of a (V, C) parameter that received a gradient this step (others untouched).

    Same update as ``torch.optim.Adam`` on those rows (global step count for the bias correction);
    its cost grows with the rows touched, not with V.
    """

    def __init__(self, param: torch.Tensor, lr: float, betas=(0.9, 0.99), eps: float = 1e-15) -> None:
        self.param = param
        self.lr = lr
        self.betas = betas
        self.eps = eps
        self.m = torch.zeros_like(param)
        self.v = torch.zeros_like(param)
        self.k = 0

    @torch.no_grad()
    def step(self, got: tuple[torch.Tensor, torch.Tensor] | None = None) -> int:
        """Update the rows of ``got`` ((rows, grads), e.g. :meth:`GridField.take_grads`), or else the
        rows of the parameter's dense ``.grad`` that are non-zero; returns the rows updated."""
        if got is None:
            g = self.param.grad
            if g is None:
                return 0
            rows = torch.nonzero(g.abs().sum(1) > 0)[:, 0]
            got = rows, g.index_select(0, rows)
        return self.step_rows(*got)

    @torch.no_grad()
    def step_rows(self, rows: torch.Tensor, gr: torch.Tensor) -> int:
        """The Adam update of the (unique) ``rows`` (U,) whose gradient is ``gr`` (U, C)."""
        self.k += 1
        b1, b2 = self.betas
        m = self.m.index_select(0, rows).mul_(b1).add_(gr, alpha=1 - b1)
        v = self.v.index_select(0, rows).mul_(b2).addcmul_(gr, gr, value=1 - b2)
        self.m.index_copy_(0, rows, m)
        self.v.index_copy_(0, rows, v)
        upd = (m / (1 - b1 ** self.k)) / ((v / (1 - b2 ** self.k)).sqrt_() + self.eps)
        self.param.index_add_(0, rows, upd, alpha=-self.lr)
        return int(len(rows))

    def zero_grad(self) -> None:
        self.param.grad = None

    def state_dict(self) -> dict:
        return {"m": self.m.clone(), "v": self.v.clone(), "k": self.k, "lr": self.lr}

    def load_state_dict(self, sd: dict) -> None:
        self.m.copy_(sd["m"])
        self.v.copy_(sd["v"])
        self.k = int(sd["k"])
        self.lr = float(sd["lr"])


class GridField(torch.nn.Module):
    """Density + RGB voxel grid in the box ``[lo, hi]`` (NeRF frame, mm).

    The values are one (V, 4) parameter over the voxels in (z, y, x) order, read by trilinear
    interpolation of gathered rows (:meth:`gather`): a batch's gradient touches only the voxels its
    samples fall in, is collected per grid by :meth:`take_grads` (never as a dense ``.grad``), and
    :class:`LazyAdam` updates only those rows.

    Args:
        lo, hi: (3,) box corners, mm (``hi`` as returned by :func:`grid_shape`).
        shape: (nz, ny, nx) voxels.
        sigma_ref_mm: density unit: ``sigma = softplus(raw) / sigma_ref_mm``.
        sdf_beta_mm: when set, channel 0 is a signed distance (mm, positive outside) and the density
            is VolSDF's ``sigma = Psi_beta(-sdf) / beta`` (``Psi_beta`` the CDF of a zero-mean Laplace
            distribution of scale ``beta``): a surface at ``sdf = 0`` whose sharpness is ``beta``, used
            by the surface stage of the fit (``ReconstructConfig.surface_at``).
    """

    def __init__(self, lo, hi, shape: tuple[int, int, int], sigma_ref_mm: float, colour_upsample: int = 1,
                 sdf_beta_mm: float | None = None) -> None:
        super().__init__()
        self.sdf_beta_mm = None if sdf_beta_mm is None else float(sdf_beta_mm)
        self.register_buffer("lo", torch.as_tensor(np.asarray(lo), dtype=torch.float32))
        self.register_buffer("hi", torch.as_tensor(np.asarray(hi), dtype=torch.float32))
        self.sigma_ref_mm = float(sigma_ref_mm)
        self._shape = tuple(int(n) for n in shape)
        self.values = torch.nn.Parameter(torch.zeros(int(np.prod(shape)), 4))
        self.register_buffer("occ", torch.ones(self._shape, dtype=torch.bool))
        self.register_buffer("normals", torch.zeros(int(np.prod(shape)), 3))
        self.colour_upsample = int(colour_upsample)
        if self.colour_upsample < 1:
            raise ValueError(f"colour_upsample must be >= 1, got {colour_upsample}")
        self.colour: torch.nn.Parameter | None = None
        if self.colour_upsample > 1:
            k = self.colour_upsample
            self._cshape = tuple((n - 1) * k + 1 for n in self._shape)
            self.colour = torch.nn.Parameter(torch.zeros(int(np.prod(self._cshape)), 3))
        self._sinks: dict[str, RowGrads] = {}
        self._update_coarse()

    #: coarse occupancy cell, in voxels
    COARSE = 4

    def _update_coarse(self) -> None:
        c = self.COARSE
        o = F.max_pool3d(self.occ.float()[None, None], c, stride=c, ceil_mode=True)[0, 0] > 0
        self.occ_coarse = box_morph(o, 1)

    def occupied_coarse(self, pts: torch.Tensor) -> torch.Tensor:
        """Bool (...,): the coarse cell (``COARSE`` voxels, dilated by one cell) of each point is occupied."""
        cz, cy, cx = self.occ_coarse.shape
        f = (pts - self.lo) * (1.0 / (self.voxel_mm * self.COARSE)) + 0.5 / self.COARSE
        inside = ((f >= 0) & (f < torch.tensor([cx, cy, cz], device=pts.device, dtype=f.dtype))).all(-1)
        ijk = torch.minimum(f.to(torch.int32).clamp_min(0),
                            torch.tensor([cx - 1, cy - 1, cz - 1], device=pts.device, dtype=torch.int32))
        flat = (ijk[..., 2] * cy + ijk[..., 1]) * cx + ijk[..., 0]
        return inside & self.occ_coarse.view(-1)[flat.long()]

    # ---- density
    @property
    def is_sdf(self) -> bool:
        """Channel 0 is a signed distance (see ``sdf_beta_mm``)."""
        return self.sdf_beta_mm is not None

    def density(self, raw: torch.Tensor) -> torch.Tensor:
        """Density (1/mm) of channel-0 values ``raw`` (...): ``softplus(raw) / sigma_ref_mm``, or VolSDF's
        Laplace-CDF density of the signed distance with ``sdf_beta_mm``."""
        if self.sdf_beta_mm is None:
            return F.softplus(raw) / self.sigma_ref_mm
        b = self.sdf_beta_mm
        x = raw / b  # > 0 outside
        return torch.where(x >= 0, 0.5 * torch.exp(-x.clamp_min(0)), 1 - 0.5 * torch.exp(x.clamp_max(0))) / b

    def sdf(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Channel 0 (the signed distance of a signed-distance field, mm) at points (P, 3), trilinear, and
        its gradient (P, 3) (the trilinear interpolant's, from the same 8 corners)."""
        vox = self.voxel_mm
        idx, t = self._cell(pts)
        if torch.is_grad_enabled() and self.values.requires_grad:
            c = self.gather(idx)[..., 0]
        else:
            c = self.values[:, 0][idx]
        c = c.view(-1, 2, 2, 2)  # [dz, dy, dx]
        tx, ty, tz = t[:, 0, None, None], t[:, 1, None], t[:, 2]
        cx = c[..., 0] + (c[..., 1] - c[..., 0]) * tx  # (P, 2, 2) [dz, dy]
        dx = c[..., 1] - c[..., 0]
        cy = cx[..., 0] + (cx[..., 1] - cx[..., 0]) * ty  # (P, 2) [dz]
        dxy = dx[..., 0] + (dx[..., 1] - dx[..., 0]) * ty
        dyz = cx[..., 1] - cx[..., 0]
        val = cy[:, 0] + (cy[:, 1] - cy[:, 0]) * tz
        grad = torch.stack([dxy[:, 0] + (dxy[:, 1] - dxy[:, 0]) * tz, dyz[:, 0] + (dyz[:, 1] - dyz[:, 0]) * tz,
                            cy[:, 1] - cy[:, 0]], -1) / vox
        return val, grad

    def section_depth(self, pts: torch.Tensor, d: torch.Tensor, step: float) -> torch.Tensor:
        """Optical depth (P,) of the ray sections of length ``step`` centred on samples ``pts`` (P, 3) along
        unit directions ``d`` (P, 3) of a signed-distance field: NeuS's unbiased discrete opacity
        ``alpha = max(0, (Phi(f_a) - Phi(f_b)) / Phi(f_a))`` with ``Phi = sigmoid(f / beta)`` and ``f_a``,
        ``f_b`` the distances at the section's ends (from the distance and its gradient at the sample),
        as ``-log(1 - alpha)``. A ray that passes the surface at distance ``f_min`` without entering gets
        opacity ``1 - Phi(f_min) / Phi(f_start)``: 0.5 where it touches it, whatever the curvature
        (VolSDF's Laplace density puts that contour 2-3 ``beta`` outside a curved surface, a grazing
        chord being long)."""
        return self.section_depth_and_gap(pts, d, step)[0]

    def section_depth_and_gap(self, pts: torch.Tensor, d: torch.Tensor, step: float) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`section_depth` (P,) and the signed distance (P,) mm of the section's nearer end to the
        surface, ``f - |h|`` (for leaving out samples far from it)."""
        b = self.sdf_beta_mm
        f, g = self.sdf(pts)
        h = 0.5 * step * (g * d).sum(-1)
        return (F.logsigmoid((f - h) / b) - F.logsigmoid((f + h) / b)).clamp_min(0), f - h.abs()

    @property
    def sdf_band_mm(self) -> float:
        """Half-width (mm) of the band around a signed-distance field's zero set that its occupancy grid
        keeps: 0.87 voxel (a sample lies within half a voxel's diagonal of its voxel's centre) plus 7.5
        ``beta`` (renders leave out the samples more than ``render.SDF_KEEP_BETA`` = 7 beta outside, and 7
        beta inside the transmittance is below 1e-3), plus a third of a voxel for the surface's motion
        between occupancy updates (``train.SURFACE_OCC_EVERY`` steps of at most ``surface_lr``)."""
        return 1.2 * self.voxel_mm + 7.5 * self.sdf_beta_mm

    @property
    def sample_step_mm(self) -> float:
        """Default distance between samples along a ray: half a voxel, for a density and for a
        signed-distance field (NeuS's section opacities integrate the surface exactly whatever the step,
        since the transmittance telescopes to ``Phi(f_end) / Phi(f_start)``; the step only sets where
        along the ray the colour is read, and a finer step costs samples without a better fit)."""
        return 0.5 * self.voxel_mm

    # ---- geometry of the grid
    @property
    def shape(self) -> tuple[int, int, int]:
        return self._shape

    @property
    def grid(self) -> torch.Tensor:
        """The values as a (1, 4, nz, ny, nx) view."""
        return self.values.T.reshape((1, 4) + self._shape)

    @property
    def voxel_mm(self) -> float:
        return float((self.hi[0] - self.lo[0]) / (self._shape[2] - 1))

    def centres(self, colour: bool = False) -> torch.Tensor:
        """Voxel centres (nz, ny, nx, 3) as (x, y, z) mm (of the colour grid with ``colour``)."""
        nz, ny, nx = self.colour_shape if colour else self._shape
        dev = self.lo.device
        axes = [torch.linspace(float(self.lo[i]), float(self.hi[i]), n, device=dev) for i, n in enumerate((nx, ny, nz))]
        z, y, x = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        return torch.stack([x, y, z], -1)

    def _normalise(self, pts: torch.Tensor) -> torch.Tensor:
        return (pts - self.lo) / (self.hi - self.lo) * 2 - 1

    @property
    def colour_shape(self) -> tuple[int, int, int]:
        """(nz, ny, nx) of the colour grid (the density grid's without ``colour_upsample``)."""
        return self._cshape if self.colour is not None else self._shape

    def _cell(self, pts: torch.Tensor, colour: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Flat indices (P, 8) of the corners of the cell of each point (P, 3) (clamped to the box), in
        (z, y, x) order with x fastest, and the point's fractional position (P, 3) (x, y, z) in the cell;
        in the density grid or (``colour``) in the colour grid."""
        nz, ny, nx = self.colour_shape if colour else self._shape
        vox = self.voxel_mm / (self.colour_upsample if colour else 1)
        n = torch.tensor([nx, ny, nz], device=pts.device, dtype=pts.dtype)
        f = ((pts - self.lo) / vox).clamp(min=0)
        f = torch.minimum(f, n - 1.0001)
        i0 = torch.floor(f)
        w1 = f - i0
        i0 = i0.long()
        base = (i0[:, 2] * ny + i0[:, 1]) * nx + i0[:, 0]
        off = torch.tensor([(dz * ny + dy) * nx + dx for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)],
                           device=pts.device)
        return base[:, None] + off, w1

    def _corners(self, pts: torch.Tensor, colour: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Flat indices (P, 8) and trilinear weights (P, 8) of points (P, 3) (clamped to the box), in the
        density grid or (``colour``) in the colour grid."""
        idx, w1 = self._cell(pts, colour)
        wx = torch.stack([1 - w1[:, 0], w1[:, 0]], -1)
        wy = torch.stack([1 - w1[:, 1], w1[:, 1]], -1)
        wz = torch.stack([1 - w1[:, 2], w1[:, 2]], -1)
        w = (wz[:, :, None, None] * wy[:, None, :, None] * wx[:, None, None, :]).reshape(-1, 8)
        return idx, w

    # ---- queries
    def query(self, pts: torch.Tensor, rgb: bool = True) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Density (P,) 1/mm and colour (P, 3) at points (P, 3) mm (NeRF frame); zero outside the box.
        A signed-distance field with a separate colour grid returns no density (None): its renders read
        the distance through :meth:`section_depth`."""
        if rgb and self.is_sdf and self.colour is not None:
            cidx, cw = self._corners(pts, colour=True)
            return None, torch.sigmoid((self.gather(cidx, colour=True) * cw[..., None]).sum(1))
        idx, w = self._corners(pts)
        if rgb and self.colour is None:
            v = (self.gather(idx) * w[..., None]).sum(1)
        elif torch.is_grad_enabled() and self.values.requires_grad:
            v = (self.gather(idx)[..., 0] * w).sum(1)[:, None]
        else:  # density only, no gradient: gather one channel
            v = (self.values[:, 0][idx] * w).sum(1)[:, None]
        sigma = self.density(v[:, 0])
        inside = (pts >= self.lo).all(-1) & (pts <= self.hi).all(-1)
        sigma = torch.where(inside, sigma, torch.zeros_like(sigma))
        if not rgb:
            return sigma, None
        if self.colour is None:
            return sigma, torch.sigmoid(v[:, 1:4])
        cidx, cw = self._corners(pts, colour=True)
        return sigma, torch.sigmoid((self.gather(cidx, colour=True) * cw[..., None]).sum(1))

    def gather(self, idx: torch.Tensor, colour: bool = False) -> torch.Tensor:
        """Rows ``idx`` (...) of the values (..., 4) or of the separate colour grid (..., 3). With
        gradients on, their gradient goes to a per-grid :class:`RowGrads` (see :meth:`take_grads`)."""
        param = self.colour if colour else self.values
        if not (torch.is_grad_enabled() and param.requires_grad):
            return param.index_select(0, idx.reshape(-1)).view(idx.shape + param.shape[1:])
        key = "colour" if colour else "values"
        sink = self._sinks.get(key)
        if sink is None or sink.buf.shape != param.shape:
            sink = self._sinks[key] = RowGrads(param.shape[0], param.shape[1], param.dtype, param.device)
        return _SinkGather.apply(param, idx, sink)

    def take_grads(self, colour: bool = False) -> tuple[torch.Tensor, torch.Tensor] | None:
        """(rows (U,), summed gradients (U, C)) of the values (or colour grid) read through
        :meth:`gather` since the last call, after ``backward``; None when none. Resets them."""
        sink = self._sinks.get("colour" if colour else "values")
        return None if sink is None else sink.take()

    def clear_grads(self) -> None:
        for sink in self._sinks.values():
            sink.take()

    def query_normals(self, pts: torch.Tensor) -> torch.Tensor:
        """Unit outward normals (P, 3) at points (P, 3) mm, trilinear from :attr:`normals` (no gradient;
        zero where the density has no gradient)."""
        with torch.no_grad():
            idx, w = self._corners(pts)
            n = (self.normals[idx] * w[..., None]).sum(1)
            return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-6)

    @torch.no_grad()
    def update_normals(self, blur_vox: float = 1.0) -> None:
        """Recompute :attr:`normals` (V, 3): minus the gradient of the per-voxel alpha, Gaussian-blurred
        by ``blur_vox`` voxels, normalised (zero where the gradient vanishes)."""
        a = (1 - torch.exp(-self.sigma_grid() * self.voxel_mm))[None, None]
        r = max(1, int(math.ceil(2 * blur_vox)))
        x = torch.arange(-r, r + 1, dtype=a.dtype, device=a.device)
        k = torch.exp(-0.5 * (x / blur_vox) ** 2)
        k = k / k.sum()
        for dim in range(3):
            shape = [1, 1, 1, 1, 1]
            shape[2 + dim] = len(k)
            pad = [0, 0, 0, 0, 0, 0]
            pad[2 * (2 - dim)] = pad[2 * (2 - dim) + 1] = r
            a = F.conv3d(F.pad(a, pad, mode="replicate"), k.view(shape))
        a = a[0, 0]
        g = torch.stack([torch.gradient(a, dim=d)[0] for d in (2, 1, 0)], -1)  # d/dx, d/dy, d/dz
        n = -g / g.norm(dim=-1, keepdim=True).clamp_min(1e-4)
        n = torch.where(g.norm(dim=-1, keepdim=True) > 1e-4, n, torch.zeros_like(n))
        self.normals = n.reshape(-1, 3).contiguous()

    def occupied(self, pts: torch.Tensor) -> torch.Tensor:
        """Bool (...,): the nearest voxel of each point (..., 3) is in the occupancy grid (False outside)."""
        nz, ny, nx = self._shape
        f = (pts - self.lo) * (1.0 / self.voxel_mm) + 0.5
        inside = ((f >= 0) & (f < torch.tensor([nx, ny, nz], device=pts.device, dtype=f.dtype))).all(-1)
        ijk = f.to(torch.int32)
        ijk = torch.minimum(ijk.clamp_min(0), torch.tensor([nx - 1, ny - 1, nz - 1], device=pts.device,
                                                           dtype=torch.int32))
        flat = (ijk[..., 2] * ny + ijk[..., 1]) * nx + ijk[..., 0]
        return inside & self.occ.view(-1)[flat.long()]

    @torch.no_grad()
    def sigma_grid(self) -> torch.Tensor:
        """Density (nz, ny, nx) 1/mm at the voxel centres."""
        return self.density(self.values[:, 0]).view(self._shape)

    @torch.no_grad()
    def update_occupancy(self, alpha_thr: float = 1e-3, dilate: int = 1, interior: int = 2) -> float:
        """Occupancy = voxels whose alpha over one voxel exceeds ``alpha_thr``, dilated by ``dilate``,
        minus the deep interior (voxels ``interior`` voxels inside a region of optical depth > 5 per
        voxel, which no ray reaches with transmittance above 1e-4); returns the fill ratio.

        A signed-distance field: the voxels within ``sdf_band_mm`` of its zero set (the others hold
        no opacity a sample could see: see :attr:`sdf_band_mm`)."""
        if self.is_sdf:
            f = self.values[:, 0].view(self._shape)
            self.occ = f.abs() < self.sdf_band_mm
            self._update_coarse()
            return float(self.occ.float().mean())
        sd = self.sigma_grid() * self.voxel_mm
        occ = sd > -math.log1p(-alpha_thr)
        if dilate:
            occ = box_morph(occ, dilate)
        if interior:
            occ &= ~box_morph(sd > 5.0, interior, dilate=False)
        self.occ = occ
        self._update_coarse()
        return float(self.occ.float().mean())

    @torch.no_grad()
    def resampled(self, lo, hi, shape: tuple[int, int, int], colour_upsample: int | None = None) -> GridField:
        """A new field over the box ``[lo, hi]`` with ``shape`` voxels, trilinear from this one (with
        ``colour_upsample``, default this field's, for its colour grid)."""
        k = self.colour_upsample if colour_upsample is None else colour_upsample
        new = GridField(lo, hi, shape, self.sigma_ref_mm, k, self.sdf_beta_mm).to(self.lo.device)
        pts = new.centres().view(-1, 3)
        g = self._normalise(pts).view(1, 1, 1, -1, 3)
        v = F.grid_sample(self.grid, g, mode="bilinear", padding_mode="border", align_corners=True)
        v = v.view(4, -1).T.clone()
        inside = ((pts >= self.lo) & (pts <= self.hi)).all(-1)
        empty = 4 * self.voxel_mm if self.is_sdf else -10.0  # outside the old box: empty space
        v[:, 0] = torch.where(inside, v[:, 0], torch.full_like(v[:, 0], empty))
        new.values.data.copy_(v)
        if new.colour is not None:
            cpts = new.centres(colour=True).view(-1, 3)
            cg = self._normalise(cpts).view(1, 1, 1, -1, 3)
            src = self.grid[:, 1:] if self.colour is None else self.colour.T.reshape((1, 3) + self._cshape)
            c = F.grid_sample(src, cg, mode="bilinear", padding_mode="border", align_corners=True)
            new.colour.data.copy_(c.view(3, -1).T)
        new.update_occupancy()
        return new

    @torch.no_grad()
    def occupied_box(self, alpha_thr: float = 0.01) -> tuple[np.ndarray, np.ndarray] | None:
        """Box (lo, hi) mm of the voxels with alpha > ``alpha_thr``, or None when there are none."""
        a = 1 - torch.exp(-self.sigma_grid() * self.voxel_mm)
        idx = torch.nonzero(a > alpha_thr)
        if len(idx) == 0:
            return None
        zyx_lo, zyx_hi = idx.min(0).values.cpu().numpy(), idx.max(0).values.cpu().numpy()
        lo = self.lo.cpu().numpy().astype(np.float64)
        v = self.voxel_mm
        return lo + zyx_lo[::-1] * v, lo + zyx_hi[::-1] * v


# --------------------------------------------------------------------------------------------------
# Visual hull


def field_from_weights(weights: dict, device: str | torch.device = "cpu") -> GridField:
    """The field saved by ``nerfpose reconstruct`` (``OUT/nerf/obj_XXXXXX.pt``, read with
    ``torch.load(..., weights_only=True)``), with its occupancy and normals recomputed."""
    f = GridField(weights["lo"].cpu().numpy(), weights["hi"].cpu().numpy(), tuple(int(n) for n in weights["shape"]),
                  float(weights["sigma_ref_mm"]), colour_upsample=int(weights.get("colour_upsample", 1)),
                  sdf_beta_mm=weights.get("sdf_beta_mm"))
    with torch.no_grad():
        f.values.copy_(weights["values"])
        if f.colour is not None:
            f.colour.copy_(weights["colour"])
    f = f.to(device)
    f.update_occupancy()
    f.update_normals()
    return f


def visual_hull(masks: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                n_max: int = 64, tolerance: int = 0, dilate_px: int = 1,
                min_seen: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxels of the box ``[lo, hi]`` (world, mm) that project inside the masks.

    A voxel is carved when it projects outside a view's (dilated) mask in more than ``tolerance`` views.
    A view whose mask does not touch the image border sees the whole object, so a voxel that projects
    outside that image (or lies behind its camera) is outside its mask too; a view whose mask touches
    the border does not vote on voxels outside its image. A voxel seen by fewer than ``min_seen`` of the
    views is carved as well. (Without the whole-object rule, objects that fill the frame, such as the
    NeRF-synthetic scenes, keep large uncarved wedges outside most frustums.)

    Args:
        masks: (N, H, W) bool. K: (N, 3, 3). cam_from_world: (N, 4, 4) mm.
    Returns:
        (inside (nz, ny, nx) bool, lo (3,), hi (3,)) of the voxel centres used.
    """
    lo, hi, (nz, ny, nx) = grid_shape(lo, hi, n_max)
    xs, ys, zs = (np.linspace(lo[i], hi[i], n) for i, n in enumerate((nx, ny, nz)))
    Z, Y, X = np.meshgrid(zs, ys, xs, indexing="ij")
    pts = np.stack([X, Y, Z], -1).reshape(-1, 3)
    carve = np.zeros(len(pts), np.int32)
    seen = np.zeros(len(pts), np.int32)
    N, H, W = masks.shape
    kernel = np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8)
    for i in range(N):
        m = cv2.dilate(masks[i].astype(np.uint8), kernel) > 0 if dilate_px else masks[i]
        mi = masks[i]
        whole = bool(mi.any()) and not (mi[0].any() or mi[-1].any() or mi[:, 0].any() or mi[:, -1].any())
        p = pts @ cam_from_world[i, :3, :3].T + cam_from_world[i, :3, 3]
        uvw = p @ K[i].T
        z = uvw[:, 2]
        ok = z > 1e-6
        u = np.full(len(p), -1, np.int64)
        v = np.full(len(p), -1, np.int64)
        u[ok] = np.round(uvw[ok, 0] / z[ok]).astype(np.int64)
        v[ok] = np.round(uvw[ok, 1] / z[ok]).astype(np.int64)
        inimg = ok & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        out = np.zeros(len(p), bool)
        out[inimg] = ~m[v[inimg], u[inimg]]
        if whole:
            out[~inimg] = True
            seen += 1
        else:
            seen += inimg
        carve += out
    keep = (carve <= tolerance) & (seen >= min_seen * N)
    return keep.reshape(nz, ny, nx), lo, hi


def triangulate_centres(K: np.ndarray, cam_from_world: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Least-squares point (3,) world mm closest to the rays through pixels ``uv`` (N, 2) of N views."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for i in range(len(uv)):
        R, t = cam_from_world[i, :3, :3], cam_from_world[i, :3, 3]
        c = -R.T @ t
        d = R.T @ np.linalg.solve(K[i], np.array([uv[i, 0], uv[i, 1], 1.0]))
        d /= np.linalg.norm(d)
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c
    return np.linalg.solve(A, b)


def size_estimate(masks: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, centre_w: np.ndarray) -> float:
    """Rough object radius (mm): the median over views of half the mask's box diagonal at the centre's depth."""
    r = []
    for i in range(len(masks)):
        ys, xs = np.nonzero(masks[i])
        if len(xs) == 0:
            continue
        z = (cam_from_world[i, :3, :3] @ centre_w + cam_from_world[i, :3, 3])[2]
        diag = math.hypot(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1)
        r.append(0.5 * diag * z / K[i, 0, 0])
    return float(np.median(r))
