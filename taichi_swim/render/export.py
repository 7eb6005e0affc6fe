"""Mesh export of scenes with trimesh: GLB or OBJ files for external viewers (world frame, metres, z up).

OBJ files hold one object per geometry with per-vertex colours (no material file).
"""
from pathlib import Path

import numpy as np
import trimesh

from .renderer import BAR_RADIUS, POOL_HALF, Scene

FLOOR_THICKNESS = 0.05  # m, the floor slab spans z in [-FLOOR_THICKNESS, 0]
_FLOOR_RGBA = (170, 215, 230, 255)
_WATER_RGBA = (40, 120, 200, 110)
_BAR_RGBA = (190, 190, 200, 255)
EXPORT_FORMATS = ("glb", "obj")


def _water_mesh(eta: np.ndarray | None, level: float) -> trimesh.Trimesh:
    """Surface z = level + eta over [-4,4]^2: vertices at the cell centres plus the pool border, where
    eta is clamped as in the renderer. eta (nx, ny) m or None (flat)."""
    eta = np.zeros((2, 2)) if eta is None else np.asarray(eta, dtype=np.float64)
    nx, ny = eta.shape
    xs = np.concatenate([[-POOL_HALF], -POOL_HALF + (np.arange(nx) + 0.5) * 2 * POOL_HALF / nx, [POOL_HALF]])
    ys = np.concatenate([[-POOL_HALF], -POOL_HALF + (np.arange(ny) + 0.5) * 2 * POOL_HALF / ny, [POOL_HALF]])
    z = level + np.pad(eta, 1, mode="edge")
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    vertices = np.stack([gx, gy, z], axis=-1).reshape(-1, 3)
    cols = len(ys)
    i, j = np.meshgrid(np.arange(len(xs) - 1), np.arange(cols - 1), indexing="ij")
    v00 = (i * cols + j).ravel()
    v10, v01, v11 = v00 + cols, v00 + 1, v00 + cols + 1
    faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.visual.face_colors = _WATER_RGBA
    return mesh


def scene_to_trimesh(scene: Scene) -> trimesh.Scene:
    """trimesh.Scene with one coloured mesh per box ("box_000", ...), the "floor" slab, the "water"
    surface (unless water_level is None) and the "bar" cylinder (if bar_height is set)."""
    out = trimesh.Scene()
    colors = np.round(scene.box_colors() * 255).astype(np.uint8)
    for b in range(len(scene.centers)):
        transform = np.eye(4)
        transform[:3, :3] = scene.rotations[b]
        transform[:3, 3] = scene.centers[b]
        box = trimesh.creation.box(extents=2.0 * scene.half_extents[b], transform=transform)
        box.visual.face_colors = np.append(colors[b], 255)
        out.add_geometry(box, geom_name=f"box_{b:03d}")
    floor = trimesh.creation.box(extents=(2 * POOL_HALF, 2 * POOL_HALF, FLOOR_THICKNESS))
    floor.apply_translation((0.0, 0.0, -FLOOR_THICKNESS / 2))
    floor.visual.face_colors = _FLOOR_RGBA
    out.add_geometry(floor, geom_name="floor")
    if scene.water_level is not None:
        out.add_geometry(_water_mesh(scene.eta, scene.water_level), geom_name="water")
    if scene.bar_height is not None:
        turn = trimesh.transformations.rotation_matrix(np.pi / 2, (1.0, 0.0, 0.0))  # cylinder axis z -> y
        turn[:3, 3] = (0.0, 0.0, scene.bar_height)
        bar = trimesh.creation.cylinder(radius=BAR_RADIUS, height=2 * POOL_HALF, sections=16, transform=turn)
        bar.visual.face_colors = _BAR_RGBA
        out.add_geometry(bar, geom_name="bar")
    return out


def export_frame(scene: Scene, path) -> Path:
    """Write ``scene`` as a GLB or OBJ file chosen by the extension of ``path``; returns the path."""
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"unknown mesh extension {path.suffix!r}; use one of {EXPORT_FORMATS}")
    path.parent.mkdir(parents=True, exist_ok=True)
    scene_to_trimesh(scene).export(str(path), file_type=fmt)
    return path


def export_rollout(scenes, directory, fmt: str = "glb") -> list[Path]:
    """Write each scene of ``scenes`` to ``directory``/frame_00000.<fmt>, ...; returns the paths."""
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"fmt must be one of {EXPORT_FORMATS}, got {fmt!r}")
    directory = Path(directory)
    return [export_frame(scene, directory / f"frame_{k:05d}.{fmt}") for k, scene in enumerate(scenes)]
