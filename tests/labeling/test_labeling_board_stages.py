"""Each stage of the board method (nerfpose.labeling.board) on tiny synthetic cases."""

from __future__ import annotations

import numpy as np
import pytest

from nerfpose.capture.board import BoardSpec
from nerfpose.geometry import look_at
from nerfpose.labeling.board import stages as st
from nerfpose.labeling.board.evidence import DIFF, NONE, STRONG, WEAK, Capture, ColourModel, FrameEvidence
from nerfpose.labeling.board.method import STAGES, TRACE_STAGES, BoardConfig, n_settings
from nerfpose.labeling.board.photometry import predict_board

SPEC = BoardSpec()
K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])


def _view(az_deg: float, elev_deg: float = 55.0, dist: float = 420.0) -> np.ndarray:
    w, h = SPEC.size_mm
    c = np.array([w / 2, h / 2, 0.0])
    a, e = np.radians(az_deg), np.radians(elev_deg)
    eye = c + dist * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), -np.sin(e)])
    return look_at(eye, c, up=np.array([0, 0, -1.0]))


def _board_image(T: np.ndarray, seed: int = 0, shadow_xy=None) -> np.ndarray:
    """The board seen from ``T`` (320x240 uint8): 40 + 180 * reflectance plus noise; ``shadow_xy``
    ((x0, y0, x1, y1) mm on the board): darkened by 0.6 there (a shadow lies on the plane)."""
    from nerfpose.labeling.plane import plane_points

    refl, cov = predict_board(SPEC, K, T, 320, 240)
    img = 40.0 + 180.0 * np.repeat(refl[..., None], 3, -1)
    if shadow_xy is not None:
        xy, hit = plane_points(K, T, 320, 240)
        x0, y0, x1, y1 = shadow_xy
        inside = hit & (xy[..., 0] > x0) & (xy[..., 0] < x1) & (xy[..., 1] > y0) & (xy[..., 1] < y1)
        img[inside] *= 0.6
    img += np.random.default_rng(seed).normal(0, 1.5, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def test_frame_votes_strong_weak_diff():
    """The lit print with an edge nearby is STRONG, uniform print WEAK, a red patch DIFF, a shadow over
    the pattern (one darkening in every channel) board; off the sheet no vote."""
    T = _view(90.0, 89.0, 350.0)
    refl, cov = predict_board(SPEC, K, T, 320, 240)
    rgb = _board_image(T)
    rgb[100:130, 140:170] = (200, 30, 30)
    rgb[30:60, 40:90] = (rgb[30:60, 40:90] * 0.6).astype(np.uint8)
    votes, sure, rep = st.frame_votes(rgb, refl, cov, st.BoardSettings(), 5)
    assert rep["board_fit"]
    assert (votes[105:125, 145:165] == DIFF).all()
    sheet = cov > 0.999
    import cv2

    board = (votes == STRONG) | (votes == WEAK)
    away = cv2.erode(sheet.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0  # off the sheet's outline
    away[90:140, 130:180] = False
    away[25:65, 35:95] = False
    assert board[away].mean() > 0.97
    shadow = votes[33:57, 43:87]
    assert ((shadow == STRONG) | (shadow == WEAK)).mean() > 0.9
    # strong only near the print's edges
    mean = cv2.blur(refl, (5, 5))
    edge = np.sqrt(np.maximum(cv2.blur(refl * refl, (5, 5)) - mean ** 2, 0)) > 0.2
    assert (votes[away & edge] == STRONG).mean() > 0.95 and (votes[away & ~edge] == WEAK).mean() > 0.95
    assert (votes[~sheet] == NONE).all()
    assert not (sure & (votes != STRONG)).any() and sure[away & edge].mean() > 0.3  # much of the print: sure


def test_a_surface_in_a_print_tone_is_never_sure_board():
    """A dark surface over black squares and a grey one over white paper lie within the prediction's
    envelope beside the print's edges (STRONG there, the lit and shadow tests being per pixel or
    tolerant), but they do not reproduce the edges: no sure board on them."""
    T = _view(90.0, 89.0, 350.0)
    refl, cov = predict_board(SPEC, K, T, 320, 240)
    rgb = _board_image(T).astype(np.int16)
    rng = np.random.default_rng(1)
    dark, grey = np.zeros((240, 320), bool), np.zeros((240, 320), bool)
    dark[80:160, 60:150], grey[80:160, 170:260] = True, True
    rgb[dark] = 44 + rng.normal(0, 3, (int(dark.sum()), 1))  # the black print is 40
    rgb[grey] = 150 + rng.normal(0, 3, (int(grey.sum()), 1))
    votes, sure, _ = st.frame_votes(np.clip(rgb, 0, 255).astype(np.uint8), refl, cov, st.BoardSettings(), 5)
    assert (votes[dark] == STRONG).sum() > 100  # the envelope beside the edges takes it for print
    assert not sure[dark].any() and not sure[grey].any()
    assert sure[~dark & ~grey].sum() > 2000



def test_frame_votes_denoise_keeps_speckled_board():
    """Heavy-tailed speckle (a path tracer's few bright and dark samples) on the lit board: the median
    filter (``denoise_px``) keeps it board, the per-pixel test alone does not."""
    T = _view(90.0, 89.0, 350.0)
    refl, cov = predict_board(SPEC, K, T, 320, 240)
    rgb = _board_image(T).astype(np.int16)
    rng = np.random.default_rng(3)
    hit = rng.random(rgb.shape[:2]) < 0.04
    rgb[hit] += rng.choice([-90, 90], int(hit.sum()))[:, None]
    rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    import cv2

    away = cv2.erode((cov > 0.999).astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    frac = {}
    for d in (1, 3):
        votes, _, _ = st.frame_votes(rgb, refl, cov, st.BoardSettings(denoise_px=d), 5)
        frac[d] = ((votes == STRONG) | (votes == WEAK))[away].mean()
    assert frac[3] > 0.95 and frac[1] < frac[3] - 0.03

def _cube_capture(n_views: int = 8, size: int = 30, extra: dict | None = None) -> tuple[Capture, np.ndarray]:
    """A capture whose votes are those of a cube (``size`` mm, on the board's centre) seen from
    ``n_views`` views: the cube's silhouette DIFF, the rest STRONG; ``extra``: {view: (H, W) bool}
    added as DIFF. Returns the capture and the cube's corners (8, 3)."""
    from nerfpose.render import MeshRenderer

    w, h = SPEC.size_mm
    c = np.array([w / 2, h / 2])
    v = np.array([[x, y, z] for x in (c[0] - size / 2, c[0] + size / 2) for y in (c[1] - size / 2, c[1] + size / 2)
                  for z in (0.0, -float(size))])
    import trimesh

    mesh = trimesh.convex.convex_hull(v)
    r = MeshRenderer(np.asarray(mesh.vertices), np.asarray(mesh.faces), n_threads=1)
    frames = {}
    for k in range(n_views):
        T = _view(360.0 * k / n_views, 40.0 + 10 * (k % 3))
        sil = r.render_mask(K, T, 320, 240)
        votes = np.full((240, 320), STRONG, np.uint8)
        votes[sil] = DIFF
        if extra and k in extra:
            votes[extra[k]] = DIFF
        frames[k] = FrameEvidence(k, K, T, votes=votes, sheet=np.ones((240, 320), bool))
    cap = Capture(lambda i: np.zeros((240, 320, 3), np.uint8), frames, SPEC, 320, 240, 0.5)
    return cap, v


def test_carve_holds_the_cube_and_little_else():
    cap, v = _cube_capture()
    st.carve(cap, st.HullSettings(n_voxels=100_000, max_height_mm=80.0, close_px=0))
    lo, hi = cap.hull.bounds()
    assert np.all(lo <= v.min(0) + 1.5) and np.all(hi >= v.max(0) - 1.5)
    assert np.all(lo[:2] >= v.min(0)[:2] - 4.0) and np.all(hi[:2] <= v.max(0)[:2] + 4.0)
    assert lo[2] >= -30.0 - 15.0  # the roof 8 oblique views cannot carve above the top
    assert 27.0 <= cap.hull.volume_mm3() / 1000.0 <= 45.0
    assert all(ev.silhouette.any() for ev in cap.frames.values())
    assert not any("hull_off_board" in ev.flags for ev in cap.frames.values())


def test_a_hull_carved_off_the_board_is_carved_again_by_the_sure_votes():
    """The cube's lower part passes for the print where it hides black squares, in every view (STRONG,
    not sure): the first hull ends above the board; carved again by the sure votes it holds the whole
    cube, and the votes that were not sure are WEAK (for the colour models)."""
    cap, v = _cube_capture(size=40)
    yy, xx = np.mgrid[0:240, 0:320]
    for k, ev in cap.frames.items():
        ev.sure = ev.votes == STRONG
        ys, xs = np.nonzero(ev.votes == DIFF)
        low = ((yy + 3 * k) // 6 + (xx + 5 * k) // 6) % 2 == 0  # the squares it hides, view by view
        low[:int(ys.min() + 0.3 * (ys.max() - ys.min()))] = False
        ev.votes[low & (ev.votes == DIFF)] = STRONG
    s = st.HullSettings(n_voxels=100_000, max_height_mm=80.0, close_px=0, max_gap_mm=5.0)
    assert st.carve_votes(cap, s).bounds()[1][2] < -5.0  # the first hull ends above the board
    st.carve(cap, s)
    lo, hi = cap.hull.bounds()
    assert cap.log["sure_only"] and hi[2] >= -1.5 and np.all(lo <= v.min(0) + 1.5)
    assert not any("hull_off_board" in ev.flags for ev in cap.frames.values())
    assert all(((ev.votes == STRONG) <= ev.sure).all() for ev in cap.frames.values())


def test_no_vote_pixels_do_not_carve():
    """A bite out of the cube's silhouette in one view carves it when it votes board, not when it
    gives no vote."""
    cap, _ = _cube_capture()
    ev = cap.frames[0]
    ys, xs = np.nonzero(ev.votes == DIFF)
    bite = np.zeros_like(ev.votes, bool)
    bite[ys.min():ys.max() + 1, xs.min():(xs.min() + xs.max()) // 2] = True
    bite &= ev.votes == DIFF
    full = st.carve_votes(cap, st.HullSettings(n_voxels=150_000, max_height_mm=80.0, tolerance=0.0)).volume_mm3()
    ev.votes[bite] = STRONG
    bitten = st.carve_votes(cap, st.HullSettings(n_voxels=150_000, max_height_mm=80.0, tolerance=0.0)).volume_mm3()
    ev.votes[bite] = NONE
    novote = st.carve_votes(cap, st.HullSettings(n_voxels=150_000, max_height_mm=80.0, tolerance=0.0)).volume_mm3()
    assert bitten < 0.8 * full
    assert novote >= 0.97 * full


def test_plane_refutes_what_moves_against_the_print():
    """A dark patch that lies on the plane (a shadow, the same board points in every view) is
    confirmed; one that is in one view only (a surface above the board) is refuted."""
    shadow = (100.0, 60.0, 140.0, 100.0)
    Ts = [_view(a, 60.0) for a in range(0, 360, 45)]
    imgs = {k: _board_image(T, seed=k, shadow_xy=shadow) for k, T in enumerate(Ts)}
    from nerfpose.labeling.plane import plane_points

    xy, hit = plane_points(K, Ts[0], 320, 240)
    fake = hit & (xy[..., 0] > 170) & (xy[..., 0] < 200) & (xy[..., 1] > 60) & (xy[..., 1] < 100)
    img0 = imgs[0].copy()
    img0[fake] = (img0[fake] * 0.4).astype(np.uint8)  # a dark surface, not at the shadow level
    imgs[0] = img0
    frames = {}
    for k, T in enumerate(Ts):
        refl, cov = predict_board(SPEC, K, T, 320, 240)
        votes, _, _ = st.frame_votes(imgs[k], refl, cov, st.BoardSettings(), 5)
        sil = np.zeros((240, 320), bool)
        sil[120, 160] = True  # the plane is asked near the silhouette only
        frames[k] = FrameEvidence(k, K, T, votes=votes, sheet=cov > 0.999, silhouette=sil)
    cap = Capture(imgs.__getitem__, frames, SPEC, 320, 240, 0.5)
    in_shadow = hit & (xy[..., 0] > 105) & (xy[..., 0] < 135) & (xy[..., 1] > 65) & (xy[..., 1] < 95)
    weak0 = frames[0].votes == WEAK  # (on the pattern a surface would not reproduce the print)
    assert (weak0 | (frames[0].votes == STRONG))[fake].mean() > 0.6  # the frame alone: mostly a shadow
    assert weak0[fake].sum() > 100 and weak0[in_shadow].sum() > 100
    strong_fake = fake & ~weak0  # said STRONG: a surface texture meeting a print edge, refuted by the others
    frames[0].votes[strong_fake] = STRONG
    st.plane(cap, st.PlaneSettings(partners=4, reach_px=400))
    v0 = frames[0].votes
    assert (v0[fake & weak0] == DIFF).mean() > 0.8
    assert (v0[strong_fake] == DIFF).mean() > 0.7  # (its rim matches within the one-pixel tolerance)
    assert (v0[in_shadow & weak0] == DIFF).mean() < 0.1


def test_the_table_votes_only_where_the_frame_follows_its_grain():
    """Off the sheet the other views predict the table: a grained part that the frame reproduces is
    STRONG; a uniform dark surface within the range of the grain, and a uniform table, give no vote."""
    from nerfpose.labeling.plane import plane_points

    Ts = [_view(a, 60.0) for a in range(0, 360, 45)]
    imgs, frames = {}, {}
    for k, T in enumerate(Ts):
        img = _board_image(T, seed=k).astype(np.float32)
        refl, cov = predict_board(SPEC, K, T, 320, 240)
        xy, hit = plane_points(K, T, 320, 240)
        grain = hit & (cov < 1e-3) & (xy[..., 1] < 100.0)  # the table's grained half
        img[grain] = (40.0 + 60.0 * (np.sin(xy[grain][:, 0] / 2.5) > 0))[:, None]
        if k == 0:
            patch = grain & (xy[..., 0] > -60) & (xy[..., 0] < -25) & (xy[..., 1] > 20) & (xy[..., 1] < 80)
            img[patch] = 46.0  # a dark surface over the grain (above the table)
            g0, u0 = grain & ~patch, hit & (cov < 1e-3) & (xy[..., 1] > 140.0)
        imgs[k] = np.clip(img, 0, 255).astype(np.uint8)
        votes, _, _ = st.frame_votes(imgs[k], refl, cov, st.BoardSettings(), 5)
        sil = np.zeros((240, 320), bool)
        sil[120, 160] = True
        frames[k] = FrameEvidence(k, K, T, votes=votes, sheet=cov > 0.999, silhouette=sil)
    cap = Capture(imgs.__getitem__, frames, SPEC, 320, 240, 0.5)
    st.plane(cap, st.PlaneSettings(partners=4, reach_px=400))
    v0 = frames[0].votes
    assert patch.sum() > 200 and (v0[patch] == STRONG).mean() < 0.05
    assert (v0[g0 & (frames[0].on_plane == 1)] == STRONG).mean() > 0.5
    assert u0.sum() > 200 and not (v0[u0] == WEAK).any()


def test_colour_models_tell_object_from_background():
    red = np.random.default_rng(0).normal((200, 40, 40), 8, (3000, 3)).clip(0, 255).astype(np.uint8)
    white = np.random.default_rng(1).normal((230, 230, 225), 5, (3000, 3)).clip(0, 255).astype(np.uint8)
    m = st.colour_model(red, white, 8)
    assert m.object_like(np.array([[[198, 45, 40], [228, 231, 226]]], np.uint8)).tolist() == [[True, False]]


def test_colour_stage_takes_the_vote_from_board_in_the_objects_colours():
    """WEAK board in the object's colour (a dark surface over a black square) gives no vote; WEAK
    board in the background's colour keeps its vote."""
    rgb = np.full((120, 160, 3), 230, np.uint8)
    rgb[40:80, 50:110] = 30  # the object, dark
    rgb[60:80, 50:70] = 32  # ... part of it over a black square (the frame says board)
    votes = np.full((120, 160), WEAK, np.uint8)
    votes[40:80, 50:110] = DIFF
    votes[60:80, 50:70] = WEAK
    sil = np.zeros((120, 160), bool)
    sil[38:82, 48:112] = True
    ev = FrameEvidence(0, K, np.eye(4), votes=votes, sheet=np.ones((120, 160), bool), silhouette=sil)
    cap = Capture(lambda i: rgb, {0: ev}, SPEC, 160, 120, 0.25)
    st.colour(cap, st.ColourSettings())
    assert (ev.votes[60:80, 50:70] == NONE).all()
    assert (ev.votes[:30] == WEAK).all()


def test_colour_stage_pools_the_object_over_the_frames():
    """The object's colour model is one for all frames: a cream rim that lies only at one frame's
    outline (not deep inside its silhouette) is object-like there because another frame sees it deep."""
    frames, imgs = {}, {}
    for k, rim_deep in enumerate((False, True)):
        rgb = np.full((120, 160, 3), 40, np.uint8)  # black print around
        rgb[40:80, 50:110] = (30, 90, 30)  # the object: green ...
        if rim_deep:
            rgb[50:70, 60:100] = (235, 225, 190)  # ... with a cream part seen deep inside
        else:
            rgb[40:42, 50:110] = (235, 225, 190)  # ... the cream rim at the outline only
        votes = np.full((120, 160), WEAK, np.uint8)
        votes[40:80, 50:110] = DIFF
        votes[40:42, 50:110] = WEAK  # the frame takes the rim for white paper
        sil = np.zeros((120, 160), bool)
        sil[40:80, 50:110] = True
        imgs[k] = rgb
        frames[k] = FrameEvidence(k, K, np.eye(4), votes=votes, sheet=np.ones((120, 160), bool), silhouette=sil)
    cap = Capture(imgs.__getitem__, frames, SPEC, 160, 120, 0.25)
    st.colour(cap, st.ColourSettings())
    assert (frames[0].votes[40:42, 50:110] == NONE).all()  # no vote: the object has that colour
    assert (frames[0].votes[:30] == WEAK).all()  # the print around keeps its vote


def test_trim_keeps_what_only_colour_calls_background():
    """The trim takes pixels in the background's colours unless they differ from the board and the
    other views refute the plane there: a dark object pixel so refuted next to black print stays."""
    rgb = np.full((60, 60, 3), 230, np.uint8)
    rgb[:, :30] = 35  # black print on the left
    rgb[10:50, 20:50] = (40, 40, 70)  # the object, dark blue
    mask = np.zeros((60, 60), bool)
    mask[10:50, 18:50] = True  # 2 px too wide on the left (over the print)
    votes = np.full((60, 60), WEAK, np.uint8)
    votes[10:50, 20:50] = DIFF
    on_plane = np.full(mask.shape, -1, np.int8)  # the other views refute the plane on the object ...
    on_plane[10:50, 48:50] = 1  # ... but its right edge they show to be the plane
    everything_background = ColourModel(8, np.full((32, 32, 32), -1.0, np.float32))
    ev = FrameEvidence(0, K, np.eye(4), votes=votes, mask=mask.copy(), on_plane=on_plane,
                       colour=everything_background)
    cap = Capture(lambda i: rgb, {0: ev}, SPEC, 60, 60, 1.0)
    st.trim(cap, st.TrimSettings())
    assert not ev.mask[10:50, 18:20].any()  # the print (WEAK) goes
    assert ev.mask[10:50, 20:48].all()  # the object stays, though colour alone calls it background
    assert not ev.mask[10:50, 48:50].any()  # where the plane explains it, it goes


def test_trim_to_board_band_depth_and_enclosure():
    mask = np.zeros((60, 60), bool)
    mask[10:50, 10:50] = True
    board = np.zeros_like(mask)
    board[10:50, 10:14] = True  # along the outline: goes
    board[28:32, 14:30] = True  # a bite reaching 20 px deep: only the band goes
    board[25:27, 30:32] = True  # enclosed: the object's texture, stays
    out = st.trim_to_board(mask, board, np.zeros_like(mask), band_px=6.0)
    assert not out[20:40, 10:14].any() and out[30, 25] and out[25, 30]
    assert not out[30, 15]
    deep = st.trim_to_board(mask, board, board, band_px=6.0)
    assert not deep[30, 25] and deep[25, 30]


def test_off_model_cut_decides_by_colour():
    """The part of a mask over what no model checks (a cap of grey wall above a cream body) goes;
    the checked body stays."""
    rng = np.random.default_rng(0)
    rgb = np.clip(rng.normal((120, 130, 150), 4, (80, 80, 3)), 0, 255).astype(np.uint8)  # the wall
    rgb[40:80, 20:60] = np.clip(rng.normal((235, 225, 190), 4, (40, 40, 3)), 0, 255)  # the body
    mask = np.zeros((80, 80), bool)
    mask[25:80, 20:60] = True  # the hull: body and a cap above it
    unchecked = np.zeros_like(mask)
    unchecked[:40] = True
    out = st.off_model_cut(rgb, mask, unchecked, 10)
    assert out[42:80, 20:60].mean() > 0.98 and out[25:38].mean() < 0.05


def test_grow_reaches_the_colour_edge_and_never_shrinks():
    rgb = np.full((60, 60, 3), 230, np.uint8)
    rgb[15:45, 15:45] = (200, 40, 40)
    mask = np.zeros((60, 60), bool)
    mask[17:43, 17:43] = True
    ev = FrameEvidence(0, K, np.eye(4), mask=mask.copy())
    cap = Capture(lambda i: rgb, {0: ev}, SPEC, 60, 60, 1.0)
    st.grow(cap, st.GrowSettings(grow_px=3.0))
    square = np.zeros_like(mask)
    square[15:45, 15:45] = True
    assert (ev.mask >= mask).all() and not (ev.mask & ~square).any()
    assert (square & ~ev.mask).sum() < 0.8 * (square & ~mask).sum()


def test_the_method_is_its_stage_list():
    names = [s.name for s in STAGES]
    assert names[0] == "board" and names.index("carve") < names.index("plane") < names.index("colour") \
        < names.index("recarve") < names.index("hull")
    assert TRACE_STAGES == tuple(s.name for s in STAGES if s.writes_mask) + ("final",)
    cfg = BoardConfig()
    assert all(s.settings is None or hasattr(cfg, s.settings) for s in STAGES)
    assert n_settings() <= 25


@pytest.mark.parametrize("refine", ["none"])
def test_label_board_end_to_end(tiny_scene, refine):
    """The whole method on the tiny capture (blob, 12 frames at 160x120): masks close to GT, the
    trace in the order of TRACE_STAGES, ``final`` the returned mask."""
    from nerfpose.capture.board import load_board
    from nerfpose.datasets.bop_io import load_mask, load_rgb, load_scene_camera
    from nerfpose.labeling.board import label_board
    from nerfpose.metrics import mask_iou

    ids = sorted(int(p.stem) for p in (tiny_scene / "rgb").glob("*.png"))
    cams = load_scene_camera(tiny_scene / "scene_camera.json")
    seen: dict[int, list] = {i: [] for i in ids}
    cfg = BoardConfig()
    cfg.hull.n_voxels = 200_000
    res = label_board(lambda i: load_rgb(tiny_scene / "rgb" / f"{i:06d}.png"), ids, {i: cams[i].K for i in ids},
                      {i: cams[i].cam_from_world for i in ids}, load_board(tiny_scene / "board.yaml"), 160, 120, cfg,
                      trace=lambda i, s, m: seen[i].append((s, m)))
    ious = [mask_iou(res.masks[i], load_mask(tiny_scene / "gt_mask" / f"{i:06d}_000000.png")) for i in ids]
    assert np.median(ious) > 0.85, ious  # tiny images: the object is ~40 px wide
    order = {s: k for k, s in enumerate(TRACE_STAGES)}
    for i in ids:
        stages = [s for s, _ in seen[i]]
        assert stages[0] == "hull" and stages[-1] == "final"
        assert [order[s] for s in stages] == sorted(order[s] for s in stages)
        np.testing.assert_array_equal(seen[i][-1][1], res.masks[i])


def test_cli_refuses_the_removed_legacy_method(tiny_scene, capsys):
    """``--method board-legacy`` (the board method before this package, removed) is a usage error that
    says what to use instead; nothing is written."""
    from nerfpose.app.cli import main

    assert main(["label", str(tiny_scene), "--method", "board-legacy"]) == 2
    err = capsys.readouterr().err
    assert "board-legacy was removed" in err and "--method board" in err
    assert not (tiny_scene / "mask").exists()
