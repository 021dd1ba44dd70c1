import numpy as np
import pytest
import trimesh

from nerfpose.geometry import look_at
from nerfpose.render import MeshRenderer, projected_box

K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])


def test_box_depth_and_pixel_convention():
    r = MeshRenderer.from_trimesh(trimesh.creation.box((100, 100, 100)))
    T = np.eye(4)
    T[2, 3] = 1000
    out = r.render(K, T, 160, 120, roi=None)
    # front face at z = 950; its half-width projects to 500 * 50 / 950 = 26.3 px around (80, 60)
    assert out.depth[60, 80] == pytest.approx(950, abs=1e-3)
    cols = np.nonzero(out.mask[60])[0]
    assert cols.min() == 80 - 26 and cols.max() == 80 + 26
    # the silhouette spans u in [53.7, 106.3]; with pixel_offset 0.5 pixel i samples u = i + 0.5,
    # so the last column (106, sampled at 106.5) drops out
    cols5 = np.nonzero(r.render(K, T, 160, 120, roi=None, pixel_offset=0.5).mask[60])[0]
    assert cols5.min() == 54 and cols5.max() == 105


def test_roi_matches_full_render_and_outputs():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=40)
    r = MeshRenderer.from_trimesh(mesh)
    T = look_at([200, -150, -300], [0, 0, 0])
    full = r.render(K, T, 160, 120, roi=None, outputs=("xyz_obj", "normal_obj", "tri_id", "bary"))
    auto = r.render(K, T, 160, 120)
    np.testing.assert_array_equal(auto.full("depth"), full.depth)
    # xyz_obj lies on the sphere and projects back to its pixel
    p = full.xyz_obj[full.mask]
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 40, atol=0.6)
    ys, xs = np.nonzero(full.mask)
    pc = p @ T[:3, :3].T + T[:3, 3]
    uv = pc @ K.T
    np.testing.assert_allclose(uv[:, 0] / uv[:, 2], xs, atol=1e-3)
    np.testing.assert_allclose(pc[:, 2], full.depth[full.mask], rtol=1e-5)
    assert (full.tri_id[full.mask] >= 0).all() and (full.tri_id[~full.mask] == -1).all()


def test_interpolate_vertex_values_at_hits():
    """Interpolating the vertices' own positions gives the hit points (xyz_obj); constants stay constant;
    a render without tri_id / bary says what it needs."""
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=40)
    r = MeshRenderer.from_trimesh(mesh)
    T = look_at([150, 200, -250], [0, 0, 0])
    out = r.render(K, T, 160, 120, roi=None, outputs=("xyz_obj", "tri_id", "bary"))
    faces = np.asarray(mesh.faces)
    got = out.interpolate(faces, np.asarray(mesh.vertices))
    assert got.shape == (out.mask.sum(), 3)
    np.testing.assert_allclose(got, out.xyz_obj[out.mask], atol=1e-3)
    ones = out.interpolate(faces, np.ones((len(mesh.vertices), 2)))
    np.testing.assert_allclose(ones, 1.0, atol=1e-6)
    with pytest.raises(ValueError, match="tri_id"):
        r.render(K, T, 160, 120, roi=None).interpolate(faces, np.asarray(mesh.vertices))


def test_projected_box_outside_and_behind():
    pts = np.array([[0, 0, 0], [1, 1, 1.0]])
    T = np.eye(4)
    T[:3, 3] = [10000, 0, 100]
    assert projected_box(K, T, pts, 160, 120) is None
    T[:3, 3] = [0, 0, -5]
    assert projected_box(K, T, pts, 160, 120) == (0, 0, 160, 120)


def test_ray_casting_does_not_import_the_visualisation_package():
    """MeshRenderer loads only open3d's compiled extension (no open3d.visualization, plotly, dash), and a
    later full ``import open3d`` shares it; depths are the same either way."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from nerfpose.render import MeshRenderer\n"
        "v = np.array([[-50, -50, 0], [50, -50, 0], [0, 50, 10.0]]); f = np.array([[0, 1, 2]])\n"
        "T = np.eye(4); T[2, 3] = 500.0; K = np.array([[500.0, 0, 32], [0, 500, 24], [0, 0, 1]])\n"
        "d1 = MeshRenderer(v, f, n_threads=1).render_depth(K, T, 64, 48)\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('dash', 'plotly') or m.startswith('open3d.visualization')]\n"
        "assert not bad and 'open3d' not in sys.modules, bad[:5]\n"
        "import open3d\n"
        "from nerfpose.render import open3d_raycasting\n"
        "assert open3d_raycasting()[1].RaycastingScene is open3d.t.geometry.RaycastingScene\n"
        "d2 = MeshRenderer(v, f, n_threads=1).render_depth(K, T, 64, 48)\n"
        "assert (d1 > 0).sum() > 100 and np.array_equal(d1, d2)\n"
        "print('OK')\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "OK" in p.stdout, p.stderr[-2000:]
