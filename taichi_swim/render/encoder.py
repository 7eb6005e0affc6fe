"""Streaming video writers: MP4 (libx264) or GIF, chosen by the file extension.

Both go through the ffmpeg binary bundled with imageio-ffmpeg; frames are piped to it one at a time, so a
recording never holds more than one frame in memory. H.264 with yuv420p needs even frame sizes, so frames
whose height or width is not a multiple of ``macro_block_size`` (default 2) are padded at the bottom and
right by repeating the edge pixels (never resized); a decoded even-sized video has exactly the input size.
Pass ``macro_block_size=16`` for players that want 16-pixel blocks. GIFs are written with a palette per
frame and are never padded; GIF frame delays are whole centiseconds, so 48 fps plays at 50 fps.
"""
from collections.abc import Iterable
from pathlib import Path

import imageio_ffmpeg
import numpy as np

FORMATS = (".mp4", ".gif")


def _video_format(path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"unknown video extension {suffix!r} for {str(path)!r}; use one of {FORMATS}")
    return suffix


class VideoRecorder:
    """Write frames (H, W, 3) uint8 to ``path`` (.mp4 or .gif) at ``fps`` frames per second, as they come.

    Use as a context manager, or call ``close()``. Every frame must have the size of the first one; closing
    a recorder that got no frame raises ValueError (and writes no file).
    """

    def __init__(self, path, fps: float = 48, macro_block_size: int = 2):
        self.path = Path(path)
        self.format = _video_format(path)
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if macro_block_size < 1:
            raise ValueError(f"macro_block_size must be >= 1, got {macro_block_size}")
        self.fps = float(fps)
        self.macro_block_size = int(macro_block_size) if self.format == ".mp4" else 1
        self.frame_shape = None
        self.frames_written = 0
        self._writer = None
        self._closed = False

    def __enter__(self) -> "VideoRecorder":
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:  # keep the original error; drop the partial file
            self._abort()
        return False

    def _open(self, height: int, width: int):
        block = self.macro_block_size
        size = (width + (-width) % block, height + (-height) % block)
        if self.format == ".mp4":
            params = dict(codec="libx264", pix_fmt_out="yuv420p", quality=7,
                          output_params=["-preset", "veryfast"])
        else:
            params = dict(codec="gif", pix_fmt_out="pal8", quality=None,
                          output_params=["-filter_complex",
                                         "split[a][b];[a]palettegen=stats_mode=single[p];[b][p]paletteuse=new=1",
                                         "-loop", "0"])
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = imageio_ffmpeg.write_frames(str(self.path), size, fps=self.fps, macro_block_size=1,
                                                   ffmpeg_log_level="error", **params)
        self._writer.send(None)  # start ffmpeg
        self._pad = (size[1] - height, size[0] - width)

    def add(self, frame) -> None:
        """Append one (H, W, 3) uint8 frame."""
        if self._closed:
            raise ValueError("recorder is closed")
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"frames must be (H, W, 3) uint8 arrays, got shape {frame.shape} dtype {frame.dtype}")
        if self.frame_shape is None:
            self.frame_shape = frame.shape
            self._open(frame.shape[0], frame.shape[1])
        elif frame.shape != self.frame_shape:
            raise ValueError(f"frame {self.frames_written} has shape {frame.shape}, expected {self.frame_shape}")
        if any(self._pad):
            frame = np.pad(frame, ((0, self._pad[0]), (0, self._pad[1]), (0, 0)), mode="edge")
        self._writer.send(np.ascontiguousarray(frame))
        self.frames_written += 1

    def close(self) -> None:
        """Finish the file. Raises ValueError if no frame was added."""
        if self._closed:
            return
        self._closed = True
        if self._writer is None:
            raise ValueError(f"no frames were added; {str(self.path)!r} not written")
        self._writer.close()

    def _abort(self):
        self._closed = True
        if self._writer is not None:
            self._writer.close()
            self.path.unlink(missing_ok=True)


def write_video(frames: Iterable, path, fps: float = 48, macro_block_size: int = 2) -> Path:
    """Write an iterable of (H, W, 3) uint8 frames to ``path`` (.mp4 or .gif); returns the path.

    Raises ValueError on an unknown extension, no frames, or frames of different sizes.
    """
    with VideoRecorder(path, fps=fps, macro_block_size=macro_block_size) as recorder:
        for frame in frames:
            recorder.add(frame)
    return recorder.path
