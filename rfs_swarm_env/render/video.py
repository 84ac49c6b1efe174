"""mp4 output: the streaming :class:`VideoWriter` and :func:`write_video` (imageio-ffmpeg, the
``video`` extra)."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path
from types import ModuleType, TracebackType
from typing import Any

import numpy as np

__all__ = ["VideoWriter", "write_video"]


def _import_imageio_ffmpeg() -> ModuleType:
    from rfs_swarm_env.utils.extras import require_extra

    require_extra("video", "writing videos")  # MissingExtraError, one line naming the extra
    import imageio_ffmpeg

    return imageio_ffmpeg


class VideoWriter:
    """Stream RGB frames to an mp4 (H.264, yuv420p) with imageio-ffmpeg; O(1) memory.

    Use as a context manager::

        with VideoWriter("swarm.mp4", fps=30) as video:
            video.append(frame)          # (H, W, 3) uint8, all frames the same size

    Odd frame sizes are padded by one white row/column (H.264 needs even sizes).

    Parameters
    ----------
    path : str or Path
        Output file; its parent directory is created if missing.
    fps : float
        Frames per second, > 0.
    quality : int
        imageio-ffmpeg quality 0..10 (10 best).
    """

    def __init__(self, path: str | os.PathLike[str], fps: float = 30, *, quality: int = 7) -> None:
        if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if not (isinstance(quality, int) and 0 <= quality <= 10):
            raise ValueError(f"quality must be an int in [0, 10], got {quality!r}")
        self.path = Path(path)
        self.fps = float(fps)
        self.quality = quality
        self.n_frames = 0
        self._gen: Any = None
        self._shape: tuple[int, int] | None = None

    def append(self, frame: np.ndarray) -> None:
        """Add one ``(H, W, 3)`` uint8 frame."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(
                f"frames must be (H, W, 3) uint8 arrays, got shape {frame.shape} "
                f"dtype {frame.dtype}"
            )
        if frame.shape[0] < 2 or frame.shape[1] < 2:
            raise ValueError(f"frames must be at least 2 x 2 px, got {frame.shape[:2]}")
        if self._shape is None:
            self._start(frame.shape[0], frame.shape[1])
        elif frame.shape[:2] != self._shape:
            raise ValueError(
                f"all frames must have the same size; first was {self._shape}, "
                f"frame {self.n_frames} is {frame.shape[:2]}"
            )
        h, w = frame.shape[0], frame.shape[1]
        if h % 2 or w % 2:
            frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), constant_values=255)
        self._gen.send(np.ascontiguousarray(frame))
        self.n_frames += 1

    def _start(self, h: int, w: int) -> None:
        iio = _import_imageio_ffmpeg()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._shape = (h, w)
        self._gen = iio.write_frames(
            str(self.path),
            (w + w % 2, h + h % 2),
            fps=self.fps,
            codec="libx264",
            pix_fmt_out="yuv420p",
            quality=self.quality,
            macro_block_size=1,
            ffmpeg_log_level="error",
        )
        self._gen.send(None)

    def close(self) -> Path:
        """Finish the file and return its path. Raises ValueError if no frame was written."""
        if self._gen is not None:
            self._gen.close()
            self._gen = None
        if self.n_frames == 0:
            raise ValueError(f"no frames were written to {self.path}")
        return self.path

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        elif self._gen is not None:
            self._gen.close()
            self._gen = None


def write_video(
    frames: Iterable[np.ndarray], path: str | os.PathLike[str], fps: float = 30
) -> Path:
    """Encode ``(H, W, 3)`` uint8 frames to an mp4 (H.264) at ``fps``; return the path.

    ``frames`` may be any iterable (a list or a generator: frames are streamed, not stored).
    Needs imageio-ffmpeg (the ``video`` extra); raises ImportError naming it otherwise, and
    ValueError for no frames, mismatched sizes or non-uint8 frames.
    """
    with VideoWriter(path, fps) as video:
        for frame in frames:
            video.append(frame)
    return video.path
