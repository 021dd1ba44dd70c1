"""Per-frame appearance: linear albedo x first-order (Lambertian) shading x exposure gain (torch).

A capture's frames see the object under a light that moves, with per-frame exposure and white
balance. The colour grid therefore holds the *albedo* ``rho`` (linear light, in [0, 1]); each frame
``i`` has a handful of numbers that explain its lighting:

    c_lin(x) = rho(x) * (a_i + relu(b_i . n(x)))        per sample, composited along the ray: C_lin
    pixel    = srgb(g_i * C_lin)                         (g_i > 0 per channel; srgb: gamma 2.2)

with ``a_i`` (1) the ambient level, ``b_i`` (3) the light direction times its intensity in the NeRF
frame, ``g_i`` (3) = ``exp(log_gain_i)`` the exposure / white-balance gain, and ``n`` the outward unit
normal of the density (:meth:`GridField.update_normals`, no gradient into the geometry). This is the
clamped first-order spherical-harmonic (directional + ambient) Lambertian model, exact for one
distant light without shadows. Appearance parameters are regularised towards their mean over frames
(``reg``) and learnt with a small step size, so they cannot take over what the geometry must explain.

Held-out views have no parameters of their own: use :meth:`Appearance.mean` (or the parameters of
neighbouring frames), or fit the seven numbers of that view with the field frozen
(:func:`fit_shading`, as NeRF-W does at test time).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

#: Display gamma of the images: pixel = linear ** (1 / GAMMA) (the synth renderer's curve, and close to
#: sRGB and to most camera tone curves in the mid-tones).
GAMMA = 2.2


def srgb_from_linear(x: torch.Tensor) -> torch.Tensor:
    """Pixel values of linear values (...) >= 0: ``x ** (1 / GAMMA)`` (no upper clip; the slope is
    capped below 1e-4 so that the gradient stays finite)."""
    x = x.clamp_min(0)
    lin = x.clamp_min(1e-4) ** (1 / GAMMA)
    return torch.where(x < 1e-4, x * (1e-4 ** (1 / GAMMA - 1)), lin)


def linear_from_srgb(c: np.ndarray) -> np.ndarray:
    """Inverse of :func:`srgb_from_linear` (numpy), values in [0, 1]."""
    return np.asarray(c, np.float64) ** GAMMA


@dataclass
class Shading:
    """The appearance parameters of R rays (or one set, leading dimension 1, for every ray).

    Attributes:
        ambient: (R, 1). light: (R, 3) NeRF frame. log_gain: (R, 3).
    """

    ambient: torch.Tensor
    light: torch.Tensor
    log_gain: torch.Tensor

    def per_ray(self, n: int) -> Shading:
        """Broadcast a single set to ``n`` rays (a no-op when it already has ``n`` rows)."""
        if self.ambient.shape[0] == n:
            return self
        return Shading(self.ambient.expand(n, -1), self.light.expand(n, -1), self.log_gain.expand(n, -1))

    def detach(self) -> Shading:
        return Shading(self.ambient.detach(), self.light.detach(), self.log_gain.detach())

    def to_dict(self) -> dict:
        """Plain lists (one set: the first row), for reports."""
        return {"ambient": float(self.ambient[0, 0]), "light_nerf": [float(v) for v in self.light[0]],
                "gain": [float(v) for v in torch.exp(self.log_gain[0])]}


def shade_samples(albedo: torch.Tensor, normal: torch.Tensor, sh: Shading, ray: torch.Tensor) -> torch.Tensor:
    """Linear colour (S, 3) of samples: albedo (S, 3), unit normals (S, 3), sample -> ray ids (S,)."""
    amb = sh.ambient[ray]
    lam = torch.relu((sh.light[ray] * normal).sum(-1, keepdim=True))
    return albedo * (amb + lam)


def finish(c_lin: torch.Tensor, sh: Shading, over: torch.Tensor | None = None) -> torch.Tensor:
    """Pixel colours (R, 3) in [0, 1]-ish sRGB from composited linear colours (R, 3) of R rays; ``over``
    (R, 3): linear light added after the exposure gain (what the object is composited over, already
    weighted by ``1 - opacity``)."""
    c = torch.exp(sh.log_gain) * c_lin
    return srgb_from_linear(c if over is None else c + over)


class Appearance(torch.nn.Module):
    """Learnable per-frame shading parameters of ``n_frames`` training views.

    Args:
        n_frames: training views (indices of the scene's arrays).
        up: (3,) the up direction in the NeRF frame (initial light direction: from above).
        ambient0, light0: initial ambient level and light intensity.
    """

    def __init__(self, n_frames: int, up, ambient0: float = 0.35, light0: float = 0.7) -> None:
        super().__init__()
        up = torch.as_tensor(np.asarray(up, np.float64), dtype=torch.float32)
        up = up / up.norm()
        self.ambient = torch.nn.Parameter(torch.full((n_frames, 1), float(ambient0)))
        self.light = torch.nn.Parameter((light0 * up).repeat(n_frames, 1))
        self.log_gain = torch.nn.Parameter(torch.zeros(n_frames, 3))

    def frames(self, idx: torch.Tensor) -> Shading:
        """Parameters of the views ``idx`` (R,) (differentiable)."""
        return Shading(self.ambient[idx], self.light[idx], self.log_gain[idx])

    def all(self) -> Shading:
        return Shading(self.ambient, self.light, self.log_gain)

    @torch.no_grad()
    def mean(self) -> Shading:
        """The mean parameters over the training views (a (1, .) set; for views without their own)."""
        return Shading(self.ambient.mean(0, keepdim=True).clone(), self.light.mean(0, keepdim=True).clone(),
                       self.log_gain.mean(0, keepdim=True).clone())

    @torch.no_grad()
    def neighbours(self, weights: np.ndarray) -> Shading:
        """A weighted mean (1, .) of the training views' parameters, ``weights`` (n_frames,) summing to 1."""
        w = torch.as_tensor(np.asarray(weights), dtype=self.ambient.dtype, device=self.ambient.device)[:, None]
        return Shading((w * self.ambient).sum(0, keepdim=True), (w * self.light).sum(0, keepdim=True),
                       (w * self.log_gain).sum(0, keepdim=True))

    def reg(self) -> torch.Tensor:
        """Mean squared deviation of the parameters from their mean over frames, plus the mean log
        gain squared (fixes the brightness gauge between albedo and gain)."""
        d = 0.0
        for p in (self.ambient, self.light, self.log_gain):
            d = d + ((p - p.mean(0, keepdim=True)) ** 2).sum(-1).mean()
        return d + (self.log_gain.mean(0) ** 2).sum()


def fit_shading(samples: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], n_rays: int,
                target: torch.Tensor, init: Shading, iters: int = 150, lr: float = 0.03, group: int = 1,
                background: torch.Tensor | None = None) -> Shading:
    """Fit one view's appearance (7 numbers) to pixel colours with the field frozen (test time).

    Args:
        samples: (ray ids (S,), weights (S,), albedo (S, 3), normals (S, 3)) of the view's rays, from
            :func:`nerfpose.reconstruct.render.ray_samples` (no gradient).
        n_rays: R. target: (R / group, 3) sRGB colours in [0, 1]. init: a (1, .) starting set.
        group: rays per pixel (consecutive; averaged in linear light). background: optional
            (R / group, 3) sRGB the object is composited over (see ``render_rays``).
    Returns:
        the fitted (1, .) :class:`Shading`.
    """
    ray, w, alb, nrm = samples
    amb = init.ambient.detach().clone().requires_grad_(True)
    light = init.light.detach().clone().requires_grad_(True)
    lg = init.log_gain.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([amb, light, lg], lr=lr)
    P = n_rays // group
    pix = ray // group
    zero = torch.zeros(P, 3, dtype=w.dtype, device=w.device)
    ray0 = torch.zeros_like(ray)
    bg = None
    if background is not None:
        op = torch.zeros(P, dtype=w.dtype, device=w.device).index_add(0, pix, w) / group
        bg = (1 - op).clamp_min(0)[:, None] * background.clamp(0, 1) ** GAMMA
    for k in range(iters):
        for g in opt.param_groups:
            g["lr"] = lr * (0.1 ** (k / max(1, iters)))
        sh = Shading(amb, light, lg)
        c_lin = zero.index_add(0, pix, w[:, None] * shade_samples(alb, nrm, sh, ray0)) / group
        loss = ((finish(c_lin, sh, bg) - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return Shading(amb.detach(), light.detach(), lg.detach())
