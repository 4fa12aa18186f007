"""A contact sheet of a dataset folder: every view in a grid, its corners drawn.

So that a person can look at a rendered (or ingested) set before trusting any
number computed from it. ``DIR/contact_sheet.png``: one tile per view,
left to right then top to bottom, each labelled with its index. On each tile
the exact corners (``q_true``) are green dots; where the detector ran
(``detect=True``) what it found (all of it, also points that match no true
corner) are red crosses and the label says how many. Stored observed corners
(``q_obs``, real images) are drawn as red crosses too.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from omnibench.dataset import load_dataset

GREEN, RED, YELLOW = (60, 200, 60), (40, 40, 230), (0, 220, 255)  # BGR


def _detected(ds) -> dict[int, np.ndarray]:
    """What the target's detector (:func:`omnibench.detect.detect_target`) found per view index, ``(M, 2)``
    pixels before any matching to ``q_true`` (views it missed are absent)."""
    import cv2

    from omnibench.detect import detect_target

    out = {}
    for view in ds.views:
        gray = cv2.imread(str(ds.image_path(view)), cv2.IMREAD_GRAYSCALE)
        found = None if gray is None else detect_target(gray, ds.target, ds.real)
        if found is not None:
            out[view.index] = found
    return out


def write_contact_sheet(dataset_dir, detect: bool = True, tile_width: int = 480,
                        columns: int | None = None) -> Path | None:
    """Write ``dataset_dir/contact_sheet.png`` and return its path (None: the set has no images).

    ``detect`` runs the image detector (about half a second per 1024x768 view)
    and draws what it found beside the exact corners.
    """
    import cv2

    ds = load_dataset(dataset_dir)
    views = [v for v in ds.views if v.image is not None]
    if not views:
        return None
    detected = _detected(ds) if detect and not ds.real else {}
    w, h = ds.image_size
    scale = tile_width / w
    th = max(1, round(h * scale))
    cols = columns or max(1, math.ceil(math.sqrt(len(views) * th / tile_width)))
    rows = math.ceil(len(views) / cols)
    gap = 4
    sheet = np.full((rows * (th + gap) + gap, cols * (tile_width + gap) + gap, 3), 40, np.uint8)
    dot = max(1, round(2 * scale + 0.5))
    for k, view in enumerate(views):
        img = cv2.imread(str(ds.image_path(view)), cv2.IMREAD_GRAYSCALE)
        if img is None:
            tile = np.zeros((th, tile_width, 3), np.uint8)
            label = f"{view.index}: unreadable"
        else:
            tile = cv2.cvtColor(cv2.resize(img, (tile_width, th), interpolation=cv2.INTER_AREA), cv2.COLOR_GRAY2BGR)
            label = f"{view.index}"

        def at(q):  # OpenCV pixel centres: scale about the image's corner (-0.5, -0.5)
            return [(int(round((u + 0.5) * scale - 0.5)), int(round((v + 0.5) * scale - 0.5)))
                    for u, v in q if np.isfinite(u) and np.isfinite(v)]

        for c in at(view.q_true):
            cv2.circle(tile, c, dot, GREEN, -1, cv2.LINE_AA)
        found = detected.get(view.index) if detected else view.q_obs
        if found is not None:
            for u, v in at(found):
                cv2.drawMarker(tile, (u, v), RED, cv2.MARKER_CROSS, 2 * dot + 3, 1, cv2.LINE_AA)
            n_true = int(np.count_nonzero(view.visible))
            label += f"  {int(np.count_nonzero(np.all(np.isfinite(found), axis=-1)))}/{n_true or len(found)}"
        elif detect and not ds.real:
            label += "  not detected"
        cv2.putText(tile, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, YELLOW, 1, cv2.LINE_AA)
        r, c = divmod(k, cols)
        y0, x0 = gap + r * (th + gap), gap + c * (tile_width + gap)
        sheet[y0:y0 + th, x0:x0 + tile_width] = tile
    path = Path(dataset_dir) / "contact_sheet.png"
    cv2.imwrite(str(path), sheet)
    return path
