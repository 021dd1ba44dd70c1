"""The surface stage's pieces: the signed-distance grid of a mesh, the signed-distance field's unbiased
opacity (NeuS sections), and its mesh at sdf = 0."""

from __future__ import annotations

import numpy as np
import torch

from nerfpose.reconstruct import export
from nerfpose.reconstruct.field import GridField, grid_shape
from nerfpose.reconstruct.render import render_rays


def _sphere_field(r: float = 20.0, vox: float = 0.9, beta_vox: float = 0.11) -> GridField:
    lo, hi, shape = grid_shape(np.full(3, -30.0), np.full(3, 30.0), int(60 / vox) + 1)
    f = GridField(lo, hi, shape, sigma_ref_mm=1.0, colour_upsample=2, sdf_beta_mm=beta_vox * vox)
    with torch.no_grad():
        f.values[:, 0] = f.centres().view(-1, 3).norm(dim=-1) - r
    f.update_occupancy()
    return f


def test_signed_distance_grid_of_a_sphere_mesh():
    vox = 0.9
    lo = np.full(3, -30.0)
    n = int(60 / vox) + 1
    zyx = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1)
    r = np.linalg.norm(lo + zyx[..., ::-1] * vox, axis=-1)
    solid = r < 20
    v, faces = export._marching_cubes(20 - r, solid, 0.0, lo, vox)
    sdf = export.signed_distance_grid(v, faces, solid, lo, vox)
    band = np.abs(r - 20) < 2
    assert np.abs(sdf[band] - (r[band] - 20)).max() < 0.05  # mm, within 2 mm of the surface
    assert (np.sign(sdf[~band]) == np.sign(r[~band] - 20)).all()
    assert np.abs(sdf).max() <= 4 * vox + 1e-9  # clipped


def test_sdf_opacity_is_one_half_where_a_ray_touches_the_surface():
    f = _sphere_field()
    step = f.sample_step_mm
    assert abs(step - 0.5 * f.voxel_mm) < 1e-9
    # Rays along +z at distance rho from the axis: tangent to the sphere at rho = 20.
    rho = torch.tensor([0.0, 10.0, 19.0, 19.9, 20.0, 20.1, 21.0])
    o = torch.stack([rho, torch.zeros_like(rho), torch.full_like(rho, -100.0)], -1)
    d = torch.tensor([[0.0, 0.0, 1.0]]).expand(len(rho), -1).contiguous()
    with torch.no_grad():
        b = render_rays(f, o, d, torch.full_like(rho, 60.0), torch.full_like(rho, 140.0), step, rgb=False)
    op = b.opacity.numpy()
    assert (op[:3] > 0.99).all() and op[-1] < 0.01
    # Unbiased contour: 0.5 at the tangent ray, whatever the curvature (Laplace density: ~2.6 beta out).
    assert abs(op[4] - 0.5) < 0.05, op
    assert op[3] > 0.5 > op[5]
    # Frontal ray: the expected depth is the surface (t = 80 for the axis ray), within a tenth of a voxel.
    assert abs(float(b.dist[0] / b.opacity[0]) - 80.0) < 0.1


def test_sdf_band_and_sample_pruning_keep_the_render(monkeypatch):
    """The occupancy band around the zero set and the left-out faint samples change the render by less
    than 0.3 % opacity / 0.3 % colour, with a fraction of the samples of the full march."""
    import nerfpose.reconstruct.render as R

    f = _sphere_field(beta_vox=0.33)
    with torch.no_grad():
        f.colour[:] = torch.randn(f.colour.shape, generator=torch.Generator().manual_seed(0))
    gen = torch.Generator().manual_seed(1)
    n = 2000  # rays from a camera 100 mm away, through the sphere and past its silhouette
    o = torch.tensor([[0.0, 0.0, -100.0]]).expand(n, -1).contiguous()
    tgt = torch.cat([(torch.rand(n, 2, generator=gen) - 0.5) * 50, torch.zeros(n, 1)], -1)
    d = (tgt - o) / (tgt - o).norm(dim=-1, keepdim=True)
    near, far = torch.full((n,), 60.0), torch.full((n,), 140.0)
    assert 0.05 < f.occ.float().mean() < 0.5  # a band, not the box
    with torch.no_grad():
        b = render_rays(f, o, d, near, far, f.sample_step_mm)
        monkeypatch.setattr(R, "SDF_KEEP_BETA", float("inf"))
        f.occ = torch.ones_like(f.occ)
        f._update_coarse()
        full = render_rays(f, o, d, near, far, f.sample_step_mm)
    assert (b.opacity - full.opacity).abs().max() < 3e-3
    assert (b.rgb - full.rgb).abs().max() < 3e-3
    assert b.n_samples < 0.3 * full.n_samples, (b.n_samples, full.n_samples)


def test_sdf_field_mesh_is_its_zero_set():
    f = _sphere_field()
    v, faces, solid, info = export.surface_mesh(f, np.eye(4), views=None)
    assert info["surface_level_sdf_mm"] == 0.0 and solid.any()
    rr = np.linalg.norm(v, axis=1)
    assert abs(rr.mean() - 20.0) < 0.02 and rr.std() < 0.02
    # resampling keeps the mode and fills the space outside the old box as empty
    g = f.resampled(f.lo.numpy() - 5, f.hi.numpy() + 5, tuple(n + 10 for n in f.shape))
    assert g.is_sdf and g.sdf_beta_mm == f.sdf_beta_mm and float(g.values[0, 0].detach()) > 0


def test_sdf_value_and_gradient_are_the_trilinear_interpolants():
    f = GridField([0, 0, 0], [9, 9, 9], (11, 11, 11), 1.0, sdf_beta_mm=0.1)
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        f.values[:, 0] = torch.randn(len(f.values), generator=gen)
        # inside cells (the gradient jumps across cell faces): voxel 0.9 mm, 0.1-0.9 of a cell
        cell = torch.randint(0, 10, (50, 3), generator=gen).float()
        p = (cell + 0.1 + 0.8 * torch.rand(50, 3, generator=gen)) * 0.9
        v, g = f.sdf(p)
        idx, w = f._corners(p)
        assert torch.allclose(v, (f.values[:, 0][idx] * w).sum(1), atol=1e-5)
        e = 1e-2
        num = torch.stack([(f.sdf(p + e * torch.eye(3)[k])[0] - f.sdf(p - e * torch.eye(3)[k])[0]) / (2 * e)
                           for k in range(3)], -1)
    assert torch.allclose(g, num, atol=2e-3)
