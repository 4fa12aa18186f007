"""The saddle refinement (``omnibench/detect/saddle.py``): it does not stall off wide or bloomed junctions,
the real-image check catches a corner that did, and it stays as accurate as before on clean renders.

Tests that read ``../shared/real`` skip where it is absent.
"""

from __future__ import annotations

import numpy as np
import pytest

from omnibench.detect.saddle import junction_asymmetry, refine_saddle

P0 = np.array([40.3, 41.7])  # the junction, pixels


def xjunction(p0, angles_deg=(10.0, 75.0), bend=0.0, blur=3.0, gap=0.0, size=84, ss=4):
    """An X-junction image ``(size, size)`` float32: two edges through ``p0`` (or bloomed: see ``gap``).

    Each edge runs along its angle (degrees from the u axis; not at right
    angles: a foreshortened board) and bends by ``bend`` (1/px: the edge's
    offset across is ``bend * along**2``, the same way on both sides, as a
    lens bends a board's lines); ``gap`` px pulls the two dark sectors apart
    (white squares bloomed over the black ones: each dark sector eroded by
    ``gap / 2`` from both its edges, so the dark tips no longer touch; still
    symmetric about ``p0``). Box-filtered
    over ``ss x ss`` sub-pixels, then Gaussian-blurred by ``blur`` px.
    """
    import cv2

    o = (np.arange(ss) + 0.5) / ss - 0.5
    ys, xs = np.mgrid[0:size, 0:size].astype(float)
    a1, a2 = np.radians(angles_deg)
    acc = np.zeros((size, size))
    for dy in o:
        for dx in o:
            x, y = xs + dx - p0[0], ys + dy - p0[1]
            across = []
            for a in (a1, a2):
                along = x * np.cos(a) + y * np.sin(a)
                across.append(-x * np.sin(a) + y * np.cos(a) - bend * along ** 2)
            side = [f > 0 for f in across]
            dark = side[0] ^ side[1]
            if gap:  # the dark sectors eroded by gap / 2 from both edges: their tips pull back from p0
                dark &= np.minimum(np.abs(across[0]), np.abs(across[1])) > gap / 2.0
            acc += np.where(dark, 30.0, 200.0)
    return cv2.GaussianBlur(acc / ss ** 2, (0, 0), blur).astype(np.float32)


@pytest.mark.parametrize("offset", [(3.0, -1.0), (-2.0, 2.5), (2.5, 2.5)])
@pytest.mark.parametrize("blur", [2.0, 4.0])
def test_wide_junction_no_longer_stalls(offset, blur):
    """A wide (blurred), foreshortened junction, a start 3-3.5 px off: radius 3 alone stays put."""
    img = xjunction(P0, blur=blur)
    start = (P0 + offset)[None]
    legacy = refine_saddle(img, start, method="legacy")[0]
    assert np.linalg.norm(legacy - P0) > 1.0  # the stall: the fit's saddle lies outside its window
    new = refine_saddle(img, start, spacing_px=50.0)[0]
    assert np.linalg.norm(new - P0) < 0.1


def test_curved_junction_lands_on_the_fine_fit_fixed_point():
    """Bent edges: the coarse stage brings the start in, the fine fit's own bias (about 0.07 px) remains."""
    img = xjunction(P0, bend=0.004, blur=2.0)
    new = refine_saddle(img, (P0 + [3.0, -1.0])[None], spacing_px=50.0)[0]
    fixed = refine_saddle(img, P0[None], method="legacy", iterations=20)[0]
    assert np.linalg.norm(new - P0) < 0.1
    assert np.linalg.norm(new - fixed) < 0.01


@pytest.mark.parametrize("offset", [(1.5, -1.5), (2.0, 1.0), (-1.0, 2.5)])
@pytest.mark.parametrize("gap, blur", [(3.0, 1.0), (5.0, 1.0), (5.0, 2.0)])
def test_bloomed_junction_settles_between_the_tips(offset, gap, blur):
    """White squares grown over the black ones: no saddle between the tips, but the point of symmetry."""
    img = xjunction(P0, blur=blur, gap=gap)
    start = (P0 + offset)[None]
    legacy = refine_saddle(img, start, method="legacy")[0]
    new = refine_saddle(img, start, spacing_px=40.0)[0]
    assert np.linalg.norm(legacy - P0) > 1.0 or gap < 5  # (a start 1 px off a slight bloom: legacy may make it)
    assert np.linalg.norm(new - P0) < 0.1
    assert junction_asymmetry(img, new[None], 8.0)[0] < junction_asymmetry(img, start, 8.0)[0]


def test_asymmetry_tells_a_junction_from_a_point_near_it():
    img = xjunction(P0, blur=3.0)
    on, off = junction_asymmetry(img, np.stack([P0, P0 + [3.0, -1.0]]), 10.0)
    assert on < 0.05 < 0.25 < off


