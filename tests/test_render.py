"""Offscreen renderer, overlay, video writers and mesh export.

The reference image tests/data/render_reference.png was rendered once with the renderer (float32) and
checked by eye; regenerate it with ``python tests/test_render.py --regenerate`` after an intended change.
"""
import math
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import trimesh
from PIL import Image

from taichi_swim import runtime
from taichi_swim.render import (Camera, Renderer, Scene, VideoRecorder, draw_overlay, export_frame,
                                export_rollout, scene_to_trimesh, write_video)
from taichi_swim.render.renderer import LIGHT_DIR, ORBIT_PERIOD

REFERENCE = Path(__file__).parent / "data" / "render_reference.png"
W, H = 96, 72


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    if axis == "z":
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _wave(nx: int = 32, ny: int = 24, amplitude: float = 0.06) -> np.ndarray:
    x = -4.0 + (np.arange(nx) + 0.5) * 8.0 / nx
    y = -4.0 + (np.arange(ny) + 0.5) * 8.0 / ny
    gx, gy = np.meshgrid(x, y, indexing="ij")
    return amplitude * np.sin(2.2 * gx + 0.9 * gy)


def _reference_scene(**overrides) -> Scene:
    """Three boxes around the water line, a wave and the bar."""
    args = dict(
        centers=np.array([[0.0, 0.0, 2.0], [0.55, 0.1, 1.95], [-0.6, -0.3, 1.3]]),
        rotations=np.stack([_rot("z", 0.3), _rot("y", 0.5) @ _rot("z", -0.2), np.eye(3)]),
        half_extents=np.array([[0.3, 0.15, 0.1], [0.25, 0.07, 0.07], [0.18, 0.18, 0.18]]),
        eta=_wave(), bar_height=2.9)
    args.update(overrides)
    return Scene(**args)


REFERENCE_CAMERA = Camera(eye=(-1.6, -2.2, 2.9), target=(0.0, 0.0, 1.7))


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    runtime.ensure_init()
    return Renderer(W, H)


def _project(camera: Camera, renderer: Renderer, point) -> tuple[int, int]:
    """Pixel (row, column) of a world point."""
    forward, right, up = camera.basis()
    v = np.asarray(point, float) - np.asarray(camera.eye, float)
    tan_y = math.tan(math.radians(renderer.fov_deg) / 2)
    sx = v @ right / (v @ forward) / (tan_y * renderer.width / renderer.height)
    sy = v @ up / (v @ forward) / tan_y
    return int(round((1 - sy) / 2 * renderer.height - 0.5)), int(round((sx + 1) / 2 * renderer.width - 0.5))


def test_matches_reference_image(renderer):
    frame = renderer.render(_reference_scene(), REFERENCE_CAMERA)
    assert frame.shape == (H, W, 3) and frame.dtype == np.uint8
    reference = np.asarray(Image.open(REFERENCE).convert("RGB"))
    diff = np.abs(frame.astype(float) - reference)
    assert diff.mean() < 2.0, f"mean abs difference to the reference image {diff.mean():.2f}"
    assert (diff > 24).mean() < 0.005, f"{(diff > 24).mean():.2%} of the channels differ by more than 24"


def test_moving_a_box_changes_the_frame(renderer):
    scene = _reference_scene()
    moved = _reference_scene(centers=scene.centers + np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.4, 0.0, 0.3]]))
    a = renderer.render(scene, REFERENCE_CAMERA).astype(float)
    b = renderer.render(moved, REFERENCE_CAMERA).astype(float)
    changed = np.abs(a - b).max(axis=2) > 30
    assert changed.sum() > 40
    assert np.array_equal(a, renderer.render(scene, REFERENCE_CAMERA))  # deterministic


