"""Offscreen rendering of pool scenes: CPU ray-caster, text overlay, MP4/GIF writers, trimesh export."""
from .export import export_frame, export_rollout, scene_to_trimesh
from .renderer import Camera, Renderer, Scene, draw_overlay
from .encoder import VideoRecorder, write_video

__all__ = ["Camera", "Renderer", "Scene", "VideoRecorder", "draw_overlay", "export_frame", "export_rollout",
           "scene_to_trimesh", "write_video"]