def test_lone_corners_nan_rows_and_methods():
    img = xjunction(P0, blur=1.5)
    out = refine_saddle(img, np.array([P0 + [0.8, -0.6], [np.nan, np.nan]]))
    assert np.linalg.norm(out[0] - P0) < 0.02 and np.all(np.isnan(out[1]))
    with pytest.raises(ValueError, match="legacy"):
        refine_saddle(img, P0[None], method="nope")


# ---- real images: the corners the issue names -------------------------------------------------------

def _real():
    from omnibench.interop.real import default_shared

    return default_shared()


needs_shared = pytest.mark.skipif(not (_real() / "ocamcalib-ladybug").is_dir(),
                                  reason="../shared/real (the OCamCalib sets) is not available")
STALLED = [("ocamcalib-ladybug", "Ladybug1.jpg", (8, 5), [0, 8]),
           ("ocamcalib-fisheye190", "Fisheye190deg2.jpg", (7, 6), [1])]


@needs_shared
@pytest.mark.parametrize("name, image, board, ids", STALLED)
def test_real_corners_land_on_the_toolbox_corner(name, image, board, ids):
    import functools

    import cv2

    import omnibench.detect.real_chessboard as rc
    from omnibench.interop.ingest import align_to, read_toolbox_corners

    cols, rows = board
    q = read_toolbox_corners(_real() / name / "corners.json", cols, rows, 0.03)[0][image]
    gray = cv2.imread(str(_real() / name / "images" / image), cv2.IMREAD_GRAYSCALE)
    det = rc.detect_real(gray, board)
    assert det.ok
    c, _ = align_to(q, det.corners, cols, rows)
    d = np.linalg.norm(c[ids] - q[ids], axis=1)
    assert np.all(d < 0.7), d
    # the earlier refinement left them 2.7-4.1 px off; the corner check now drops such corners
    legacy = functools.partial(refine_saddle, method="legacy")
    orig = rc.refine_saddle
    try:
        rc.refine_saddle = legacy
        old = rc.detect_real(gray, board)
    finally:
        rc.refine_saddle = orig
    assert old.ok
    o, _ = align_to(q, old.corners, cols, rows)
    assert np.all(np.isnan(o[ids]))
    assert old.n_seen == det.n_seen - len(ids)


# ---- clean renders: no less accurate than before ----------------------------------------------------

@pytest.fixture(scope="module")
def clean_render(tmp_path_factory):
    from omnibench.dataset import load_dataset
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.rigs import load_rig
    from omnibench.renderers.targets import load_target

    rig = load_rig({"kind": "fisheye", "width": 640, "height": 480, "f": 150.0, "cx": 319.5, "cy": 239.5})
    target = load_target({"inner_corners": [7, 5], "square_m": 0.05})
    return load_dataset(render_dataset(rig, target, 3, 11, tmp_path_factory.mktemp("saddle") / "ds"))


def _gray(ds, v):
    import cv2

    return cv2.imread(str(ds.image_path(v)), cv2.IMREAD_GRAYSCALE)


@pytest.mark.render
def test_render_accuracy_not_worse(clean_render):
    from omnibench.detect.chessboard import _find_sb
    from omnibench.observe import MATCH_MAX_PX, match_to_truth

    ds = clean_render
    err = {"legacy": [], "coarse-to-fine": []}
    for v in ds.views:
        gray = _gray(ds, v)
        start = _find_sb(gray, [7, 5])
        assert start is not None
        for method in err:
            ids, px = match_to_truth(refine_saddle(gray, start, method=method), v.q_true, MATCH_MAX_PX)
            assert len(ids) == 35
            err[method].append(np.linalg.norm(px - v.q_true[ids], axis=1))
    rms = {m: float(np.sqrt(np.mean(np.concatenate(e) ** 2))) for m, e in err.items()}
    assert rms["coarse-to-fine"] < 0.08
    assert rms["coarse-to-fine"] <= rms["legacy"] * 1.05 + 1e-3, rms


@pytest.mark.render
def test_chessboard_variants(clean_render):
    """The detector benchmark's chessboard variants: registered, and each finds the board's corners."""
    from omnibench.detect.variants import CORNER_DETECTORS, detectors_for
    from omnibench.observe import MATCH_MAX_PX, match_to_truth

    names = {d.name for d in detectors_for("chessboard")}
    assert {"opencv-sb", "opencv-classic", "omnibench-saddle", "omnibench-real"} <= names
    ds = clean_render
    # max px from q_true (0.30, 0.35, 0.11 measured; omnibench-real 0.11: the same saddle fit here)
    limit = {"opencv-sb": 0.5, "opencv-classic": 0.6, "omnibench-saddle": 0.2, "omnibench-real": 0.2}
    for name, worst in limit.items():
        d = CORNER_DETECTORS.get(name)
        assert not d.ordered and d.kinds == ("chessboard",)
        found = 0
        for v in ds.views:
            q = d.detect(_gray(ds, v), ds.target)
            if q is None:
                continue
            found += 1
            ids, px = match_to_truth(q, v.q_true, MATCH_MAX_PX)
            assert len(ids) == 35 and np.linalg.norm(px - v.q_true[ids], axis=1).max() < worst, name
        assert found >= (1 if name == "opencv-classic" else len(ds.views)), name