def _ripple(phase: float, n: int = 48) -> np.ndarray:
    """Short travelling ripple (amplitude 4 cm, wavelength 0.8 m along x) on an n x n grid."""
    x = -4.0 + (np.arange(n) + 0.5) * 8.0 / n
    gx, gy = np.meshgrid(x, x, indexing="ij")
    return 0.04 * np.sin(8.0 * gx + phase) * np.cos(5.6 * gy)


def test_waves_show_on_the_water_surface(renderer):
    camera = Camera(eye=(2.0, 2.5, 3.0), target=(2.0, 1.0, 2.0))  # only water, floor and a wall; no boxes
    empty = dict(centers=np.zeros((0, 3)), rotations=np.zeros((0, 3, 3)), half_extents=np.zeros((0, 3)))
    water = (slice(24, H), slice(0, W))  # below the far wall: all water surface
    flat = np.stack([renderer.render(Scene(**empty, eta=np.zeros((48, 48))), camera) for _ in range(4)])
    wavy = np.stack([renderer.render(Scene(**empty, eta=_ripple(k * np.pi / 2)), camera) for k in range(4)])
    flat, wavy = flat[:, water[0], water[1]].astype(float), wavy[:, water[0], water[1]].astype(float)
    # per-pixel variance over the wave phases: zero for still water, large for a moving ripple
    assert flat.var(axis=0).mean() == 0.0
    assert wavy.var(axis=0).mean() > 50.0

    def roughness(image):
        return np.abs(np.diff(image, axis=0)).mean() + np.abs(np.diff(image, axis=1)).mean()

    assert min(roughness(frame) for frame in wavy) > 1.3 * roughness(flat[0])
    assert np.abs(wavy[0] - flat[0]).mean() > 5.0


def test_water_tints_what_is_below_it_blue(renderer):
    camera = Camera(eye=(-2.0, -2.0, 4.0), target=(-1.0, -1.0, 0.0))
    empty = dict(centers=np.zeros((0, 3)), rotations=np.zeros((0, 3, 3)), half_extents=np.zeros((0, 3)))
    dry = renderer.render(Scene(**empty, water_level=None), camera).astype(float)
    wet = renderer.render(Scene(**empty), camera).astype(float)
    assert (wet[..., 2] - wet[..., 0]).mean() > (dry[..., 2] - dry[..., 0]).mean() + 20
    assert wet[..., 0].mean() < dry[..., 0].mean() - 20


def test_box_casts_a_shadow_on_the_floor(renderer):
    center = np.array([0.0, 0.0, 1.0])
    box = dict(centers=center[None], rotations=np.eye(3)[None], half_extents=np.array([[0.4, 0.4, 0.1]]),
               water_level=None)
    camera = Camera(eye=(0.0, -3.0, 3.5), target=(0.0, 0.0, 0.0))
    light = np.asarray(LIGHT_DIR) / np.linalg.norm(LIGHT_DIR)
    shadow = _project(camera, renderer, center - center[2] / light[2] * light)
    lit = _project(camera, renderer, (2.0, -1.5, 0.0))
    with_box = renderer.render(Scene(**box), camera).astype(float).sum(axis=2)
    no_box = renderer.render(Scene(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), water_level=None),
                             camera).astype(float).sum(axis=2)
    assert with_box[shadow] < 0.75 * with_box[lit]
    assert with_box[shadow] < 0.6 * no_box[shadow]
    assert with_box[lit] == no_box[lit]


def test_box_rotation_is_geometry_not_appearance(renderer):
    """A box turned 90 deg about z with swapped extents, or half a turn about x, is the same solid."""
    box = dict(centers=np.array([[0.3, 0.2, 2.0]]), colors=np.array([[0.9, 0.5, 0.2]]))
    a = renderer.render(Scene(**box, rotations=np.eye(3)[None], half_extents=np.array([[0.4, 0.15, 0.25]])),
                        REFERENCE_CAMERA)
    b = renderer.render(Scene(**box, rotations=_rot("z", np.pi / 2)[None], half_extents=np.array([[0.15, 0.4, 0.25]])),
                        REFERENCE_CAMERA)
    flip = np.diag([1.0, -1.0, -1.0])[None]
    c = renderer.render(Scene(**box, rotations=flip, half_extents=np.array([[0.4, 0.15, 0.25]])), REFERENCE_CAMERA)
    for other in (b, c):
        assert (np.abs(a.astype(int) - other).max(axis=2) > 8).mean() < 0.002


