"""Render a dataset folder (``omnibench.dataset/1``) for a rig and a target."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from omnibench.conventions import transform_points
from omnibench.dataset import _q_to_json, write_dataset

from .poses import PoseSampler
from .realism import apply_realism, realism_spec, room_environment
from .truth import caustic_extent
from .targets import Chessboard


_ROOM_STREAM, _NOISE_STREAM = 0x800, 0x7EA1  # realism's random streams, apart from the poses'
_RING_IMAGE = "ring.png"  # beside images/, which holds the views only


def ground_truth(rig, target: Chessboard, poses) -> list[dict]:
    """Exact pixels of every target point in every pose (from ``rig.project``)."""
    out = []
    for T in poses:
        q, valid = rig.project(transform_points(T, target.points))
        out.append({"T_rig_target": T, "q": q, "valid": valid})
    return out


def rim_ring_block(rig, image: str | None = None) -> dict | None:
    """The dataset's ``rim_ring`` block of a rig with a calibration ring on its rim, or None.

    The calibration points in the base frame, their true pixels (seen
    directly, ``rig.ring_project``; null where hidden), the ring's design and
    the image of the pattern.
    """
    if not hasattr(rig, "ring_project") or rig.ring["marks"] == 0:
        return None
    q, visible = rig.ring_project()
    return {"marks": rig.ring["marks"], "radius_m": rig.rim, "base_z_m": rig.base_z,
            "design": {k: v for k, v in rig.ring.items() if k != "marks"},
            "points": rig.ring_points_base().tolist(), "q_true": _q_to_json(q, visible),
            **({"image": image} if image else {})}


def render_dataset(rig, target: Chessboard, n_views: int, seed: int, out_dir, *,
                   spp: int = 16, images: bool = True, pose: dict | None = None,
                   progress=None, realism: dict | None = None) -> Path:
    """Sample ``n_views`` poses, render them (``images``), write ``out_dir``.

    ``realism``: a ``[render]`` table (:data:`~omnibench.renderers.realism.REALISM_FIELDS`:
    noise, blur, vignetting, gamma, bit depth, background), recorded in
    ``render.realism``; its random draws come from streams of their own, so
    the poses do not depend on it. The folder appears complete or not at
    all: it is written beside its final place and renamed.
    """
    import cv2

    out_dir = Path(out_dir)
    rng = np.random.default_rng(seed)
    sampler = PoseSampler(rig, target, pose)
    poses = sampler.sample(n_views, rng)
    views = ground_truth(rig, target, poses)
    ring = rim_ring_block(rig)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=out_dir.name + ".", dir=out_dir.parent))
    render_info = {"spp": spp, "seed": seed, "pose": sampler.spec, "images": images}
    look = realism_spec(realism)
    if realism is not None:
        render_info["realism"] = look
    try:
        if images:
            from .mitsuba_env import mitsuba
            from .scene import TargetScene

            render_info["variant"] = mitsuba().variant()
            (tmp / "images").mkdir()
            room = (room_environment(np.random.default_rng([seed, _ROOM_STREAM]), look["background_level"])
                    if look["background"] == "room" else None)
            noise = np.random.default_rng([seed, _NOISE_STREAM])
            with TargetScene(rig, target, spp=spp, environment=room) as scene:
                for i, v in enumerate(views):
                    img = scene.render(v["T_rig_target"], seed=(seed * 1009 + i) % 2**31)
                    name = f"images/{i:04d}.png"
                    cv2.imwrite(str(tmp / name), apply_realism(img, look, noise))
                    v["image"] = name
                    if progress:
                        progress(i + 1, len(views))
                if ring is not None:  # the pattern's own image, no target in view (their Fig. 4)
                    from .scene import composite_ring

                    img = composite_ring(rig, scene.render_empty(seed=(seed * 1009 + len(views)) % 2**31,
                                                                  dark=("rim",)))
                    cv2.imwrite(str(tmp / _RING_IMAGE), apply_realism(img, look, noise))
                    ring["image"] = _RING_IMAGE
        write_dataset(
            tmp,
            rig=rig.to_dict(),
            central=rig.central,
            image_size=rig.image_size,
            target=target.to_dict(),
            render=render_info,
            views=views,
            equivalent=rig.equivalent(),
            priors=rig.priors(),
            caustic=None if rig.central else caustic_extent(rig),
            rim_ring=ring,
        )
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
