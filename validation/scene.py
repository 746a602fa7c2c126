"""A subject's skin as a Mitsuba scene: posed parts + per-tile maps → renders per view.
Mitsuba has no UDIM, so each part (each lies in one tile) gets the BSDF of its own tile, with
its UVs moved into the unit square (render.to_trimeshes)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import render as R


@dataclass
class TileMaps:
    """One tile's maps as the renderer takes them. albedo: path of an sRGB PNG (or a linear
    (H, W, 3) array); specular:
    (H, W) array or a number; displacement: (H, W) mm or None."""

    albedo: object
    specular: object
    displacement: np.ndarray | None
    roughness: float = 0.5


@dataclass
class Renders:
    images: dict = field(default_factory=dict)  # view → linear RGBA
    seconds: dict = field(default_factory=dict)  # view → render time (s), scene build excluded
    build_seconds: float = 0.0


def maps_from_files(albedo, specular=None, displacement=None, roughness=0.5, specular_default=0.5):
    spec = R.read_exr(specular) if specular is not None else float(specular_default)
    disp = R.read_exr(displacement) if displacement is not None else None
    return TileMaps(Path(albedo), spec, disp, roughness)  # noqa: the PNG is decoded by Mitsuba (sRGB)


def render_views(parts, maps_by_tile, camera, views, res, spp, seed):
    """parts: {name: usdrig.Part} posed; maps_by_tile: {tile: TileMaps}; camera: (target,
    height) from the rest pose, shared by a rig and its reference so pixels correspond."""
    t0 = time.perf_counter()
    meshes = R.to_trimeshes(list(parts.values()))
    bsdfs = {}
    for tile, maps in maps_by_tile.items():
        normals = None
        if maps.displacement is not None:
            handed = next(t.uv_handedness for t in meshes if t.tile == tile)
            normals = R.normal_map(maps.displacement, R.cm_per_uv(meshes, tile), handed)
        bsdfs[tile] = R.skin_bsdf(maps.albedo, maps.specular, normals, maps.roughness)
    missing = {t.tile for t in meshes if not t.looks} - set(bsdfs)
    if missing:
        raise ValueError(f"no maps for tiles {sorted(missing)}")
    # Skin parts take their tile's maps; the eyes, lashes and teeth their own materials.
    scene_meshes = [(tm, bsdfs[tm.tile]) for tm in meshes if not tm.looks]
    for tm in meshes:
        if tm.looks:
            scene_meshes += [(piece, R.look_bsdf(look)) for piece, look in R.looked_meshes(tm)]
    scene = R.build_scene(scene_meshes, camera[0], camera[1], views, res, spp, seed)
    out = Renders(build_seconds=time.perf_counter() - t0)
    for i, view in enumerate(views):
        t1 = time.perf_counter()
        out.images[view] = R.render(scene, spp, seed, sensor=i)
        out.seconds[view] = time.perf_counter() - t1
    return out


def rest_camera(rest_parts):
    return R.camera_frame(R.to_trimeshes(list(rest_parts.values())))
