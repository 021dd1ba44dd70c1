"""The plane + parallax variant of the board method on a small synthetic capture, graded against GT."""

from __future__ import annotations

import numpy as np

from nerfpose.capture.board import load_board
from nerfpose.datasets.bop_io import load_mask, load_rgb, load_scene_camera
from nerfpose.geometry import look_at
from nerfpose.labeling.plane import (
    median_of_valid,
    pick_partners,
    plane_points,
    predict_from_others,
    project_plane,
)


def test_plane_points_round_trip():
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    T = look_at(np.array([100.0, -250.0, -300.0]), np.array([120.0, 80.0, 0.0]), up=np.array([0, 0, -1.0]))
    xy, hit = plane_points(K, T, 320, 240)
    assert hit.mean() > 0.5
    u, v, front = project_plane(xy, K, T)
    us, vs = np.meshgrid(np.arange(320.0), np.arange(240.0))
    assert np.all(front[hit])
    assert np.abs(u - us)[hit].max() < 1e-2 and np.abs(v - vs)[hit].max() < 1e-2


def test_median_of_valid_is_nanmedian_without_its_warnings():
    """Odd and even counts of valid frames (the mean of the two middle values), none (NaN), one; the
    same values as np.nanmedian, to the bit, and no warning for the empty pixels."""
    import warnings

    rng = np.random.default_rng(3)
    S = rng.normal(0.5, 0.3, (6, 40, 50, 3)).astype(np.float32)
    valid = rng.random((6, 40, 50)) < 0.5
    valid[:, 0] = False  # no frame
    valid[:, 1] = False
    valid[2, 1] = True  # one frame
    valid[:, 2] = True  # all six
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref = np.nanmedian(np.where(valid[..., None], S, np.nan), axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        med, count = median_of_valid(S, valid)
    assert med.dtype == np.float32 and np.array_equal(count, valid.sum(0))
    assert set(np.unique(count)) >= {0, 1, 2, 3, 4, 6}
    assert np.array_equal(np.isnan(med), np.isnan(ref)) and np.isnan(med[0]).all()
    assert np.array_equal(med[count > 0], ref[count > 0])
    assert np.array_equal(med[1], S[2, 1])


def test_plane_prediction_of_a_flat_scene():
    """A textured plane seen from several views is predicted exactly (up to resampling) from the others,
    whatever their exposure."""
    rng = np.random.default_rng(0)
    tex = (rng.uniform(0.05, 0.9, (64, 64, 3))).astype(np.float32)
    import cv2

    tex = cv2.resize(tex, (512, 512), interpolation=cv2.INTER_CUBIC)  # smooth texture, 1 px = 0.5 mm
    K = np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]])

    def render(T, gain):
        xy, hit = plane_points(K, T, 160, 120)
        img = cv2.remap(tex, xy[..., 0] * 2, xy[..., 1] * 2, cv2.INTER_LINEAR)
        return np.clip(img * gain, 0, 1), hit

    views = []
    for k in range(7):
        az = 2 * np.pi * k / 7
        eye = np.array([128 + 150 * np.cos(az), 128 + 150 * np.sin(az), -250.0])
        T = look_at(eye, np.array([128.0, 128.0, 0.0]), up=np.array([0, 0, -1.0]))
        img, hit = render(T, 0.8 + 0.05 * k)
        views.append((img.astype(np.float32), K, T))
    xy, hit = plane_points(K, views[0][2], 160, 120)
    pred, cnt = predict_from_others(views[0][0], xy, hit, views[1:])
    ok = cnt >= 3
    assert ok.mean() > 0.5
    err = np.abs(pred - views[0][0]).max(-1)[ok]
    assert np.median(err) < 0.03  # resampling blur of the texture between views
    dirs = np.stack([-v[2][:3, :3].T @ v[2][:3, 3] for v in views])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    assert 0 not in pick_partners(dirs, 0, 4, 10.0)


def test_trim_to_board_band_keeps_deep_board_like_bites():
    from nerfpose.labeling.board_method import trim_to_board

    proj = np.zeros((60, 60), bool)
    proj[10:50, 10:50] = True
    board = np.zeros_like(proj)
    board[10:50, 10:14] = True  # a 4 px sliver of board at the outline: trimmed either way
    board[20:40, 30:50] = True  # a deep bite reaching the outline (object that looks like the print)
    full = trim_to_board(proj, board)
    assert not full[25, 35] and not full[25, 11]
    band = trim_to_board(proj, board, band_px=6.0)
    assert not band[25, 11] and not band[25, 47]  # within 6 px of the outline: board
    assert band[25, 35]  # 15 px in: kept
    assert band.sum() > full.sum()


def test_close_fills_bites():
    from nerfpose.labeling.board_method import _close

    m = np.zeros((50, 50), bool)
    m[10:40, 10:40] = True
    m[23:27, 35:40] = False  # a narrow bite into the side
    c = _close(m, 11)
    assert c[25, 37] and not c[5, 5]
    assert np.array_equal(_close(m, 0), m)


def test_table_classes_see_the_empty_table(tiny_capture):
    from nerfpose.labeling.board_method import BOARD, DIFFERENT, BoardConfig, predict_board, table_classes

    sd = tiny_capture / "gt" / "train" / "000001"
    cams = load_scene_camera(sd / "scene_camera.json")
    ids = sorted(cams)
    spec = load_board(tiny_capture / "capture" / "board.yaml")
    Ks = {i: cams[i].K for i in ids}
    Ts = {i: cams[i].cam_from_world for i in ids}
    sheets = {i: predict_board(spec, Ks[i], Ts[i], 160, 120)[1] > 0.999 for i in ids}
    out = table_classes(lambda i: load_rgb(sd / "rgb" / f"{i:06d}.png"), ids, Ks, Ts, spec, 160, 120, sheets,
                        200.0, BoardConfig(), lambda it, **kw: it)
    n_pred = n_board = n_obj_diff = n_obj = 0
    for i, (cls, ok) in zip(ids, out):
        gt = load_mask(sd / "mask_visib" / f"{i:06d}_000000.png")
        assert not (ok & sheets[i]).any()  # the table only, never the sheet
        n_pred += int((ok & ~gt).sum())
        n_board += int((ok & ~gt & (cls == BOARD)).sum())
        n_obj += int((ok & gt).sum())
        n_obj_diff += int((ok & gt & (cls == DIFFERENT)).sum())
    assert n_pred > 1000
    assert n_board / n_pred > 0.6  # the empty table is predicted from the other views (~0.76 at 160x120)
    if n_obj > 50:
        assert n_obj_diff / n_obj > 0.6  # the object against the table differs from it


def _flat_board_frame(seed: int = 0):
    """A board seen from above (320x240), rendered as 40 + 180 * reflectance grey levels plus noise."""
    from nerfpose.capture.board import BoardSpec
    from nerfpose.labeling.board_method import predict_board

    spec = BoardSpec()
    w, h = spec.size_mm
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    T = look_at(np.array([w / 2 + 5.0, h / 2 + 3.0, -300.0]), np.array([w / 2, h / 2, 0.0]), up=np.array([0, -1.0, 0]))
    refl, cov = predict_board(spec, K, T, 320, 240)
    pred = 40.0 + 180.0 * np.repeat(refl[..., None], 3, axis=-1)
    noise = np.random.default_rng(seed).normal(0.0, 1.5, pred.shape)
    return refl, cov, pred, noise


