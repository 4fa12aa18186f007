"""The target's printed appearance (omnibench/appearance.py) and the image priors that carry it (observe.py).

A method that fits images compares them with the target rendered under a calibration, so what
``target_appearance`` says the board looks like must be what the renderer prints: its cells are
checked against the renderer's own texture (``load_target(...).panels(texels)``) at many points of
the target frame, for every board kind it describes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from omnibench.appearance import APPEARANCE_FILE, TargetAppearance, target_appearance
from omnibench.renderers.targets import load_target, printed_appearance


def _appearance(board, folder):
    """What a method sees of ``board`` in a dataset ``folder``: a chessboard drawn from its block, a coded board
    from the file the renderer writes there (written here, through its save and load)."""
    look = printed_appearance(board)
    if look is not None:
        look.save(folder)
    return target_appearance(board.to_dict(), folder)

#: the renderer's printed black and white radiance (renderers/targets.py texture defaults)
BLACK, WHITE = 0.05, 0.9
#: texels per square the renderer's scene uses (renderers/scene.py: ``target.panels(px_per_square)``)
RENDER_TEXELS = 64

BOARDS = {
    "chessboard-border-1": {"kind": "chessboard", "inner_corners": [5, 4], "square_m": 0.04, "border_squares": 1.0},
    "chessboard-border-0.5": {"kind": "chessboard", "inner_corners": [6, 3], "square_m": 0.03,
                              "border_squares": 0.5},
    "aprilgrid": {"kind": "aprilgrid", "tags": [3, 2], "tag_size_m": 0.05, "tag_spacing": 0.3},
    "charuco": {"kind": "charuco", "squares": [5, 4], "square_m": 0.04, "marker_m": 0.03},
}
NO_APPEARANCE = {
    "circle-grid": {"kind": "circle-grid", "grid": [4, 3]},
    "corner-cube": {"kind": "corner-cube", "inner_corners": [4, 4]},
}


def _fraction_from_edge(t: np.ndarray) -> np.ndarray:
    """Distance of ``t`` (in grid units) to the nearest integer."""
    return np.abs(t - np.round(t))


def _texture_at(S: np.ndarray, tex: np.ndarray, a: np.ndarray, b: np.ndarray):
    """The panel texture's texel value at target points ``(a, b)`` and their texel-grid coordinates.

    ``S`` maps Mitsuba's rectangle ``[-1, 1]^2`` into the target frame; bitmap row 0 lies at rectangle
    ``y = -1``, column 0 at ``x = -1``.
    """
    p = np.stack([a, b, np.zeros_like(a), np.ones_like(a)], -1) @ np.linalg.inv(S).T
    x, y = p[:, 0], p[:, 1]
    H, W = tex.shape
    tu, tv = (x + 1.0) / 2.0 * W, (y + 1.0) / 2.0 * H
    col = np.clip(np.floor(tu).astype(int), 0, W - 1)
    row = np.clip(np.floor(tv).astype(int), 0, H - 1)
    return tex[row, col], tu, tv


@pytest.mark.parametrize("name", list(BOARDS))
def test_cells_agree_with_the_rendered_texture(name, tmp_path):
    spec = BOARDS[name]
    board = load_target(spec, "target")
    look = _appearance(board, tmp_path)  # from a dataset's target block (its points included) and folder
    assert isinstance(look, TargetAppearance) and look.kind == spec["kind"]
    np.testing.assert_allclose(look.extent, board.extent, atol=1e-12)
    assert look.cells.ndim == 2 and look.cells.min() >= 0.0 and look.cells.max() <= 1.0
    (S, tex), = board.panels(RENDER_TEXELS)
    x0, x1, y0, y1 = look.extent
    H, W = look.cells.shape
    du, dv = (x1 - x0) / W, (y1 - y0) / H

    rng = np.random.default_rng(7)
    a = rng.uniform(x0, x1, 60000)
    b = rng.uniform(y0, y1, 60000)
    value, tu, tv = _texture_at(S, np.asarray(tex, float), a, b)
    cu, cv = (a - x0) / du, (b - y0) / dv
    # away from every cell edge and every texel edge (a tenth of a cell, a fifth of a texel)
    keep = ((_fraction_from_edge(cu) > 0.1) & (_fraction_from_edge(cv) > 0.1)
            & (_fraction_from_edge(tu) > 0.2) & (_fraction_from_edge(tv) > 0.2))
    assert keep.sum() > 5000
    a, b, value, cu, cv = a[keep], b[keep], value[keep], cu[keep], cv[keep]
    expected = (value - BLACK) / (WHITE - BLACK)
    cells = look.cells[np.floor(cv).astype(int), np.floor(cu).astype(int)]
    bad = np.abs(cells - expected) > 1e-6
    assert not bad.any(), (f"{name}: {int(bad.sum())} of {len(bad)} points disagree, e.g. at target "
                           f"({a[bad][0]:.4f}, {b[bad][0]:.4f}) m: cells {cells[bad][0]}, texture {expected[bad][0]}")
    # both shades are printed, in sizeable shares (a board of one shade would pass the comparison too)
    assert 0.2 < np.mean(cells) < 0.9


def test_chessboard_cells_follow_the_square_grid():
    """A chessboard's cells: the square left of and below the first inner corner is black, the board is
    bordered by white, and a fractional border gives cells of that fraction of a square."""
    for border, per_square in ((1.0, 1), (0.5, 2), (0.25, 4)):
        board = load_target({"kind": "chessboard", "inner_corners": [5, 4], "square_m": 0.04,
                             "border_squares": border})
        look = target_appearance(board.to_dict())
        du, dv = look.cell_size
        np.testing.assert_allclose([du, dv], [0.04 / per_square] * 2, rtol=1e-12)
        x0, _, y0, _ = look.extent
        r, c = int((-0.02 - y0) / dv), int((-0.02 - x0) / du)
        # (the renderer's float32 radiance normalised: 0 and 1 to within 1e-6)
        assert look.cells[r, c] == pytest.approx(0.0, abs=1e-6)  # square (-1, -1): i + j even is dark
        assert look.cells[r, c + per_square] == pytest.approx(1.0, abs=1e-6)
        assert np.allclose(look.cells[0], 1.0, atol=1e-6) and np.allclose(look.cells[:, -1], 1.0, atol=1e-6)


@pytest.mark.parametrize("name", list(NO_APPEARANCE))
def test_targets_without_axis_aligned_cells_have_none(name):
    board = load_target(NO_APPEARANCE[name], "target")
    assert target_appearance(board.to_dict()) is None


def test_an_unreadable_target_block_has_none(tmp_path):
    assert target_appearance({"kind": "chessboard", "inner_corners": [1, 4]}) is None
    assert target_appearance({"kind": "charuco", "squares": [5, 4], "square_m": 0.04, "marker_m": 0.05}) is None
    # a coded board needs the renderer's file in its folder, of its own kind
    april = load_target({"kind": "aprilgrid", "tags": [2, 2]})
    assert target_appearance(april.to_dict(), tmp_path) is None
    printed_appearance(april).save(tmp_path)
    assert target_appearance(april.to_dict(), tmp_path).kind == "aprilgrid"
    assert target_appearance({"kind": "charuco", "squares": [4, 3], "square_m": 0.04, "marker_m": 0.03}, tmp_path) is None
    assert (tmp_path / APPEARANCE_FILE).is_file()


# -- observe.image_priors ------------------------------------------------------------------------------
TINY_RIG = {"kind": "fisheye", "width": 128, "height": 96, "f": 28.0, "cx": 63.5, "cy": 47.5}
#: poses the tiny image can hold (the default sampler wants 7 px between corners)
TINY_POSE = {"angular_size_deg": [70.0, 90.0], "min_corner_spacing_px": 5.0, "margin_px": 3.0}


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.rigs import load_rig

    root = tmp_path_factory.mktemp("appearance")
    target = load_target({"kind": "chessboard", "inner_corners": [5, 4], "square_m": 0.04})
    return render_dataset(load_rig(TINY_RIG), target, 2, 0, root / "ds", spp=4, pose=TINY_POSE)


@pytest.mark.render
def test_image_priors_in_images_and_points_mode(tiny_dataset, monkeypatch):
    from omnibench.dataset import load_dataset
    from omnibench.observe import image_priors, observe

    # loaded by a relative path: the priors' paths are absolute all the same
    monkeypatch.chdir(tiny_dataset.parent)
    ds = load_dataset(Path(tiny_dataset.name))
    obs = observe(ds, "images")
    images = obs.priors["images"]
    assert sorted(images) == [v.index for v in ds.views] == [0, 1]
    for vid, path in images.items():
        assert Path(path).is_absolute() and Path(path).is_file(), path
        assert Path(path) == (tiny_dataset / ds.views[vid].image).resolve()
    look = obs.priors["target_appearance"]
    expected = target_appearance(ds.target)
    assert isinstance(look, TargetAppearance) and look.extent == expected.extent
    np.testing.assert_array_equal(look.cells, expected.cells)
    # corners mode observes the same images (a rendered set stores no corners, so ask image_priors itself)
    assert set(image_priors(ds, "corners")) == {"images", "target_appearance"}
    points = observe(ds, "points")
    assert "images" not in points.priors and "target_appearance" not in points.priors
    assert image_priors(ds, "points") == {}


@pytest.mark.render
def test_image_priors_need_every_image(tiny_dataset, tmp_path):
    import shutil

    from omnibench.dataset import load_dataset
    from omnibench.observe import image_priors

    copy = tmp_path / "ds"
    shutil.copytree(tiny_dataset, copy)
    (copy / "images" / "0001.png").unlink()
    assert image_priors(load_dataset(copy), "images") == {}


@pytest.mark.parametrize("border", [1.0, 0.5])
def test_the_chessboard_alternative_swaps_the_squares_only(border):
    """A chessboard's corner order does not fix the colour of its first square: the alternative cells are the
    same print with every square's colour swapped and the white border kept; other kinds have none."""
    look = target_appearance({"kind": "chessboard", "inner_corners": [5, 4], "square_m": 0.04,
                              "border_squares": border})
    (alt,) = look.alternatives
    x0, x1, y0, y1 = look.extent
    H, W = look.cells.shape
    xc = x0 + (np.arange(W) + 0.5) * (x1 - x0) / W
    yc = y0 + (np.arange(H) + 0.5) * (y1 - y0) / H
    inside = (yc[:, None] > -0.04) & (yc[:, None] < 4 * 0.04) & (xc[None, :] > -0.04) & (xc[None, :] < 5 * 0.04)
    np.testing.assert_array_equal(alt[inside], 1.0 - look.cells[inside])
    np.testing.assert_array_equal(alt[~inside], look.cells[~inside])
    assert np.all(alt[~inside] == 1.0)  # the border is white in both
    for spec in ({"kind": "aprilgrid", "tags": [2, 2]},
                 {"kind": "charuco", "squares": [4, 3], "square_m": 0.04, "marker_m": 0.03}):
        assert printed_appearance(load_target(spec)).alternatives == ()
