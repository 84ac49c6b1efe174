"""Tests of the ``rfs-swarm`` command line and of video recording of the environment."""

from __future__ import annotations

import gc
import io
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from rfs_swarm_env import cli
from rfs_swarm_env.cli import (
    build_parser,
    main,
    make_policy,
    run_demo,
    run_info,
    zero_action,
)

ENV_ID = "RFSSwarm-v0"


def n_video_frames(path: Path) -> int:
    """Decode an mp4 with imageio (whose ffmpeg reader leaves its pipes to the collector)."""
    import imageio.v3 as iio

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResourceWarning)
        video = iio.imread(path, plugin="FFMPEG")
        gc.collect()
    return int(video.shape[0])


def test_set_overrides_reach_the_env(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--set KEY=VALUE`` values are parsed as JSON where they parse, else kept as strings."""
    seen = []
    monkeypatch.setattr(cli, "run_demo", lambda *a, env_kwargs, **kw: seen.append(env_kwargs))
    sets = ["n_agents=50", "observer=per_agent", "birth.enabled=false", "x=[1,2]"]
    assert main(["demo", *(a for s in sets for a in ("--set", s))]) == 0
    assert seen == [{"n_agents": 50, "observer": "per_agent", "birth.enabled": False, "x": [1, 2]}]
    assert main(["demo", "--set", "n_agents"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err


def test_parser_defaults() -> None:
    args = build_parser().parse_args(["demo"])
    assert (args.env_id, args.policy, args.video, args.no_video) == (
        ENV_ID,
        "auto",
        "swarm.mp4",
        False,
    )


def test_bad_arguments_exit_with_status_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--steps", "0", "--no-video"]) == 2
    assert "steps" in capsys.readouterr().err
    assert main(["demo", "--steps", "1", "--no-video", "--set", "no_such_key=1"]) == 2
    assert "no_such_key" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["demo", "--policy", "clever"])


def test_demo_writes_a_video_and_prints_a_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "demo" / "swarm.mp4"
    status = main(["demo", "--steps", "5", "--seed", "3", "--policy", "zero", "--video", str(path)])
    assert status == 0
    assert path.stat().st_size > 0
    assert n_video_frames(path) == 6  # the reset frame + one per step
    text = capsys.readouterr().out
    assert "steps=5" in text and "policy=zero" in text and str(path) in text
    assert "final divergence=" in text and "agents alive=" in text


def test_demo_auto_picks_the_mpc_policy_and_is_reproducible() -> None:
    sink = io.StringIO()
    first = run_demo(ENV_ID, steps=3, seed=7, video=None, out=sink)
    second = run_demo(ENV_ID, steps=3, seed=7, video=None, out=sink)
    try:
        from rfs_swarm_env.control.policies import RFSMPCPolicy  # noqa: F401

        expected = "mpc"
    except ImportError:
        expected = "zero"
    assert first[0]["policy"] == expected
    assert first[0]["steps"] == 3
    assert first[0]["return"] == second[0]["return"]
    assert first[0]["divergence"] == second[0]["divergence"]
    assert np.isfinite(first[0]["return"])


def test_random_policy_is_seeded() -> None:
    import gymnasium as gym

    env = gym.make(ENV_ID)
    _, act = make_policy("random", env, seed=5)
    a = act(None)
    _, act2 = make_policy("random", env, seed=5)
    np.testing.assert_array_equal(a, act2(None))
    assert env.action_space.contains(a)
    env.close()
    with pytest.raises(ValueError, match="policy"):
        make_policy("best", env)


def test_info_lists_the_registered_environments() -> None:
    sink = io.StringIO()
    ids = run_info(out=sink)
    assert ENV_ID in ids
    text = sink.getvalue()
    assert ENV_ID in text and "n_agents=" in text and "observer" in text
    sink = io.StringIO()
    run_info(ENV_ID, out=sink)
    assert "action space" in sink.getvalue()


def test_record_video_wrapper_writes_an_mp4(tmp_path: Path) -> None:
    import gymnasium as gym
    from gymnasium.wrappers import RecordVideo

    env = gym.make(ENV_ID, render_mode="rgb_array")
    folder = tmp_path / "videos"
    env = RecordVideo(env, str(folder), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    for _ in range(4):
        env.step(np.zeros(env.action_space.shape, dtype=env.action_space.dtype))
    env.close()
    videos = sorted(folder.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 0
    assert n_video_frames(videos[0]) == 5


def test_console_script_runs_headless(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    video = tmp_path / "cli.mp4"
    cmd = [sys.executable, "-m", "rfs_swarm_env.cli", "demo", "--steps", "3", "--video", str(video)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "episode 0:" in out.stdout
    assert video.stat().st_size > 0


def test_auto_policy_falls_back_to_zero(monkeypatch: pytest.MonkeyPatch) -> None:
    import gymnasium as gym

    import rfs_swarm_env.control.policies as policies

    env = gym.make(ENV_ID)

    class Broken:
        def __init__(self, *args: object, **kwargs: object) -> None:
            raise ValueError("cannot drive this env")

    monkeypatch.setattr(policies, "RFSMPCPolicy", Broken)
    name, act = make_policy("auto", env)
    assert name == "zero"
    assert act(None).shape == env.action_space.shape
    np.testing.assert_array_equal(act(None), zero_action(env))
    with pytest.raises(ValueError, match="cannot drive"):
        make_policy("mpc", env)
    monkeypatch.setitem(sys.modules, "rfs_swarm_env.control.policies", None)  # not importable
    assert make_policy("auto", env)[0] == "zero"
    with pytest.raises(RuntimeError, match="not available"):
        make_policy("mpc", env)
    env.close()


def test_zero_action_uses_the_env_method_when_there_is_one() -> None:
    import gymnasium as gym
    from gymnasium import spaces

    class Plain:
        action_space = spaces.Box(-1.0, 1.0, (3, 2), np.float32)

    class WithGains(Plain):
        action_space = spaces.Box(-1.0, 1.0, (3, 4), np.float32)

        def zero_action(self) -> np.ndarray:
            return np.tile(np.array([0.0, 0.0, -1.0, -1.0], np.float32), (3, 1))

    np.testing.assert_array_equal(zero_action(Plain()), np.zeros((3, 2), np.float32))
    np.testing.assert_array_equal(zero_action(WithGains())[:, 2:], -np.ones((3, 2)))
    env = gym.make(ENV_ID)  # through the wrappers: env.unwrapped's method, if it has one
    expected = getattr(env.unwrapped, "zero_action", None)
    want = expected() if callable(expected) else np.zeros(env.action_space.shape)
    np.testing.assert_array_equal(zero_action(env), want)
    env.close()
