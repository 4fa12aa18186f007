"""Render a dataset folder (``omnibench.dataset/1``) for a rig and a target."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from omnibench.conventions import transform_points
from omnibench.dataset import SCHEMA, _q_to_json, write_dataset
from omnibench.errors import ConfigError

from .poses import PoseSampler, pose_identity
from .realism import apply_realism, realism_spec, room_environment
from .truth import caustic_extent
from .targets import KALIBR_TARGET_FILE, Chessboard, printed_appearance, write_kalibr_target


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
                   progress=None, realism: dict | None = None, force: bool = False,
                   sampler: str = "independent") -> Path:
    """Sample ``n_views`` poses, render them (``images``), write ``out_dir``.

    ``pose``: a ``[pose]`` table (:data:`~omnibench.renderers.poses.POSE_FIELDS`); with
    ``partial_share`` > 0, ``render.partial_views`` lists the views whose board is partly
    hidden (their hidden points are null in ``q_true``).
    ``realism``: a ``[render]`` table (:data:`~omnibench.renderers.realism.REALISM_FIELDS`:
    noise, blur, vignetting, gamma, bit depth, background), recorded in
    ``render.realism``; its random draws come from streams of their own, so
    the poses do not depend on it. ``sampler``: Mitsuba's pixel sampler
    (:data:`~omnibench.renderers.scene.SAMPLERS`; recorded in ``render.sampler``
    where it is not the default ``independent``). The folder appears complete or not at
    all: it is written beside its final place and renamed (into an existing
    folder, see :func:`_check_output_folder`: omnibench never deletes what it
    did not write).
    """
    import cv2

    pixel_sampler = sampler
    out_dir = Path(out_dir).resolve()
    previous = _check_output_folder(out_dir, force)
    rng = np.random.default_rng(seed)
    sampler = PoseSampler(rig, target, pose)
    poses = sampler.sample(n_views, rng)
    views = ground_truth(rig, target, poses)
    ring = rim_ring_block(rig)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=out_dir.name + ".", dir=out_dir.parent))
    _umask_mode(tmp)  # mkdtemp makes it 0700: a dataset folder is as readable as any folder the user makes
    render_info = {"spp": spp, "seed": seed, "pose": pose_identity(sampler.spec), "images": images}
    if pixel_sampler != "independent":
        render_info["sampler"] = pixel_sampler
    if sampler.spec["partial_share"] > 0:  # which views show a partly hidden board (issue 16)
        render_info["partial_views"] = [i for i, p in enumerate(sampler.partial) if p]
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
            with TargetScene(rig, target, spp=spp, environment=room, sampler=pixel_sampler) as scene:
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
        look = printed_appearance(target)
        if look is not None:  # a coded board's printed cells, for methods that fit the images
            look.save(tmp)
        if target.kind == "aprilgrid":  # Kalibr's target description, so a Kalibr export is complete
            write_kalibr_target(target.to_dict(), tmp / KALIBR_TARGET_FILE)
        if out_dir.exists():
            _replace_own_files(tmp, out_dir, previous)
        else:
            tmp.rename(out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


#: what a rendered dataset folder holds besides what its dataset.json lists
OWN_FILES = ("dataset.json", _RING_IMAGE, "contact_sheet.png", KALIBR_TARGET_FILE)


def _umask_mode(path: Path) -> None:
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o777 & ~mask)


def _check_output_folder(out_dir: Path, force: bool) -> list[str] | None:
    """The images of an earlier omnibench dataset in ``out_dir`` (to replace), None for a folder that is not one.

    A missing or empty folder is fine; a folder holding an omnibench dataset
    is rendered over, its own files only (the images its dataset.json lists,
    dataset.json, ring.png, the contact sheet); any other non-empty folder is
    refused unless ``force`` (then omnibench's files are added beside the
    others and nothing is deleted).
    """
    import json

    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"{out_dir}: exists and is not a folder; choose another --out")
    if not out_dir.exists() or not any(out_dir.iterdir()):
        return None
    meta = out_dir / "dataset.json"
    try:
        doc = json.loads(meta.read_text()) if meta.is_file() else None
    except (OSError, ValueError):
        doc = None
    if isinstance(doc, dict) and doc.get("schema") == SCHEMA:
        return [v["image"] for v in doc.get("views", []) if v.get("image")]
    if force:
        return None
    raise ConfigError(f"{out_dir}: the folder is not empty and holds no omnibench dataset; omnibench will not "
                      "write into it (choose an empty or new folder, or pass --force to add the dataset's "
                      "files beside what is there; nothing is deleted)")


def _replace_own_files(tmp: Path, out_dir: Path, previous: list[str] | None) -> None:
    """Move the new dataset from ``tmp`` into ``out_dir``: the old dataset's files go, nothing else.

    ``previous`` None (a folder that is not an omnibench dataset, ``--force``):
    a file of the new dataset that would overwrite one already there is a
    ConfigError, before anything is moved.
    """
    new_files = [p.relative_to(tmp) for p in sorted(tmp.rglob("*")) if p.is_file()]
    if previous is None:
        taken = [str(rel) for rel in new_files if (out_dir / rel).exists()]
        if taken:
            raise ConfigError(f"{out_dir}: --force adds the dataset beside the folder's files, but "
                              f"{', '.join(taken[:3])}{' ...' if len(taken) > 3 else ''} would overwrite one "
                              "of them; choose an empty or new folder")
    for rel in previous or ():  # the earlier dataset's images (only those it listed)
        p = out_dir / rel
        if p.is_file() and p.resolve().is_relative_to(out_dir):
            p.unlink()
    old_images = out_dir / "images"
    if old_images.is_dir() and not any(old_images.iterdir()):
        old_images.rmdir()
    if previous is not None:  # a ring image or contact sheet of the old dataset that the new one lacks
        for name in OWN_FILES[1:]:
            if Path(name) not in new_files and (out_dir / name).is_file():
                (out_dir / name).unlink()
    for rel in new_files:
        if rel.name != "dataset.json":
            (out_dir / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp / rel, out_dir / rel)
    os.replace(tmp / "dataset.json", out_dir / "dataset.json")  # last: the folder is the new dataset at once
    shutil.rmtree(tmp, ignore_errors=True)