def _box(shape, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    """(H, W) bool, True on rows y0:y1 and columns x0:x1."""
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


def _board_away_from(cov: np.ndarray, region: np.ndarray) -> np.ndarray:
    """The fully covered board more than 4 px from ``region`` (H, W) bool."""
    import cv2

    return (cov > 0.999) & ~cv2.dilate(region.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)


def test_shadow_level_separates_shadows_from_board_like_surfaces():
    """A shadow (one darkening factor over the print) is board; a cream patch over uniform white paper,
    darker than the paper but not at the frame's shadow level, is not."""
    from nerfpose.labeling.board_method import AMBIGUOUS, BOARD, DIFFERENT, BoardConfig, classify_pixels

    refl, cov, pred, noise = _flat_board_frame()
    img = pred.copy()
    img[80:160, 40:120] *= 0.6  # a shadow over squares and their edges
    cream = np.zeros(refl.shape, bool)
    cream[80:160, 190:270] = True
    img[cream] *= np.array([0.90, 0.88, 0.82])  # a cream surface over the same kind of area
    rgb = np.clip(img + noise, 0, 255).astype(np.uint8)
    cls, info = classify_pixels(rgb, refl, cov, BoardConfig())
    assert info["board_fit"] and info["shadow_level"] is not None
    sh = np.zeros_like(cream)
    sh[84:156, 44:116] = True
    assert np.isin(cls[sh], (BOARD, AMBIGUOUS)).mean() > 0.95
    import cv2

    white = cream & (cv2.erode(refl, np.ones((9, 9), np.uint8)) > 0.99)  # uniform paper (no print nearby)
    white[:84] = False
    white[156:] = False
    assert white.sum() > 200
    assert (cls[white] == DIFFERENT).mean() > 0.9


def test_shadow_hue_tells_a_cream_surface_from_the_paper_in_shadow():
    """A cream surface over white paper, as dark as the paper in the frame's shadow and within the
    shadow's tolerance in every channel but yellower (blue 10 % short), passes for the paper in shadow
    without the shadow's hue test and not with it; the shadow stays board, also when its light is
    bluer than the lit board's (the hue is measured from the shadows' own) (thin s4 f18: the mug's
    base over the paper in its own shadow)."""
    import cv2

    from nerfpose.labeling.board_method import AMBIGUOUS, BOARD, DIFFERENT, BoardConfig, classify_pixels

    refl, cov, pred, noise = _flat_board_frame()
    shadow = _box(refl.shape, 40, 200, 30, 150)  # over squares and their edges (sets the frame's level)
    cream = _box(refl.shape, 80, 160, 190, 270)
    white = cream & (cv2.erode(refl, np.ones((9, 9), np.uint8)) > 0.99)  # uniform paper (no print nearby)
    white[:84] = white[156:] = False
    assert white.sum() > 200
    inside = cv2.erode(shadow.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    rest = _board_away_from(cov, cream | shadow)
    for light in ([1.0, 1.0, 1.0], [0.96, 1.0, 1.05]):
        img = pred.copy()
        img[shadow] *= 0.6 * np.array(light)
        img[cream] *= 0.6 * np.array([1.03, 1.0, 0.90])
        rgb = np.clip(img + noise, 0, 255).astype(np.uint8)
        off, info = classify_pixels(rgb, refl, cov, BoardConfig(shadow_chroma=False))
        maps = {}
        on, _ = classify_pixels(rgb, refl, cov, BoardConfig(shadow_chroma=True), maps=maps)
        assert info["shadow_level"] is not None
        assert np.isin(off[white], (BOARD, AMBIGUOUS)).mean() > 0.9
        assert (on[white] == DIFFERENT).mean() > 0.9
        # ... and the gates that ask whether the object passes for a shadow still count it
        assert (maps["ambiguous_any_hue"][white] >= (off[white] == AMBIGUOUS)).mean() > 0.9
        assert (maps["ambiguous_any_hue"][white]).mean() > 0.5
        # (about AMBIGUOUS without the test: the outline of the refused cream is not the shadow's edge)
        assert (maps["ambiguous_any_hue"] != (off == AMBIGUOUS)).sum() < 0.02 * (off == AMBIGUOUS).sum()
        assert np.isin(on[inside], (BOARD, AMBIGUOUS)).mean() > 0.97
        assert (on[rest] == BOARD).mean() > 0.97


def test_shadow_gates_count_what_would_be_ambiguous_without_the_hue_test():
    """classify_pixels' map for the shadow gates (maps['ambiguous_any_hue']) is AMBIGUOUS as it would be
    without the shadows' hue test, specks included: 3 x 3 px tinted specks at the shadow's level over a
    black square, inside a navy object, are opened away from the board without the hue test (UNKNOWN,
    not AMBIGUOUS) and so are not counted (blob s1: counted, the specks flipped both gates and the
    blob's shadow stayed, boxes 5-10 px long in 9 of 40 frames)."""
    from nerfpose.labeling.board_method import AMBIGUOUS, DIFFERENT, UNKNOWN, BoardConfig, classify_pixels

    refl, cov, pred, noise = _flat_board_frame()
    shadow = _box(refl.shape, 40, 200, 30, 150)  # sets the frame's shadow level
    obj = _box(refl.shape, 66, 94, 227, 255)  # within a black square
    assert (refl[obj] < 0.01).all()
    specks = np.zeros_like(obj)
    for y in range(68, 90, 7):
        for x in range(229, 252, 7):
            specks[y:y + 3, x:x + 3] = True
    img = pred.copy()
    img[shadow] *= 0.6
    img[obj] = (4, 6, 62)  # navy, about as dark as the black print in shadow
    img[specks] = pred[specks] * 0.6 * np.array([1.3, 1.0, 0.7])
    rgb = np.clip(img + noise, 0, 255).astype(np.uint8)
    off, info = classify_pixels(rgb, refl, cov, BoardConfig(shadow_chroma=False))
    maps = {}
    on, _ = classify_pixels(rgb, refl, cov, BoardConfig(shadow_chroma=True), maps=maps)
    assert info["shadow_level"] is not None
    assert (off[specks] == UNKNOWN).mean() > 0.9  # at the shadow level, but no board around them
    assert (on[specks] == DIFFERENT).mean() > 0.9  # refused by the hue test
    assert not maps["ambiguous_any_hue"][specks].any()
    assert np.array_equal(maps["ambiguous_any_hue"], off == AMBIGUOUS)


def test_refine_off_model_cuts_a_bulge_against_the_wall():
    """Mask pixels over what is not modelled are decided by colour: the wall-coloured bulge goes, the
    object's own pixels stay; a mask checked everywhere is returned unchanged."""
    from nerfpose.labeling.board_method import BOARD, DIFFERENT, UNKNOWN, refine_off_model

    rng = np.random.default_rng(1)
    H, W = 120, 160
    img = np.empty((H, W, 3), np.float64)
    img[:] = (120, 122, 125)  # the wall
    img[60:] = (200, 200, 200)  # the board
    obj = np.zeros((H, W), bool)
    obj[30:100, 50:110] = True
    stripes = (np.arange(W)[None, :] // 6) % 2 == 0
    img[obj & stripes] = (30, 160, 60)
    img[obj & ~stripes] = (200, 60, 40)
    rgb = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    cls = np.full((H, W), BOARD, np.uint8)
    cls[:60] = UNKNOWN
    cls[obj & (np.arange(H)[:, None] >= 60)] = DIFFERENT
    mask = obj.copy()
    mask[12:30, 55:105] = True  # the hull's bulge above the object, against the wall
    out = refine_off_model(rgb, mask, cls, band_px=8.0)
    assert out[obj].mean() > 0.97
    assert out[12:30, 55:105].mean() < 0.1
    checked = np.full((H, W), DIFFERENT, np.uint8)
    assert np.array_equal(refine_off_model(rgb, mask, checked, band_px=8.0), mask)


def test_shadow_edge_is_board_not_a_line_of_differences():
    """A shadow with a soft (3 px) outline: without the shadow-edge test a thin line of DIFFERENT pixels
    rings it (the window test fails there); with it the outline is board, and a red surface touching
    the shadow (not a common darkening of the board) stays DIFFERENT."""
    import cv2

    from nerfpose.labeling.board_method import DIFFERENT, BoardConfig, classify_pixels

    refl, cov, pred, noise = _flat_board_frame(2)
    s = np.ones(refl.shape, np.float32)
    s[80:160, 80:180] = 0.55
    s = cv2.blur(s, (3, 3))  # partly shadowed pixels along the outline
    ring = np.zeros(refl.shape, bool)
    ring[76:164, 76:184] = True
    ring[84:156, 84:176] = False
    img = pred * s[..., None]
    off, _ = classify_pixels(np.clip(img + noise, 0, 255).astype(np.uint8), refl, cov,
                             BoardConfig(shadow_edges=False))
    assert (off[ring] == DIFFERENT).mean() > 0.02  # the line the edge test removes
    img[100:140, 180:215] = (150.0, 60.0, 60.0)  # a red surface touching the shadow's outline
    rgb = np.clip(img + noise, 0, 255).astype(np.uint8)
    on, _ = classify_pixels(rgb, refl, cov, BoardConfig())
    ring[:, 178:] = False
    assert (on[ring] == DIFFERENT).mean() < 0.005
    red_off = (classify_pixels(rgb, refl, cov, BoardConfig(shadow_edges=False))[0][100:140, 180:215] == DIFFERENT)
    red_on = on[100:140, 180:215] == DIFFERENT
    assert red_on.mean() > 0.9 and red_on.sum() >= red_off.sum() - 10


def test_intersect_hulls_on_same_and_other_grids():
    from nerfpose.labeling.hull import HullGrid, grid_centres, intersect_hulls

    def ball(centre, r, origin, vox, shape):
        p = grid_centres(np.asarray(origin, float), vox, shape)
        f = (np.linalg.norm(p - np.asarray(centre), axis=-1) - r).astype(np.float32)
        return HullGrid(f, np.asarray(origin, float), vox, np.full(shape, 5, np.int16))

    a = ball((0, 0, 0), 10.0, (-15, -15, -15), 0.5, (61, 61, 61))
    b = ball((8, 0, 0), 10.0, (-15, -15, -15), 0.5, (61, 61, 61))
    same = intersect_hulls(a, b)
    assert np.array_equal(same.field, np.maximum(a.field, b.field))
    r = 10.0  # two caps of height r - 4
    lens = 2 * np.pi * (r - 4) ** 2 * (3 * r - (r - 4)) / 3
    assert abs(same.volume_mm3() - lens) / lens < 0.05
    c = ball((8, 0, 0), 10.0, (-4, -13, -13), 0.7, (40, 38, 38))  # another grid, covering b's ball
    other = intersect_hulls(a, c)
    assert abs(other.volume_mm3() - lens) / lens < 0.05
    far = ball((40, 0, 0), 10.0, (28, -13, -13), 0.7, (36, 38, 38))  # disjoint: empty
    assert intersect_hulls(a, far).volume_mm3() == 0.0


def test_chroma_test_tells_dark_green_from_black_print():
    """A dark green surface within the lit-board tolerance of black print in every channel matches the
    board without the chroma test and not with it; the neutral board around stays board."""
    import cv2

    from nerfpose.labeling.board_method import BOARD, BoardConfig, classify_pixels

    refl, cov, pred, noise = _flat_board_frame(3)
    img = pred.copy()
    patch = _box(refl.shape, 80, 160, 110, 210)
    img[patch] += np.array([-8.0, 12.0, -6.0])  # black print (40) -> (32, 52, 34)
    rgb = np.clip(img + noise, 0, 255).astype(np.uint8)
    black = patch & (cv2.dilate(refl, np.ones((9, 9), np.uint8)) < 0.01)  # uniform black under the patch
    black[:84] = black[156:] = False
    assert black.sum() > 150
    off, _ = classify_pixels(rgb, refl, cov, BoardConfig(chroma_rel=0.0))
    on, _ = classify_pixels(rgb, refl, cov, BoardConfig())
    assert (off[black] == BOARD).mean() > 0.9
    assert (on[black] == BOARD).mean() < 0.1
    rest = _board_away_from(cov, patch)
    assert (on[rest] == BOARD).mean() > 0.97


def test_chroma_scale_is_the_window_spread_not_the_pixel_noise():
    """A cream surface on white paper, 9 grey levels short in blue, under pixel noise of sigma 7: the
    window mean of its hue residual is far outside the board's own spread of window means, though
    within two pixel sigmas (the old scale), so it is not taken for lit paper."""
    import cv2

    from nerfpose.labeling.board_method import BOARD, BoardConfig, classify_pixels

    refl, cov, pred, _ = _flat_board_frame()
    noise = np.random.default_rng(5).normal(0.0, 7.0, pred.shape)
    img = pred.copy()
    patch = _box(refl.shape, 90, 150, 130, 190)
    img[patch] += np.array([3.0, 3.0, -9.0])
    rgb = np.clip(img + noise, 0, 255).astype(np.uint8)
    white = patch & (cv2.erode(refl, np.ones((9, 9), np.uint8)) > 0.99)
    white[:94] = white[146:] = False
    assert white.sum() > 150
    loose, _ = classify_pixels(rgb, refl, cov, BoardConfig(chroma_sigmas=1e3))  # only chroma_rel
    on, _ = classify_pixels(rgb, refl, cov, BoardConfig())
    assert (loose[white] == BOARD).mean() > 0.5
    assert (on[white] == BOARD).mean() < 0.1
    rest = _board_away_from(cov, patch)
    assert (on[rest] == BOARD).mean() > 0.97


def test_photometric_fit_ignores_a_coloured_surface_that_matches_the_print():
    """A large dark green patch over black print, within the per-channel tolerance, must not pull
    the fitted offsets towards green: fitted per channel on its own, it does, and the neutral black
    print around the patch then looks tinted."""
    from nerfpose.labeling.board_method import fit_photometry

    refl, cov, pred, noise = _flat_board_frame(1)
    img = pred.copy()
    patch = _box(refl.shape, 70, 170, 30, 130)
    dark = patch & (refl < 0.1)
    img[dark] += np.array([-6.0, 10.0, -12.0])  # black print 40 -> (34, 50, 28)
    rgb = np.clip(img + noise, 0, 255).astype(np.uint8)
    flat = cov > 0.999
    ph = fit_photometry(rgb, refl, flat)
    A, C = ph.maps(320, 240)
    # the offset is the black print's level (40) in every channel, on the patch's side too
    assert np.abs(C[120, 80] - 40.0).max() < 2.5
    assert np.abs(C[120, 300] - 40.0).max() < 2.5


def test_reflectance_envelope_is_half_a_pixel():
    """Next to a sharp print edge the 3 x 3 min / max accepts any grey; the half-pixel envelope only
    the greys a half-pixel pose error gives; the board seen with a 0.3 px pose error stays board."""
    import cv2

    from nerfpose.capture.board import BoardSpec
    from nerfpose.labeling.board_method import (
        BOARD,
        BoardConfig,
        classify_pixels,
        predict_board,
        reflectance_envelope,
    )

    r = np.zeros((5, 6), np.float32)
    r[:, 3:] = 1.0
    lo, hi = reflectance_envelope(r, 0.5)
    assert hi[2, 2] == 0.5 and lo[2, 3] == 0.5 and hi[2, 1] == 0.0
    assert cv2.dilate(r, np.ones((3, 3), np.uint8))[2, 2] == 1.0

    refl, cov, pred, noise = _flat_board_frame(2)
    spec = BoardSpec()
    w, h = spec.size_mm
    K = np.array([[300.0, 0, 159.5 + 0.3], [0, 300.0, 119.5 - 0.2], [0, 0, 1]])  # 0.3 px off
    T = look_at(np.array([w / 2 + 5.0, h / 2 + 3.0, -300.0]), np.array([w / 2, h / 2, 0.0]), up=np.array([0, -1.0, 0]))
    r_true, _ = predict_board(spec, K, T, 320, 240)
    img = 40.0 + 180.0 * np.repeat(r_true[..., None], 3, axis=-1)
    grey = _box(refl.shape, 90, 150, 130, 190)
    edge = grey & (cv2.dilate(refl, np.ones((3, 3), np.uint8)) - cv2.erode(refl, np.ones((3, 3), np.uint8)) > 0.9)
    img[grey] = 175.0  # a light grey surface over the print (reflectance 0.75)
    rgb = np.clip(img + noise, 0, 255).astype(np.uint8)
    assert edge.sum() > 200
    whole, _ = classify_pixels(rgb, refl, cov, BoardConfig(edge_tolerance_px=1.0))
    half, _ = classify_pixels(rgb, refl, cov, BoardConfig())
    # the whole pixel accepts it on both sides of every edge; half a pixel, on the white side only
    assert (whole[edge] == BOARD).mean() > 0.9
    assert (half[edge] == BOARD).mean() < 0.65
    # the board around, 0.3 px off, stays board but for the markers' 2 px cells (whole pixel: 98 %)
    rest = _board_away_from(cov, grey)
    assert (half[rest] == BOARD).mean() > 0.95


def test_close_candidate_keeps_the_print_seen_through_a_hole_open():
    """The board seen through a handle (both print tones, explained as board) stays open; a region of
    the same shape that matches only the white tone (cream on paper) and a bite are closed."""
    from nerfpose.labeling.board_method import close_candidate

    H, W = 80, 120
    yy, xx = np.mgrid[0:H, 0:W]
    dark = ((xx // 8 + yy // 8) % 2 == 0)
    flat = np.ones((H, W), bool)
    flat[:, ::8] = False  # the print's edges
    flat[::8, :] = False
    ring = ((yy - 40) ** 2 + (xx - 40) ** 2 <= 16 ** 2) & ((yy - 40) ** 2 + (xx - 40) ** 2 > 9 ** 2)
    body = (xx >= 60) & (xx < 100) & (yy >= 15) & (yy < 65)
    inside = (yy - 40) ** 2 + (xx - 40) ** 2 <= 9 ** 2
    cand = ring | body
    cand[38:42, 90:100] = False  # a bite into the body from its side
    cand[38:42, 60:64] = False  # another, reaching the board around: closed
    maps = {"print_dark": flat & dark, "print_light": flat & ~dark, "explained": ~cand}
    plain = close_candidate(cand, 21)
    assert plain[inside].all() and plain[40, 95]
    out = close_candidate(cand, 21, print_maps=maps)
    assert not out[inside].any()  # the hole stays open
    assert out[40, 95] and out[40, 62]  # the bites are closed
    # only the white tone explained in the hole: a surface matching paper by chance, closed
    cream = dict(maps, explained=~cand & ~(inside & dark))
    assert close_candidate(cand, 21, print_maps=cream)[inside].all()


def test_photometric_fit_under_a_highlight_with_clipped_paper():
    """A light that brightens one side of the sheet (black print 40 -> 56, the paper clipped at 255
    there), with a dark object and its shadow: the fitted black level follows the highlight. Started
    from the least-squares fit of every sample (the old fit), the object bends it (black print 8.6
    grey levels off at the 95th percentile); fitted on the clipped paper too, the noise estimate
    grows (2.9 against 2.0)."""
    import cv2

    from nerfpose.labeling.board_method import fit_photometry

    refl, cov, _, noise = _flat_board_frame(4)
    H, W = refl.shape
    u = np.linspace(0.0, 1.0, W)[None, :] * np.ones((H, 1))
    gain = 1.0 + 0.4 * u ** 2  # the highlight on the right
    img = np.repeat(((40.0 + 180.0 * refl) * gain)[..., None], 3, axis=-1)  # before the camera clips
    obj = _box(refl.shape, 80, 160, 100, 170)
    img[obj] = 18.0  # a dark object
    shadow = _box(refl.shape, 80, 160, 170, 215)
    img[shadow] *= 0.55
    rgb = np.clip(img + noise, 0, 255).astype(np.uint8)
    k3 = np.ones((3, 3), np.uint8)
    flat = (cv2.erode((cov > 0.999).astype(np.uint8), k3) > 0) \
        & (cv2.dilate(refl, k3) - cv2.erode(refl, k3) < 0.05)
    ph = fit_photometry(rgb, refl, flat)
    A, C = ph.maps(W, H)
    black = (cov > 0.999) & ~obj & ~shadow & (refl < 0.01)
    assert np.percentile(np.abs(C.mean(-1) - 40.0 * gain)[black], 95) < 2.0
    assert ph.sigma.max() < 2.5  # the noise (1.5 and the 8-bit rounding), not a misfit
    assert fit_photometry(rgb, refl, flat, saturation=None).sigma.max() > 2.5


def test_shadow_level_from_other_frames_when_the_frame_sees_too_little():
    """A frame whose only pattern-matching shadow is a small penumbra (darkening 0.35 to 0.9) measures
    its shadow level on a few pixels (0.36 on 66): a dark surface over a black square at 0.35 is then a
    possible shadow and a true shadow at 0.5 is not. With the level of the other frames (0.5) the
    surface is not, and the shadow is."""
    import cv2

    from nerfpose.labeling.board_method import AMBIGUOUS, BoardConfig, classify_pixels, shadow_priors

    refl, cov, pred, noise = _flat_board_frame(6)
    s = np.ones(refl.shape, np.float32)
    pen = _box(refl.shape, 20, 60, 20, 60)
    s[pen] = np.linspace(0.35, 0.9, 40)[None, :].repeat(40, 0).ravel()  # a gradient of darkening
    black = (cv2.dilate(refl, np.ones((15, 15), np.uint8)) < 0.01) & (cov > 0.999)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(black.astype(np.uint8))
    big = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] > 60 and not pen[lab == k].any()]
    assert len(big) >= 2
    dark_patch, true_shadow = lab == big[0], lab == big[1]
    s[dark_patch] = 0.35
    s[true_shadow] = 0.5  # 20 against the print's 40: not lit board
    rgb = np.clip(pred * s[..., None] + noise, 0, 255).astype(np.uint8)
    cfg = BoardConfig()
    own, info = classify_pixels(rgb, refl, cov, cfg)
    assert info["shadow_level_from"] == "frame" and info["shadow_own"][2] < cfg.shadow_min_ref_px
    assert (own[dark_patch] == AMBIGUOUS).mean() > 0.8  # the frame's own level takes it for a shadow
    assert (own[true_shadow] == AMBIGUOUS).mean() < 0.1  # and not the shadow
    others = {0: {"board_fit": True, "shadow_own": [0.5, 0.03, 900]},
              2: {"board_fit": True, "shadow_own": [0.52, 0.04, 400]}}
    prior = shadow_priors([0, 1, 2], {**others, 1: dict(info)}, cfg)
    assert list(prior) == [1] and abs(prior[1][0] - 0.51) < 1e-6 and abs(prior[1][1] - 0.035) < 1e-6
    fixed, info2 = classify_pixels(rgb, refl, cov, cfg, shadow_prior=prior[1])
    assert info2["shadow_level_from"] == "prior"
    # the window mixes 0.35 and 1 at the patch's outline
    core = cv2.erode(dark_patch.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    assert core.sum() > 30 and (fixed[core] == AMBIGUOUS).mean() < 0.05
    assert (fixed[true_shadow] == AMBIGUOUS).mean() > 0.8


def test_trim_removes_sure_board_at_any_depth():
    """Board known not to be the object's (a shadow, when nothing in the object looks like one),
    reaching the hull's outline, is trimmed however deep it reaches (the hull overshooting where no
    view carves it); other board-like pixels stay beyond the band."""
    from nerfpose.labeling.board_method import trim_to_board

    proj = _box((60, 60), 10, 50, 10, 50)
    board = _box(proj.shape, 30, 50, 10, 50)  # the lower half of the hull shows the board
    sure = _box(proj.shape, 30, 50, 10, 30)  # its left part is known to be shadow
    band = trim_to_board(proj, board, band_px=6.0)
    assert band[40, 20] and band[40, 40] and not band[47, 20]  # only the band went
    out = trim_to_board(proj, board, band_px=6.0, sure_px=sure)
    assert not out[40, 20] and not out[32, 20]  # the sure board, 18 px deep, went too
    assert out[40, 40] and out[20, 20]  # the rest stays
    islet = _box(proj.shape, 20, 28, 20, 28)  # sure board enclosed by object pixels: not reached
    assert trim_to_board(proj, islet, band_px=6.0, sure_px=islet)[24, 24]


def test_object_shadow_like_counts_the_deep_interior_only():
    """The fraction of AMBIGUOUS pixels deep inside the silhouettes, over the sheet, pooled."""
    from nerfpose.labeling.board_method import object_shadow_like

    sil = {0: _box((80, 80), 10, 70, 10, 70), 1: np.zeros((80, 80), bool)}
    sheets = {0: np.ones((80, 80), bool), 1: np.ones((80, 80), bool)}
    amb = {0: _box((80, 80), 10, 70, 10, 14), 1: np.ones((80, 80), bool)}  # a shadow along the outline
    assert object_shadow_like(sil, amb, sheets, 12.0) == 0.0
    amb[0] = amb[0] | _box((80, 80), 30, 40, 30, 40)  # a dark patch in the middle of the object
    inner = (70 - 10 - 2 * 12) ** 2  # about: the disc distance is within one pixel of the box's
    assert abs(object_shadow_like(sil, amb, sheets, 12.0) - 100 / inner) < 0.02
    sheets[0] = _box((80, 80), 0, 40, 0, 80)
    assert object_shadow_like(sil, amb, sheets, 12.0) > 100 / inner  # off the sheet: not counted
    assert object_shadow_like({0: np.zeros((80, 80), bool)}, amb, sheets, 12.0) == 0.0


def _disc_coverage(shape, cy: float, cx: float, r: float, ss: int = 8) -> np.ndarray:
    """(H, W) float fraction of each pixel inside the disc (centre, radius px), ``ss`` x ``ss`` samples."""
    H, W = shape
    o = (np.arange(ss) + 0.5) / ss - 0.5
    ys = np.arange(H)[:, None, None, None] + o[None, None, :, None]
    xs = np.arange(W)[None, :, None, None] + o[None, None, None, :]
    return (((ys - cy) ** 2 + (xs - cx) ** 2) <= r * r).mean(axis=(2, 3))


def test_edge_coverage_drops_the_outline_pixels_the_object_covers_less_than_half():
    """A disc on lit and on shadowed board, anti-aliased like a camera image: the mask of every pixel
    that differs from the board at all reaches half a pixel to a pixel too far (the box 2 px too
    large); the coverage test keeps the pixels covered at least about half."""
    from nerfpose.labeling.board_method import refine_edge_coverage
    from nerfpose.labeling.scene import mask_box
    from nerfpose.metrics import mask_iou

    shape = (80, 120)
    rng = np.random.default_rng(0)
    pred = np.full(shape + (3,), 215.0, np.float32)
    pred[:, 60:] = 40.0  # the right half of the board is black print
    shade = np.ones(shape, np.float32)
    shade[40:] = 0.55  # its lower half in shadow
    obj = np.array([40.0, 150.0, 90.0], np.float32)
    for cy, cx in ((30.3, 30.6), (52.7, 88.2)):
        cov = _disc_coverage(shape, cy, cx, 14.4)
        img = cov[..., None] * obj + (1 - cov[..., None]) * pred * shade[..., None]
        img = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
        loose = cov > 0.05  # any pixel that differs from the board
        truth = cov >= 0.5
        board_px = ~loose
        out = refine_edge_coverage(img, loose, pred, board_px)
        assert (loose & (cov < 0.35)).sum() > 20
        assert (out & (cov < 0.35)).sum() <= 2 and not (cov[loose & ~out] >= 0.65).any()
        assert np.abs(np.subtract(mask_box(out), mask_box(truth))).max() <= 1
        assert mask_iou(out, truth) > mask_iou(loose, truth) + 0.03
        assert mask_iou(out, truth) > 0.97
    # no contrast between object and board: nothing to tell, the mask stays
    img = pred.astype(np.uint8)
    assert np.array_equal(refine_edge_coverage(img, loose, pred, board_px), loose)


def test_outline_line_neither_votes_nor_bridges_the_closing():
    """A line of DIFFERENT pixels along the sheet's outline, touching the object's silhouette: it
    becomes UNKNOWN, and with the band left out of the closing no wedge joins the object to it."""
    from nerfpose.labeling.board_method import BOARD, DIFFERENT, UNKNOWN, close_candidate, quiet_outline

    shape = (90, 120)
    cls = np.full(shape, BOARD, np.uint8)
    cls[20:70, 30:60] = DIFFERENT  # the object, its lower part beyond the sheet's outline at row 60
    outline = _box(shape, 60, 61, 0, 120)
    cls[58:63] = np.where(cls[58:63] == BOARD, DIFFERENT, cls[58:63])  # the line, 2 px either side
    cls[61:] = np.where(cls[61:] == BOARD, UNKNOWN, cls[61:])  # the table, not modelled here
    plain = close_candidate(cls != BOARD, 21)
    assert plain[56, 62] and plain[57, 66]  # the closing fills the corner between object and line
    c2 = cls.copy()
    band = quiet_outline(c2, outline, 2)
    assert band[58:63].all() and not band[57].any() and not band[63].any()
    assert (c2[58:63, 60:] == UNKNOWN).all() and (c2[20:58, 30:60] == DIFFERENT).all()
    out = close_candidate(c2 != BOARD, 21, exclude=band)
    assert not out[56, 62] and not out[57, 66] and out[20:58, 30:60].all()
    assert not quiet_outline(c2.copy(), np.zeros(shape, bool), 2).any()


def test_table_that_matches_its_prediction_is_trimmed_at_any_depth():
    """The hull overshoots the object by 15 px, into the table behind it (the cap above a mug's rim
    in a low view) and, lower down, onto the sheet: the table that the other views predict is
    trimmed however deep, board-like pixels on the sheet only within the band."""
    from nerfpose.labeling.board_method import BOARD, DIFFERENT, UNKNOWN, table_sure_board, trim_to_board

    shape = (100, 100)
    obj = _box(shape, 30, 90, 30, 70)
    proj = _box(shape, 15, 90, 15, 70)  # 15 px too high and too far left
    sheet = _box(shape, 50, 100, 0, 100)  # the sheet below row 50, the table above
    pred_ok = ~sheet
    table_cls = np.where(pred_ok, BOARD, UNKNOWN).astype(np.uint8)
    table_cls[obj] = DIFFERENT
    table_cls[0:5] = UNKNOWN  # the wall
    board = ~obj  # both the table and the sheet look like board around the object
    sure = table_sure_board(table_cls, pred_ok, sheet)
    assert sure[20, 50] and not sure[60, 20] and not sure[2, 50] and not sure[40, 50]
    old = trim_to_board(proj, board, band_px=6.0)
    assert old[25, 50] and old[60, 25]  # beyond the band: kept
    new = trim_to_board(proj, board, band_px=6.0, sure_px=sure)
    assert not new[16, 50] and not new[25, 50] and not new[40, 20]  # the table: gone at any depth
    assert new[60, 25] and not new[60, 17]  # on the sheet, only the band
    assert new[obj].all()


def test_spurs_in_the_hulls_overshoot_go_thin_parts_of_the_hull_stay():
    """What the trim leaves of the hull's overshoot below the object, a line 1-2 px wide along a
    print edge in its shadow, goes; a thin part of the object (a wire 3 px wide, thin in the hull
    too) stays, and so does the body."""
    from nerfpose.labeling.board_method import drop_spurs

    shape = (100, 100)
    body = _box(shape, 20, 60, 20, 70)
    proj = _box(shape, 20, 72, 18, 72)  # the hull, 12 px too low
    spur = _box(shape, 60, 69, 40, 42)  # 2 px wide, 9 px long
    wire = _box(shape, 35, 38, 70, 95)  # 3 px wide, the hull about as thin around it
    proj = proj | _box(shape, 35, 39, 70, 96)
    mask = body | spur | wire
    out = drop_spurs(mask, proj, 5)
    assert not out[62:69].any() and out[spur].sum() <= 2  # (the opening keeps where it meets the body)
    assert out[wire].all() and out[body].sum() >= body.sum() - 8  # (the opening rounds the corners)
    assert np.array_equal(drop_spurs(mask, proj, 1), mask)


def test_board_on_the_print_pattern_is_trimmed_at_any_depth():
    """The hull overshoots the object by 14 px (the board under an overhang): the board on the
    pattern (a print edge in its window) is trimmed however deep; a bite in one uniform tone beyond
    the band (object surface that matches the paper) stays."""
    from nerfpose.labeling.board_method import print_sure_board, trim_to_board

    shape = (80, 120)
    refl = np.ones(shape, np.float32)
    refl[:, 60:] = 0.0  # paper on the left, a black square on the right, their edge at x = 60
    refl[:, 58:64] = np.where((np.arange(80) // 4 % 2 == 0)[:, None], 1.0, 0.0)  # a comb of print edges
    cov = np.ones(shape, np.float32)
    cov[:, :3] = 0.5  # the sheet's outline: not on the sheet
    obj = _box(shape, 10, 50, 20, 100)
    proj = _box(shape, 10, 64, 20, 100)  # 14 px too low
    board = ~obj
    sure = print_sure_board(refl, cov, board, board, 5)
    assert sure[55:64, 57:65].any() and not sure[55:64, 20:50].any() and not sure[:, :3].any()
    old = trim_to_board(proj, board, band_px=6.0)
    assert old[52, 60] and old[52, 30]  # beyond the band: kept
    new = trim_to_board(proj, board, band_px=6.0, sure_px=sure)
    assert not new[52:64, 59:62].any()  # the pattern: gone at any depth (its window reproduced)
    assert new[52, 30] and new[52, 90] and new[obj].all()  # one tone only: the band's rule
    # a cream surface passes for the lit board on the print's edges only (the half-pixel tolerance
    # takes any grey there): its window does not reproduce the pattern, nothing of it is sure
    edges = np.zeros(shape, bool)
    edges[:, 1:] = refl[:, 1:] != refl[:, :-1]
    edges[1:] |= refl[1:] != refl[:-1]
    board2 = ~obj | (obj & edges)
    sure2 = print_sure_board(refl, cov, board2, board2, 5)
    assert (obj & edges).sum() > 50 and not sure2[obj].any()
    hull = obj | _box(shape, 50, 64, 20, 100)
    assert np.array_equal(trim_to_board(hull, board2, 6.0, sure2)[obj], trim_to_board(hull, board2, 6.0)[obj])


def test_retrim_removes_the_lit_board_the_first_band_did_not_reach():
    """The hull overshoots 13 px onto lit black print beside the object: the first trim (a 6 px
    band) leaves 7 px of it; the trims that follow, from the new outline, remove it. Shadow-like
    pixels (not explained as lit or shadowed board: a dark surface over the black print) stay."""
    from nerfpose.labeling.board_method import retrim_explained, trim_to_board

    shape = (80, 100)
    obj = _box(shape, 10, 70, 30, 80)
    proj = _box(shape, 10, 70, 17, 80)  # 13 px too far left
    board = ~obj
    first = trim_to_board(proj, board, band_px=6.0)
    assert not first[40, 17:23].any() and first[40, 23:30].all()  # 7 px of the board stay
    out = retrim_explained(first, board, 6.0, 3)
    assert not out[:, :30].any() and out[obj].all()
    # the same overshoot made of ambiguous pixels (not in the explained map): only the first band goes
    amb = _box(shape, 10, 70, 17, 30)
    out2 = retrim_explained(first, board & ~amb, 6.0, 3)
    assert np.array_equal(out2, first)
    assert np.array_equal(retrim_explained(first, board, 6.0, 0), first)


def test_peel_removes_the_shadowed_paper_along_the_contact():
    """Below an object a 3 px strip of paper in shadow (the frame's shadow level), then the lit
    paper; the mask holds the strip (the windowed shadow test fails next to the object). The peel
    removes it, pixel by pixel; the object (a colour that is not the paper's), the pixel mixing
    object and shadow, and the black print (not usable) stay; without a shadow level nothing goes."""
    from nerfpose.labeling.board_method import BoardConfig, peel_board_outline

    shape = (60, 80)
    rng = np.random.default_rng(0)
    A = np.full(shape + (3,), 200.0, np.float32)
    C = np.full(shape + (3,), 20.0, np.float32)
    refl = np.ones(shape, np.float32)
    refl[:, 60:] = 0.0  # black print on the right
    pred = A * refl[..., None] + C
    level = 0.57 * 200.0  # the shadow level: s * A
    img = pred.copy()
    obj = _box(shape, 10, 40, 10, 70)
    img[obj] = (90.0, 40.0, 160.0)
    strip = _box(shape, 40, 43, 10, 70)
    img[strip] = 0.57 * pred[strip]
    img[40, 10:70] = 0.5 * img[40, 10:70] + 0.5 * np.array([90.0, 40.0, 160.0])  # the first row mixes
    img = np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)
    mask = obj | strip
    usable = refl >= 0.5
    out, peeled = peel_board_outline(img, mask, pred, A, np.full(3, 1.5), level, usable, BoardConfig(), 3)
    assert not out[41:43, 10:60].any() and peeled[41:43, 10:60].all()  # the shadowed paper: gone
    assert out[40, 10:70].all()  # the mixed row: left to the coverage test
    assert out[obj].all() and out[41:43, 60:70].all()  # the object, and the strip on the black print
    same, none = peel_board_outline(img, mask, pred, A, np.full(3, 1.5), None, usable, BoardConfig(), 3)
    assert np.array_equal(same, mask) and not none.any()



def test_unlike_shadow_peel_takes_the_shadowed_print_a_dark_object_stands_in():
    """A dark object (grey 20) over the black print (lit 58, at the shadow level 31) with a 4 px strip
    of the print in shadow below it, in the mask, on a tone the peel's own shadow test may not use
    (gated). The strip goes: it is the shadowed print, neutral, and unlike the object's mean inside.
    What stays: the object; a strip of the same brightness in navy (not neutral); a strip below a
    part of the object as grey as the shadowed print (not unlike it); the strip off the gated tone
    (``gated`` False); nothing goes without a shadow level or with the peel off."""
    from nerfpose.labeling.board_method import BoardConfig, peel_unlike_shadow

    shape = (70, 120)
    rng = np.random.default_rng(0)
    A = np.full(shape + (3,), 200.0, np.float32)
    C = np.full(shape + (3,), 58.0, np.float32)
    pred = C.copy()  # the black print everywhere (reflectance 0)
    level = 0.535 * 200.0  # shadow factor 0.535: the print in shadow at 31
    s = level / 200.0
    img = pred.copy()
    obj = _box(shape, 10, 40, 5, 115)
    img[obj] = 20.0
    img[20:40, 55:90] = 31.0  # a part of the object as grey as the shadowed print
    strip = _box(shape, 40, 44, 5, 115)
    img[strip] = s * pred[strip]
    img[40:44, 30:50] = (24.0, 28.0, 42.0)  # navy: as dark, not neutral
    img = np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)
    mask = obj | strip
    gated = np.ones(shape, bool)
    gated[:, 95:] = False
    cfg = BoardConfig()
    sigma = np.full(3, 1.5)
    out, peeled = peel_unlike_shadow(img, mask, pred, A, sigma, level, gated, cfg, 4)
    gone = np.zeros(shape, bool)
    gone[40:44, 8:28] = True
    # the shadowed print: gone (its outer rows all, its row against the object, compared with a mean
    # it is itself half of at first, but for a few noisy pixels)
    assert not out[42:44][gone[42:44]].any() and peeled[42:44][gone[42:44]].all()
    assert out[gone].mean() < 0.15
    assert out[obj].all()  # the object stays, its grey part too
    assert out[40:44, 32:48].all()  # navy: not neutral
    assert out[40:44, 62:83].all()  # below the grey part: not unlike the object there
    assert out[40:44, 97:113].all()  # off the gated tone
    assert np.array_equal(peel_unlike_shadow(img, mask, pred, A, sigma, None, gated, cfg, 4)[0], mask)
    assert np.array_equal(peel_unlike_shadow(img, mask, pred, A, sigma, level, gated, cfg, 0)[0], mask)

def test_object_print_likeness_per_tone_from_the_deep_interior():
    """A cream object that passes for the lit paper over 0.6 of its deep interior on the
    paper, for nothing on the black print; the pixels near the outline do not count."""
    from nerfpose.labeling.board_method import object_print_likeness

    shape = (100, 100)
    sil = _box(shape, 10, 90, 10, 90)
    dark = np.zeros(shape, bool)
    dark[:, 50:] = True
    light = ~dark
    looks = np.zeros(shape, bool)
    looks[30:70, 30:50] = True  # 800 px deep inside, on the paper (of about 52 x 26 there)
    looks[10:14, 50:90] = True  # along the outline on the black print: not deep
    f_dark, f_light = object_print_likeness({1: sil}, {1: (dark, light)}, {1: looks}, 14.0)
    assert f_dark == 0.0
    assert 0.55 < f_light < 0.65
    assert object_print_likeness({1: np.zeros(shape, bool)}, {1: (dark, light)}, {1: looks}, 14.0) == (0.0, 0.0)


def test_colour_peel_removes_background_strips_and_keeps_the_object():
    """A strip of shadowed board 3 px wide along the object's bottom and a sliver of table 2 px high
    above it (both in the mask, both the colour of the background next to them) go; the object stays
    whole, its textured interior, its apex and a thin part of its own colour included; a strip of the
    object's own colour (the object is larger than the background says) stays."""
    from nerfpose.labeling.board_method import peel_colour_strips

    rng = np.random.default_rng(0)
    shape = (90, 120)
    img = np.zeros(shape + (3,), np.uint8)
    img[:45] = (150, 100, 60)  # the table above
    img[45:] = (200, 200, 200)  # the paper below
    img[62:70] = (90, 90, 90)  # its shadow under the object
    body = _box(shape, 30, 62, 30, 90)
    rows = np.arange(shape[0])[:, None]
    cols = np.arange(shape[1])[None, :]
    apex = (rows >= 20) & (rows < 30) & (np.abs(cols - 60) <= (rows - 20))  # a triangle on top
    wire = _box(shape, 40, 55, 90, 93)  # a thin part, 3 px wide
    obj = body | apex | wire
    tex = rng.integers(0, 2, shape).astype(bool)
    img[obj] = np.where(tex[obj, None], (30, 60, 200), (40, 160, 60)).astype(np.uint8)
    img = np.clip(img.astype(np.int16) + rng.integers(-3, 4, img.shape), 0, 255).astype(np.uint8)
    shadow_strip = _box(shape, 62, 65, 32, 88)
    table_sliver = _box(shape, 28, 30, 32, 48) & ~obj  # on the body's top, left of the apex
    mask = obj | shadow_strip | table_sliver
    out = peel_colour_strips(img, mask, layers=5)
    assert out[obj].all()
    assert not out[shadow_strip].any() and not out[table_sliver].any()
    assert np.array_equal(peel_colour_strips(img, mask, layers=0), mask)
    # the object's colour beyond its outline is the object's, not a background strip
    img2 = img.copy()
    img2[shadow_strip] = img[58:61, 32:88].reshape(-1, 3)[: int(shadow_strip.sum())]
    out2 = peel_colour_strips(img2, obj | shadow_strip, layers=5)
    assert out2[shadow_strip].sum() >= 0.9 * shadow_strip.sum()


def test_wide_peel_takes_a_strip_that_is_its_own_reference_at_the_first_gap():
    """Box s1 f0's left edge: 3 columns of the black print in the box's shadow, beside its red face,
    are in the mask. At the first peel's 2 px gap the strip's own inner columns are the object's
    reference, so it stays; the wide peel's references lie 4 px away on both sides (the print left of
    it, the red face right of it) and it goes. The face stays whole, and so does a red tab 3 px wide
    (a thin part, of the face's colour)."""
    from nerfpose.labeling.board_method import BoardConfig, peel_colour_strips

    rng = np.random.default_rng(3)
    shape = (70, 90)
    img = np.full(shape + (3,), 36, np.uint8)  # the black print in shadow
    face = _box(shape, 10, 60, 30, 70)
    tab = _box(shape, 30, 40, 70, 73)
    img[face | tab] = np.clip(np.array([115, 34, 26]) + rng.integers(-3, 4, (int((face | tab).sum()), 3)), 0, 255)
    strip = _box(shape, 20, 50, 27, 30)
    img[strip] = 32  # the shadow a little deeper next to the box
    mask = face | tab | strip
    cfg = BoardConfig()
    first = peel_colour_strips(img, mask, cfg.colour_peel_layers, cfg.colour_peel_radius_px,
                               cfg.colour_peel_inner_px, 2, cfg.colour_peel_ratio, cfg.colour_peel_max_dist,
                               hue_weight=cfg.colour_peel_hue_weight)
    assert first[strip].sum() >= 0.9 * strip.sum()
    wide = peel_colour_strips(img, first, cfg.wide_peel_layers, cfg.wide_peel_radius_px, cfg.wide_peel_inner_px,
                              int(cfg.wide_peel_gap_px), cfg.wide_peel_ratio, cfg.wide_peel_max_dist,
                              hue_weight=cfg.colour_peel_hue_weight)
    assert not wide[strip].any()
    assert np.array_equal(wide, face | tab)


def test_colour_gate_trims_board_in_colours_the_object_does_not_show():
    """The hull overshoots 10 px onto the white paper left of a red object with a cream rim 3 px wide;
    the rim passes for the paper where it lies over it (BOARD there) and stands out over the black
    print (DIFFERENT). The paper's white is no colour the object shows: that board goes at any depth,
    the first band's 6 px and the 4 px beyond; the cream rim (the object's: seen DIFFERENT elsewhere
    in the frame) stays beyond the band, and the red body."""
    from nerfpose.labeling.board_method import BOARD, DIFFERENT, object_colour_likeness, trim_to_board

    rng = np.random.default_rng(0)
    shape = (80, 120)
    cols = np.arange(shape[1])[None, :]
    img = np.zeros(shape + (3,), np.uint8)
    img[:, :60] = (235, 235, 235)  # the paper on the left
    img[:, 60:] = (40, 40, 40)  # the black print on the right
    obj = _box(shape, 15, 65, 30, 90)
    rim = obj & ~_box(shape, 18, 62, 33, 87)
    img[obj] = (180, 40, 30)
    img[rim] = (250, 235, 200)  # cream: 15-35 grey levels from the paper's white per channel
    img = np.clip(img.astype(np.int16) + rng.integers(-2, 3, img.shape), 0, 255).astype(np.uint8)
    sil = _box(shape, 15, 65, 20, 90)  # the hull's silhouette: 10 px too far left
    board = ~obj | (rim & (cols < 60))  # the rim over the paper passes for it
    cls = np.where(board, BOARD, DIFFERENT).astype(np.uint8)
    like = object_colour_likeness(img, sil, cls, deep_px=14.0)
    assert like[obj].all()  # the body and the whole rim, over the paper too
    assert not like[~obj].any()  # the paper and the black print
    first = trim_to_board(sil, board, band_px=6.0)
    assert not first[22:58, 20:26].any() and first[22:58, 27:30].all()  # 4 px of paper beyond the band
    out = trim_to_board(sil, board, band_px=6.0, sure_px=board & ~like)
    assert not out[:, :30].any()  # the paper, at any depth
    assert out[22:58, 30:33].all() and out[obj & ~rim].all()  # the rim beyond the band, the body
    # an object of the paper's own colour gives no such licence
    img2 = img.copy()
    img2[obj & ~rim] = (235, 235, 235)
    assert object_colour_likeness(img2, sil, cls, deep_px=14.0)[40, 22]
    assert not object_colour_likeness(img, np.zeros(shape, bool), cls, deep_px=14.0).any()


def test_colour_peel_takes_a_thick_textured_strip_in_a_colour_the_object_does_not_show():
    """A strip of wood grain 4 px thick above the object, in the mask: its own deep pixels are its
    reference and its texture is beyond ``max_dist``, so the plain peel keeps it; told which colours
    the object does not show, the peel takes it. The object, a pale face of the wood's brightness
    included, stays whole."""
    from nerfpose.labeling.board_method import DIFFERENT, object_colour_likeness, peel_colour_strips

    rng = np.random.default_rng(1)
    shape = (90, 120)
    rows = np.arange(shape[0])[:, None]
    cols = np.arange(shape[1])[None, :]
    grain = 0.5 + 0.5 * np.sin(cols / 2.3 + 3.0 * np.sin(rows / 5.0))
    img = np.zeros(shape + (3,), np.uint8)
    wood = np.stack([120 + 90 * grain, 75 + 55 * grain, 40 + 25 * grain], -1)
    img[:] = np.clip(wood + rng.normal(0, 6, wood.shape), 0, 255).astype(np.uint8)
    obj = _box(shape, 40, 80, 20, 100)
    img[obj] = (40, 150, 70)
    face = _box(shape, 40, 80, 60, 100)
    img[face] = (170, 170, 180)
    strip = _box(shape, 36, 40, 22, 98)
    mask = obj | strip
    assert peel_colour_strips(img, mask, layers=5)[strip].sum() > 0.5 * strip.sum()
    cls = np.full(shape, DIFFERENT, np.uint8)
    alien = ~object_colour_likeness(img, mask, cls, deep_px=14.0)
    out = peel_colour_strips(img, mask, layers=5, alien=alien)
    assert not out[strip].any()
    assert out[obj].all()


def test_off_model_grabcut_does_not_depend_on_what_ran_before():
    """OpenCV's grabCut seeds its colour models from OpenCV's global RNG: reseeded before each call, the
    mask of a frame is the same whatever state that RNG was left in (unseeded, a few pixels differ)."""
    import cv2

    from nerfpose.labeling.board_method import BOARD, DIFFERENT, UNKNOWN, refine_off_model

    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (80, 100, 3)).astype(np.uint8)
    mask = _box((80, 100), 20, 60, 25, 75)
    cls = np.full((80, 100), BOARD, np.uint8)
    cls[mask] = DIFFERENT
    cls[20:35, 25:75] = UNKNOWN
    outs = []
    for s in range(8):
        cv2.setRNGSeed(s)  # whatever ran before left the RNG in this state (unseeded: seed 3 differs)
        outs.append(refine_off_model(img, mask, cls, 10.0))
    assert all(np.array_equal(outs[0], o) for o in outs)


def _sphere_views(n, W, H, K, centre, radius, seed=0):
    """Cameras (n, 4, 4) on a spiral around a sphere above the board (z < 0) and its exact masks."""
    rng = np.random.default_rng(seed)
    Ts, masks = [], []
    us, vs = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    d = np.stack([(us - K[0, 2]) / K[0, 0], (vs - K[1, 2]) / K[1, 1], np.ones_like(us)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    for k in range(n):
        az = 4 * np.pi * k / n + rng.uniform(-0.1, 0.1)
        el = 0.4 + 0.8 * k / n
        eye = centre + 300.0 * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), -np.sin(el)])
        T = look_at(eye, centre, up=np.array([0, 0, -1.0]))
        c = T[:3, :3] @ centre + T[:3, 3]
        along = d @ c
        Ts.append(T)
        masks.append((c @ c) - along ** 2 <= radius ** 2)
    return np.stack(Ts), masks


def test_consensus_cuts_what_one_frame_overshoots_and_keeps_the_rest():
    """A strip one mask takes beyond the object (paper, shadow) lies outside what the other frames allow;
    a bite out of another mask carves nobody; the true silhouettes stay inside what is allowed."""
    from nerfpose.labeling.board_method import consensus_hull

    W, H = 160, 120
    K = np.array([[220.0, 0, 79.5], [0, 220.0, 59.5], [0, 0, 1]])
    centre, radius = np.array([100.0, 80.0, -40.0]), 40.0
    T, true = _sphere_views(24, W, H, K, centre, radius)
    masks = {i: m.copy() for i, m in enumerate(true)}
    ys, xs = np.nonzero(true[5])
    strip = np.zeros((H, W), bool)
    strip[ys.min() - 5:ys.min(), xs.min():xs.max() + 1] = True  # 5 px above the top edge
    masks[5] |= strip
    left = np.nonzero(true[9])[1].min()
    masks[9] = true[9] & (np.arange(W) > left + 6)[None, :]  # frame 9 lost its left 7 columns
    agreed = consensus_hull(masks, {i: K for i in masks}, {i: T[i] for i in masks},
                            np.array([40.0, 20.0, -100.0]), np.array([160.0, 140.0, 0.0]),
                            misses=2, slack_px=1, n_voxels=400_000)
    allowed = {i: agreed.mask(K, T[i], W, H) for i in masks}
    assert (strip & allowed[5]).sum() <= 0.15 * strip.sum()  # the strip goes (but its 1 px slack row)
    for i in masks:
        # every frame's true silhouette is allowed: the bite in frame 9 carved nobody
        assert (true[i] & ~allowed[i]).sum() <= 0.002 * true[i].sum(), i
    assert (true[9] & ~masks[9]).sum() > 50
    # too few masks vote: no consensus
    assert consensus_hull({i: masks[i] for i in range(4)}, {i: K for i in masks}, {i: T[i] for i in masks},
                          np.array([40.0, 20.0, -100.0]), np.array([160.0, 140.0, 0.0]), misses=2) is None


def test_hull_gap_above_the_board():
    """The object rests on the board: a hull whose lowest voxel is far above z = 0 is not it."""
    from nerfpose.labeling.board_method import hull_gap_mm
    from nerfpose.labeling.hull import HullGrid

    field = np.ones((10, 10, 40), np.float32)  # 2 mm voxels, z from -80 to 0 mm
    grid = HullGrid(field, np.array([0.0, 0.0, -79.0]), 2.0, np.zeros((10, 10, 40), np.int16))
    assert hull_gap_mm(grid) is None
    field[3:6, 3:6, 5:15] = -1.0  # voxels z -70 .. -50 mm: floating 50 mm above the board
    assert abs(hull_gap_mm(grid) - 50.0) < 1e-9
    field[3:6, 3:6, 39] = -1.0  # ... down to the plane
    assert hull_gap_mm(grid) == 0.0


def test_consensus_misses_grow_with_the_voting_masks():
    """A part of the object lost over a stretch of the sequence (it passes for the board there) is lost
    in more neighbouring masks the denser the frames: of 80 masks, 4 in a row; with ``miss_frac`` 0.05
    (4 of 80) it carves nobody, while a strip that one frame took for the object still goes; with at
    most 2 misses the part is carved, and other frames' true silhouettes lose it."""
    from nerfpose.labeling.board_method import consensus_hull

    W, H = 160, 120
    K = np.array([[220.0, 0, 79.5], [0, 220.0, 59.5], [0, 0, 1]])
    centre, radius = np.array([100.0, 80.0, -40.0]), 40.0
    T, true = _sphere_views(80, W, H, K, centre, radius)
    masks = {i: m.copy() for i, m in enumerate(true)}
    for i in range(30, 34):  # four neighbouring frames lose their left 7 columns
        left = np.nonzero(true[i])[1].min()
        masks[i] = true[i] & (np.arange(W) > left + 6)[None, :]
    ys, xs = np.nonzero(true[60])
    strip = np.zeros((H, W), bool)
    strip[ys.min() - 5:ys.min(), xs.min():xs.max() + 1] = True  # 5 px above the top edge
    masks[60] |= strip
    box = np.array([40.0, 20.0, -100.0]), np.array([160.0, 140.0, 0.0])
    lost = {}
    for frac in (0.05, 0.0):
        agreed = consensus_hull(masks, {i: K for i in masks}, {i: T[i] for i in masks}, *box,
                                misses=2, slack_px=1, n_voxels=400_000, miss_frac=frac)
        allowed = {i: agreed.mask(K, T[i], W, H) for i in masks}
        assert (strip & allowed[60]).sum() <= 0.15 * strip.sum(), frac  # the strip goes either way
        lost[frac] = max((true[i] & ~allowed[i]).sum() / true[i].sum() for i in masks)
    assert lost[0.05] <= 0.002, lost  # every frame's true silhouette allowed
    assert lost[0.0] > 0.01, lost  # 2 misses of 80: the bite carved


def test_consensus_cut_and_fill():
    """The cut keeps what the others allow; the fill adds back, next to the mask, the pixels that differ
    from the board where the others allow them past the slack, and nothing else."""
    from nerfpose.labeling.board_method import consensus_cut

    allowed = np.zeros((40, 40), bool)
    allowed[10:31, 10:31] = True  # the consensus, 1 px of slack included
    mask = np.zeros_like(allowed)
    mask[14:31, 11:30] = True  # lost its top 4 rows (a peel), kept 1 px of slack at the bottom
    mask[31:35, 15:25] = True  # a strip of shadow below it
    different = np.zeros_like(allowed)
    different[11:14, 12:29] = True  # the lost rows differ from the board...
    different[2:6, 12:29] = True  # ... and so does a far-away patch the others do not allow
    out = consensus_cut(mask, allowed, different, slack_px=1, fill_px=3)
    assert not out[31:35].any()  # the strip is cut
    assert out[11:14, 12:29].all()  # the lost rows are back
    assert not out[2:10].any()
    assert not (out & ~allowed).any()
    no_fill = consensus_cut(mask, allowed, different, slack_px=1, fill_px=0)
    assert np.array_equal(no_fill, mask & allowed)
    keep = np.zeros_like(allowed)
    keep[31:33, 15:25] = True  # where the frame shows the object itself, the others do not cut
    kept = consensus_cut(mask, allowed, different, slack_px=1, fill_px=0, keep=keep)
    assert kept[31:33, 15:25].all() and not kept[33:35].any()
    # ... but only near what the others allow: 1 px out stays, 2 px out goes
    near = consensus_cut(mask, allowed, different, slack_px=1, fill_px=0, keep=keep, keep_px=1)
    assert near[31, 15:25].all() and not near[32:35].any()
    assert np.array_equal(consensus_cut(mask, allowed, different, 1, 0, keep=keep, keep_px=0), mask & allowed)


def test_keep_tips_gives_back_a_coloured_corner_the_hull_cuts():
    """A corner the hull of the masks cuts 2 px short (its tip lost in a few views) comes back when its
    colour differs in hue from the background around it (the box's navy apex over the black print);
    not a neutral one (the print in shadow, a darker strip of paper), not one that differs from the
    board (a shadow), not a large part, and nothing beyond the reach."""
    from nerfpose.labeling.board_method import consensus_cut, keep_tips

    H, W = 40, 40
    rgb = np.full((H, W, 3), (30, 33, 29), np.uint8)  # black print in shadow around the object
    rgb[12:30, 8:32] = (40, 150, 60)  # the object's green side ...
    allowed = np.zeros((H, W), bool)
    allowed[12:30, 8:32] = True  # what the hull allows: the corner above row 12 is cut
    before = allowed.copy()
    before[10:12, 18:22] = True  # the frame's mask: a 2 x 4 tip above it ...
    rgb[10:12, 18:22] = (22, 32, 41)  # ... navy, within 20 grey levels of the print but not of its hue
    none = np.zeros((H, W), bool)
    cut = consensus_cut(before, allowed, none, slack_px=1, fill_px=0)
    assert not cut[10:12].any()
    out = keep_tips(before, cut, allowed, none, rgb, reach_px=2, max_px=12, min_hue=10.0)
    assert out[10:12, 18:22].all() and np.array_equal(out & ~before, cut & ~before)
    # the image is read only when a part qualifies (here: the same, by a function)
    calls = []
    assert np.array_equal(keep_tips(before, cut, allowed, none, lambda: calls.append(1) or rgb), out)
    assert calls == [1]
    assert np.array_equal(keep_tips(allowed, allowed, allowed, none, lambda: calls.append(1) or rgb), allowed)
    assert calls == [1]
    # a neutral tip (the print, darker or lighter) stays cut
    grey = rgb.copy()
    grey[10:12, 18:22] = (18, 20, 17)
    assert np.array_equal(keep_tips(before, cut, allowed, none, grey), cut)
    # one that differs from the board (a shadow strip) is the cut's to take
    diff = none.copy()
    diff[11, 19] = True
    assert np.array_equal(keep_tips(before, cut, allowed, diff, rgb), cut)
    # a part larger than max_px, or beyond the reach, stays cut
    assert np.array_equal(keep_tips(before, cut, allowed, none, rgb, max_px=7), cut)
    far = allowed.copy()
    far[6:12, 18:22] = True  # 6 rows: only the 2 within reach come back
    rgb2 = rgb.copy()
    rgb2[6:12, 18:22] = (22, 32, 41)
    cut2 = consensus_cut(far, allowed, none, slack_px=1, fill_px=0)
    out2 = keep_tips(far, cut2, allowed, none, rgb2, reach_px=2, max_px=12)
    assert out2[10:12, 18:22].all() and not out2[6:10].any()
    assert np.array_equal(keep_tips(before, cut, allowed, none, rgb, reach_px=0), cut)


def test_bright_over_print_is_neither_the_print_nor_its_shadow():
    """Over the black print (away from its edges), only what is brighter than the lit print by more
    than the fraction of the contrast counts; paper, darker pixels and the print's edge do not."""
    from nerfpose.labeling.board_method import bright_over_print

    H, W = 30, 40
    refl = np.ones((H, W), np.float32)
    refl[5:25, 5:35] = 0.0  # a black square
    cov = np.ones_like(refl)
    cov[:, 38:] = 0.5  # off the sheet
    A = np.full((H, W, 3), 150.0, np.float32)  # paper at 190 ...
    C = np.full((H, W, 3), 40.0, np.float32)  # ... print at 40
    rgb = np.where(refl[..., None] > 0.5, 190, 40).astype(np.uint8).repeat(3, axis=-1)
    rgb[10:14, 10:20] = 120  # a pale surface over the print: 120 > 40 + 0.33 * 150
    rgb[16:20, 10:20] = 70  # a mid grey over it: not bright enough
    rgb[5, 20:25] = 160  # bright, but on the print's edge row
    rgb[2, 10:20] = 120  # on the paper (darker than the paper: a shadow, or anything)
    out = bright_over_print(rgb, refl, cov, A, C, 0.33)
    assert out[10:14, 10:20].all()
    assert out.sum() == 40
    assert bright_over_print(rgb, refl, cov, A, C, 0.33, edge_px=0)[5, 20:25].all()
    assert not bright_over_print(rgb, refl, cov, A, C, 0.6).any()  # 120 < 40 + 0.6 * 150


def test_bridge_to_adds_anchors_joined_to_the_mask_and_the_path_between():
    """An anchor that the path joins to the mask comes in with the path between; an anchor the path
    does not reach, one beyond the reach, and a path that leads to no anchor stay out."""
    from nerfpose.labeling.board_method import bridge_to

    mask = np.zeros((50, 60), bool)
    mask[10:20, 10:50] = True
    path = np.zeros_like(mask)
    anchors = np.zeros_like(mask)
    path[20:24, 12:20] = True  # 4 rows that pass for the board below the mask ...
    anchors[24:26, 12:20] = True  # ... and the object's bright edge beyond them
    anchors[24:26, 30:36] = True  # a bright patch with no path to the mask
    path[20:25, 40:46] = True  # a path that leads to no anchor (shadowed paper)
    anchors[30:32, 12:20] = True  # beyond the reach
    out = bridge_to(mask, anchors, path, 6)
    assert out[20:26, 12:20].all()
    assert not out[24:26, 30:36].any() and not out[20:25, 40:46].any() and not out[30:32].any()
    assert np.array_equal(out & ~mask, np.pad(np.ones((6, 8), bool), ((20, 24), (12, 40))))
    assert np.array_equal(bridge_to(mask, anchors, path, 0), mask)
    assert np.array_equal(bridge_to(mask, np.zeros_like(mask), path, 6), mask)


def test_colour_peel_tells_a_navy_tip_from_the_print_in_shadow_by_hue():
    """The navy end of an apex over the black print in shadow is within 20 grey levels of it (sum over
    the channels) but not of its hue: the plain distance peels it as a background strip, the one that
    counts the hue keeps it. (The neutral strips still go with the hue counted:
    test_colour_peel_removes_background_strips_and_keeps_the_object runs with the default weight.)"""
    from nerfpose.labeling.board_method import BoardConfig, peel_colour_strips

    rng = np.random.default_rng(0)
    shape = (80, 100)
    img = np.zeros(shape + (3,), np.uint8)
    img[:] = (30, 33, 29)  # the black print in the object's shadow
    rows = np.arange(shape[0])[:, None]
    cols = np.arange(shape[1])[None, :]
    body = _box(shape, 30, 70, 20, 80)
    apex = (rows >= 24) & (rows < 30) & (np.abs(cols - 50) <= rows - 24)
    img[body | apex] = (28, 136, 70)
    navy = apex & (rows < 27)  # its last 3 rows, none 2 px inside the outline
    img[navy] = (26, 32, 41)
    img = np.clip(img.astype(np.int16) + rng.integers(-1, 2, img.shape), 0, 255).astype(np.uint8)
    mask = body | apex
    assert peel_colour_strips(img, mask, layers=5, hue_weight=0.0)[navy].mean() < 0.5
    kept = peel_colour_strips(img, mask, layers=5, hue_weight=BoardConfig().colour_peel_hue_weight)
    assert kept[mask].all()


def test_photometric_fit_of_paper_just_below_the_clip():
    """Lit paper at 252 +- 2.7 (a bright exposure: most of it has a channel >= 250, little of it
    clips), with the object's shadow on a third of the sheet: the fitted white is the lit paper's.
    Leaving out every sample from 250 up (the old threshold) left the shadowed paper as the white
    (box s3 f23: fitted 129 against 252 observed, 93 % of the lit print DIFFERENT)."""
    import cv2

    from nerfpose.labeling.board_method import fit_photometry

    refl, cov, _, _ = _flat_board_frame(5)
    H, W = refl.shape
    img = np.repeat((60.0 + 192.0 * refl)[..., None], 3, axis=-1)  # black 60, white 252
    shadow = _box(refl.shape, 40, 200, 150, 260)
    img[shadow] *= 0.55
    noise = np.random.default_rng(5).normal(0.0, 2.7, img.shape)
    rgb = np.clip(img + noise, 0, 255).astype(np.uint8)
    k3 = np.ones((3, 3), np.uint8)
    flat = (cv2.erode((cov > 0.999).astype(np.uint8), k3) > 0) \
        & (cv2.dilate(refl, k3) - cv2.erode(refl, k3) < 0.05)
    A, C = fit_photometry(rgb, refl, flat).maps(W, H)
    white = flat & ~shadow & (refl > 0.99)
    assert abs(np.median((A + C)[white]) - 252.0) < 3.0
    assert abs(np.median(C[flat & ~shadow & (refl < 0.01)]) - 60.0) < 3.0
    A0, C0 = fit_photometry(rgb, refl, flat, saturation=250.0).maps(W, H)
    assert np.median((A0 + C0)[white]) < 240.0  # the old threshold: the shadow taken for the white
