"""Renderer and video-writer throughput.

Scene: a 16-box humanoid-like figure swimming at the surface, a wavy 48x48 height field, follow camera
orbiting the figure. Prints frames per second of ``Renderer.render`` alone at 320x240 and 640x480 and the
cost of writing a 240-frame 320x240 MP4.

    python benchmarks/bench_render.py [--threads N] [--precision float32|float64] [--frames 60]
"""
import argparse
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from taichi_swim import runtime
from taichi_swim.render import Camera, Renderer, Scene, write_video

# (name, centre in the body frame (m), half extents (m)); body lies along +x, face down at the surface.
_BODY = [
    ("pelvis", (0.00, 0.00, 0.00), (0.10, 0.15, 0.09)), ("abdomen", (0.20, 0.00, 0.00), (0.10, 0.14, 0.09)),
    ("chest", (0.42, 0.00, 0.00), (0.12, 0.17, 0.10)), ("head", (0.68, 0.00, 0.00), (0.10, 0.08, 0.09)),
    ("upper_arm_r", (0.72, -0.22, 0.00), (0.15, 0.05, 0.05)), ("lower_arm_r", (1.00, -0.22, 0.00), (0.13, 0.04, 0.04)),
    ("hand_r", (1.20, -0.22, 0.00), (0.07, 0.04, 0.02)), ("upper_arm_l", (0.30, 0.26, -0.05), (0.15, 0.05, 0.05)),
    ("lower_arm_l", (0.05, 0.28, -0.08), (0.13, 0.04, 0.04)), ("hand_l", (-0.14, 0.28, -0.10), (0.07, 0.04, 0.02)),
    ("thigh_r", (-0.30, -0.09, 0.00), (0.20, 0.07, 0.07)), ("shin_r", (-0.70, -0.09, 0.03), (0.20, 0.05, 0.05)),
    ("foot_r", (-0.95, -0.09, 0.05), (0.05, 0.05, 0.10)), ("thigh_l", (-0.30, 0.09, 0.00), (0.20, 0.07, 0.07)),
    ("shin_l", (-0.70, 0.09, -0.03), (0.20, 0.05, 0.05)), ("foot_l", (-0.95, 0.09, -0.05), (0.05, 0.05, 0.10)),
]


def humanoid_scene(t: float, nx: int = 48) -> Scene:
    """The 16-box swimmer at time t (s), gliding along +x with a wavy surface."""
    local = np.array([c for _, c, _ in _BODY])
    roll = 0.3 * math.sin(2.0 * t)
    c, s = math.cos(roll), math.sin(roll)
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    origin = np.array([-1.0 + 0.5 * t, 0.0, 1.95])
    x = -4.0 + (np.arange(nx) + 0.5) * 8.0 / nx
    gx, gy = np.meshgrid(x, x, indexing="ij")
    eta = 0.04 * np.sin(3.0 * gx - 2.0 * t) + 0.02 * np.cos(4.0 * gy + 1.3 * gx + 3.0 * t)
    return Scene(centers=origin + local @ rotation.T, rotations=np.repeat(rotation[None], len(_BODY), axis=0),
                 half_extents=np.array([h for _, _, h in _BODY]), eta=eta)


def bench_render(width: int, height: int, frames: int) -> tuple[float, float]:
    """(frames per second, CPU ms per frame summed over threads) of Renderer.render alone, after one
    warm-up frame. On a shared machine the CPU time is the steadier of the two."""
    renderer = Renderer(width, height)
    scenes = [humanoid_scene(k / 48.0) for k in range(frames)]
    cameras = [Camera.follow(scene.centers[0], mode="orbit", t=k / 48.0) for k, scene in enumerate(scenes)]
    renderer.render(scenes[0], cameras[0])
    start, cpu = time.perf_counter(), time.process_time()
    for scene, camera in zip(scenes, cameras):
        renderer.render(scene, camera)
    return frames / (time.perf_counter() - start), 1000.0 * (time.process_time() - cpu) / frames


def bench_mp4(n_frames: int = 240) -> float:
    """Seconds to write n_frames pre-rendered 320x240 frames to an MP4."""
    renderer = Renderer(320, 240)
    frames = [renderer.render(scene, Camera.follow(scene.centers[0], "side"))
              for scene in (humanoid_scene(k / 48.0) for k in range(0, n_frames, 8))]
    frames = [frames[k // 8] for k in range(n_frames)]
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        write_video(frames, Path(tmp) / "bench.mp4", fps=48)
        return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=None, help="Taichi CPU threads (default: all cores)")
    parser.add_argument("--precision", default="float32", choices=["float32", "float64"])
    parser.add_argument("--frames", type=int, default=60, help="frames timed per resolution")
    args = parser.parse_args()
    runtime.init(precision=args.precision, num_threads=args.threads)
    start = time.perf_counter()
    Renderer(32, 24).render(humanoid_scene(0.0), Camera.follow((0, 0, 2), "side"))
    print(f"warm-up (kernel compile or cache load): {time.perf_counter() - start:.2f} s; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
    for width, height in ((320, 240), (640, 480)):
        fps, cpu_ms = bench_render(width, height, args.frames)
        print(f"render {width}x{height}: {fps:.1f} fps ({cpu_ms:.1f} ms CPU per frame)")
    seconds = bench_mp4()
    print(f"write 240-frame 320x240 MP4: {seconds:.2f} s ({1000 * seconds / 240:.2f} ms/frame)")


if __name__ == "__main__":
    main()