def test_more_boxes_than_the_initial_capacity(renderer):
    n = 40
    rng = np.random.default_rng(1)
    scene = Scene(rng.uniform(-1, 1, (n, 3)) + [0, 0, 2.0], np.stack([_rot("z", a) for a in rng.uniform(0, 3, n)]),
                  rng.uniform(0.05, 0.15, (n, 3)), colors=rng.uniform(0, 1, (n, 3)))
    few = Scene(scene.centers[:3], scene.rotations[:3], scene.half_extents[:3], colors=scene.colors[:3])
    assert not np.array_equal(renderer.render(scene, REFERENCE_CAMERA), renderer.render(few, REFERENCE_CAMERA))


def test_scene_and_camera_validation():
    with pytest.raises(ValueError):
        Scene(np.zeros((2, 3)), np.zeros((1, 3, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError):
        Scene(np.zeros((1, 3)), np.eye(3)[None], np.ones((1, 3)), eta=np.zeros((1, 5)))
    with pytest.raises(ValueError):
        Scene(np.zeros((1, 3)), np.eye(3)[None], np.ones((1, 3)), colors=np.ones((2, 3)))
    with pytest.raises(ValueError):
        Camera.follow((0, 0, 2), mode="top")
    with pytest.raises(ValueError):
        Camera.follow((0, 0, 2), distance=0.0)
    with pytest.raises(ValueError):
        Camera(eye=(1, 1, 1), target=(1, 1, 1)).basis()
    with pytest.raises(ValueError):
        Renderer(0, 10)


def test_follow_camera_modes():
    target = np.array([1.0, 2.0, 2.0])
    side, front = Camera.follow(target, "side"), Camera.follow(target, "front", distance=5.0)
    forward, _, up = side.basis()
    assert forward[1] > 0.9 and abs(forward[0]) < 1e-9 and up[2] > 0.9
    forward, _, _ = front.basis()
    assert forward[0] < -0.9 and abs(forward[1]) < 1e-9
    assert np.isclose(np.linalg.norm(np.subtract(front.eye, target)), 5.0)
    assert np.allclose(Camera.follow(target, "orbit", t=0.0).eye, side.eye)
    quarter = Camera.follow(target, "orbit", t=ORBIT_PERIOD / 4).basis()[0]
    assert quarter[0] > 0.9
    assert np.allclose(Camera.follow(target, "orbit", t=ORBIT_PERIOD).eye, side.eye)


def test_overlay_draws_text_and_indicator():
    frame = np.full((H, W, 3), 100, np.uint8)
    up = draw_overlay(frame, ["t=1.25 s", "R=3.4"], head_above_water=True)
    down = draw_overlay(frame, ["t=1.25 s"], head_above_water=False)
    plain = draw_overlay(frame, [], head_above_water=None)
    assert np.all(frame == 100)  # input untouched
    assert np.array_equal(plain, frame)
    assert (up[:24, :40] == 255).all(axis=2).sum() > 20  # white text top left
    corner = (slice(4, 8), slice(W - 8, W - 4))
    assert (up[corner][..., 1] > 150).all() and (up[corner][..., 0] < 100).all()  # green
    assert (down[corner][..., 0] > 150).all() and (down[corner][..., 1] < 100).all()  # red
    with pytest.raises(ValueError):
        draw_overlay(frame.astype(float), [], None)


def _frames(n: int, h: int = H, w: int = W) -> list[np.ndarray]:
    frames = []
    for k in range(n):
        frame = np.zeros((h, w, 3), np.uint8)
        frame[..., 0] = 10 * k
        frame[:, : (k + 1) * w // n, 1] = 200
        frames.append(frame)
    return frames


def test_mp4_round_trip(tmp_path):
    frames = _frames(12)
    path = write_video(frames, tmp_path / "clip.mp4", fps=48)
    decoded = iio.imread(path, plugin="FFMPEG", index=None)
    assert decoded.shape == (12, H, W, 3)
    assert np.abs(decoded.astype(float) - np.stack(frames)).mean() < 6


def test_mp4_pads_odd_sizes(tmp_path):
    path = write_video(_frames(3, 71, 95), tmp_path / "odd.mp4")
    assert iio.imread(path, plugin="FFMPEG", index=None).shape == (3, 72, 96, 3)
    path = write_video(_frames(3, 71, 95), tmp_path / "mb16.mp4", macro_block_size=16)
    assert iio.imread(path, plugin="FFMPEG", index=None).shape == (3, 80, 96, 3)


def test_gif_round_trip(tmp_path):
    frames = _frames(6)
    path = write_video(frames, tmp_path / "clip.gif", fps=10)
    decoded = iio.imread(path, index=None)
    assert decoded.shape[:3] == (6, H, W)
    assert np.abs(decoded[..., :3].astype(float) - np.stack(frames)).mean() < 6


def test_video_recorder_streams(tmp_path):
    with VideoRecorder(tmp_path / "stream.mp4", fps=24) as recorder:
        for frame in _frames(5):
            recorder.add(frame)
    assert recorder.frames_written == 5
    assert iio.imread(tmp_path / "stream.mp4", plugin="FFMPEG", index=None).shape[0] == 5


def test_video_bad_input(tmp_path):
    with pytest.raises(ValueError, match="extension"):
        write_video(_frames(2), tmp_path / "clip.avi")
    with pytest.raises(ValueError, match="no frames"):
        write_video([], tmp_path / "empty.mp4")
    assert not (tmp_path / "empty.mp4").exists()
    with pytest.raises(ValueError, match="shape"):
        write_video([_frames(1)[0], _frames(1, 40, 40)[0]], tmp_path / "mixed.mp4")
    assert not (tmp_path / "mixed.mp4").exists()
    with pytest.raises(ValueError, match="uint8"):
        write_video([np.zeros((8, 8, 3))], tmp_path / "float.gif")


def test_trimesh_export(tmp_path):
    scene = _reference_scene()
    meshes = scene_to_trimesh(scene)
    assert set(meshes.geometry) == {"box_000", "box_001", "box_002", "floor", "water", "bar"}
    water = meshes.geometry["water"]
    assert np.isclose(water.vertices[:, 2].max(), 2.0 + scene.eta.max())
    assert np.allclose(water.bounds[:, :2], [[-4, -4], [4, 4]])
    loaded = trimesh.load(export_frame(scene, tmp_path / "frame.glb"))
    assert len(loaded.geometry) == 6
    dry = _reference_scene(water_level=None, bar_height=None)
    assert len(trimesh.load(export_frame(dry, tmp_path / "dry.glb")).geometry) == 4
    assert (tmp_path / "dry.glb").stat().st_size > 0
    assert export_frame(scene, tmp_path / "frame.obj").stat().st_size > 0
    paths = export_rollout([scene, dry], tmp_path / "rollout")
    assert [p.name for p in paths] == ["frame_00000.glb", "frame_00001.glb"]
    with pytest.raises(ValueError):
        export_frame(scene, tmp_path / "frame.stl")


if __name__ == "__main__" and "--regenerate" in sys.argv:
    runtime.init(precision="float32")
    REFERENCE.parent.mkdir(exist_ok=True)
    Image.fromarray(Renderer(W, H).render(_reference_scene(), REFERENCE_CAMERA)).save(REFERENCE)
    print(f"wrote {REFERENCE}")
