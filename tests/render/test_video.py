"""Tests of rfs_swarm_env.render.video: mp4 round trips, streaming, errors, the missing extra."""

from __future__ import annotations

import gc
import sys
import warnings

import numpy as np
import pytest

from rfs_swarm_env.render.renderer import SwarmRenderer
from rfs_swarm_env.render.scene import Scene
from rfs_swarm_env.render.video import VideoWriter, write_video

BOUNDS = (0.0, 10.0, 0.0, 10.0)


def scene(positions: object = (), labels: object = (), **kw: object) -> Scene:
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    grp = np.asarray(labels, dtype=np.int64).reshape(-1)
    return Scene(BOUNDS, pos, grp, kw.pop("n_groups", 2), **kw)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- video
def read_video(path: object) -> np.ndarray:
    """Decode an mp4 with imageio (whose ffmpeg reader leaves its pipes to the collector)."""
    import imageio.v3 as iio

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResourceWarning)
        video = iio.imread(path, plugin="FFMPEG")
        gc.collect()
    return video


def test_write_video_round_trip(tmp_path: object) -> None:
    r = SwarmRenderer("rgb_array", 96, 64)
    frames = [r.render(scene([[1.0 + i, 5.0]], [0])) for i in range(7)]
    path = write_video(frames, tmp_path / "sub" / "swarm.mp4", fps=10)  # type: ignore[operator]
    assert path.stat().st_size > 0
    video = read_video(path)
    assert video.shape == (7, 64, 96, 3)
    # lossy, but the agent's blue must be where it was drawn
    err = np.abs(video.astype(int) - np.stack(frames).astype(int)).mean()
    assert err < 8


def test_write_video_streams_a_generator_and_pads_odd_sizes(tmp_path: object) -> None:
    frames = (np.full((33, 51, 3), 10 * i, np.uint8) for i in range(4))
    path = write_video(frames, tmp_path / "odd.mp4", fps=5)  # type: ignore[operator]
    video = read_video(path)
    assert video.shape == (4, 34, 52, 3)


def test_video_writer_errors(tmp_path: object) -> None:
    with pytest.raises(ValueError, match="no frames"):
        write_video([], tmp_path / "none.mp4")  # type: ignore[operator]
    with pytest.raises(ValueError, match="uint8"):
        write_video([np.zeros((8, 8, 3))], tmp_path / "f.mp4")  # type: ignore[operator]
    with pytest.raises(ValueError, match="same size"):
        write_video(
            [np.zeros((8, 8, 3), np.uint8), np.zeros((10, 8, 3), np.uint8)],
            tmp_path / "g.mp4",  # type: ignore[operator]
        )
    with pytest.raises(ValueError, match="fps"):
        VideoWriter(tmp_path / "h.mp4", fps=0)  # type: ignore[operator]


def test_missing_imageio_ffmpeg_names_the_video_extra(
    tmp_path: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(ImportError, match=r"the 'video' extra .*pip install -e \"\.\[video\]\""):
        write_video([np.zeros((8, 8, 3), np.uint8)], tmp_path / "x.mp4")  # type: ignore[operator]
