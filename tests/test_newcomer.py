"""What a new user meets first: the README's commands, every script's ``--help``, the episode
length, the import-free forms, and one readable line when an extra is missing (issue 9)."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
SCRIPTS = sorted((ROOT / "baselines").glob("*.py"))


def _run(*args: str, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    env_vars = {"SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)}
    import os

    return subprocess.run(
        args,
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        env={**os.environ, **env_vars},
    )


def _load_script(name: str):
    path = ROOT / "baselines" / f"{name}.py"
    sys.path.insert(0, str(path.parent))
    spec = importlib.util.spec_from_file_location(f"newcomer_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _hide(monkeypatch: pytest.MonkeyPatch, *modules: str) -> None:
    """Make ``modules`` unimportable, as in a core-only install."""
    for name in modules:
        monkeypatch.setitem(sys.modules, name, None)


# --------------------------------------------------------------------------- --help everywhere
@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_every_script_has_a_help(script: Path) -> None:
    out = _run(sys.executable, str(script), "--help")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage:")


def test_rfs_swarm_help() -> None:
    for args in ((), ("demo",), ("info",)):
        out = _run(sys.executable, "-m", "rfs_swarm_env.cli", *args, "--help")
        assert out.returncode == 0, out.stderr
        assert "usage: rfs-swarm" in out.stdout


def test_evaluate_help_lists_the_policy_kinds() -> None:
    text = _load_script("evaluate").build_parser().format_help()
    for kind in ("ppo:RUN", "mpc", "dmpc", "zero", "random", "zero_action()"):
        assert kind in text
    assert "--no-plots" in text


def test_train_ppo_help_shows_defaults_and_units() -> None:
    text = " ".join(_load_script("train_ppo").build_parser().format_help().split())
    for default in ("runs/ppo", "0.0002", "(default: 128)", "(default: 10)", "500000"):
        assert default in text, default
    assert "decisions" in text and "parallel-env steps" in text
    assert "the unit of --total-timesteps" in text  # --eval-freq, --checkpoint-freq


def test_reproduce_paper_defaults_to_a_fresh_folder(tmp_path: Path) -> None:
    mod = _load_script("reproduce_paper")
    parser = mod.build_parser()
    folder = mod.output_folder(parser.parse_args([]))
    assert folder.startswith("runs") and "paper-" in folder
    assert mod.output_folder(parser.parse_args(["--update-docs"])) == str(Path("docs", "paper"))
    assert mod.output_folder(parser.parse_args(["--out", str(tmp_path)])) == str(tmp_path)
    with pytest.raises(SystemExit):
        parser.parse_args(["--out", "x", "--update-docs"])


# --------------------------------------------------------------------------- README
def test_readme_forms_of_make_are_the_ones_that_work() -> None:
    assert 'gym.make("rfs_swarm_env:RFSSwarm-v0")' in README
    assert "gymnasium.envs" not in (ROOT / "pyproject.toml").read_text()  # never loaded
    code = (
        "import gymnasium as gym, sys\n"
        "try:\n"
        "    gym.make('RFSSwarm-v0')\n"
        "    print('bare works')\n"
        "except gym.error.Error:\n"
        "    print('bare fails')\n"
        "env = gym.make('rfs_swarm_env:RFSSwarm-v0', observer='none', max_steps=3)\n"
        "env.reset(seed=0)\n"
        "import pettingzoo, rfs_swarm_env\n"
        "pettingzoo.make('parallel', 'rfs_swarm_env/rfs_swarm-v0', n_agents=5)\n"
        "print('ok')\n"
    )
    out = _run(sys.executable, "-c", code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["bare", "fails", "ok"]  # what the README says


def test_readme_states_the_ci_steps_and_slow_marker_truthfully() -> None:
    ci = (ROOT / ".ci" / "run").read_text()
    assert "exactly these two steps" not in README
    for step in ("pytest -q", "ruff check", "ruff format --check"):
        assert step in ci
    slow = _run(sys.executable, "-m", "pytest", "--collect-only", "-q", "-m", "slow")
    n_slow = re.search(r"(\d+)(?:/\d+)? tests? (?:collected|selected)", slow.stdout)
    if "-m slow" in README:
        assert n_slow is not None and int(n_slow.group(1)) > 0, slow.stdout[-500:]


def test_demo_output_is_ignored_by_git() -> None:
    out = _run("git", "check-ignore", "-q", "swarm.mp4")
    assert out.returncode == 0


def test_demo_prints_compile_time_apart_and_the_zero_control_divergence(tmp_path: Path) -> None:
    import io

    from rfs_swarm_env.cli import run_demo

    buf = io.StringIO()
    (s,) = run_demo(policy="random", steps=6, video=None, out=buf, env_kwargs={"observer": "none"})
    text = buf.getvalue()
    assert "reset + first step" in text and "steps/s" in text
    assert "zero control, same seed:" in text
    assert s["zero_divergence"] is not None and np.isfinite(s["zero_divergence"])
    assert s["first_step_s"] > 0 and s["steps_per_s"] > 0


# --------------------------------------------------------------------------- episode length
def test_max_steps_is_the_episode_length_for_gym_make() -> None:
    import gymnasium as gym

    import rfs_swarm_env  # noqa: F401

    for n in (13, 230):
        env = gym.make("RFSSwarm-v0", max_steps=n, observer="none", n_agents=6, birth_rate=0.0)
        env.reset(seed=0)
        zero = np.zeros(env.action_space.shape, env.action_space.dtype)
        steps = 1
        while not any(env.step(zero)[2:4]):
            steps += 1
        assert steps == n


def test_formation_counts_are_never_silently_ignored() -> None:
    import gymnasium as gym

    env = gym.make("rfs_swarm_env:RFSSwarm-v0", formation_preset="triangle", observer="none")
    assert env.unwrapped.config.formation.n_targets == 3
    assert env.unwrapped.observation_layout.n_targets == 3
    with pytest.raises(ValueError, match=r"formation\.n_targets"):
        gym.make("rfs_swarm_env:RFSSwarm-v0", **{"formation.n_targets": 6})


# --------------------------------------------------------------------------- core-only install
ONE_LINE = re.compile(
    r"needs the '(\w+)' extra \(\w+ is not installed\): pip install -e \"\.\[\1\]\""
)


def _one_line(message: str, extra: str) -> None:
    assert "\n" not in message.strip()
    match = ONE_LINE.search(message)
    assert match is not None and match.group(1) == extra, message


def test_demo_without_the_video_extra(monkeypatch, capsys, tmp_path: Path) -> None:
    from rfs_swarm_env.cli import main

    _hide(monkeypatch, "imageio_ffmpeg")
    assert main(["demo", "--steps", "2", "--video", str(tmp_path / "x.mp4")]) == 1
    err = capsys.readouterr().err
    _one_line(err, "video")
    assert "--no-video" in err and not (tmp_path / "x.mp4").exists()
    assert main(["demo", "--steps", "2", "--no-video", "--policy", "zero"]) == 0  # still runs


def test_train_ppo_without_the_train_extra(monkeypatch, tmp_path: Path) -> None:
    mod = _load_script("train_ppo")
    _hide(monkeypatch, "stable_baselines3", "torch")
    with pytest.raises(SystemExit) as exc:
        mod.main(["--out", str(tmp_path / "run")])
    _one_line(str(exc.value), "train")
    assert not (tmp_path / "run").exists()  # nothing done before the check


def test_reproduce_paper_without_the_plot_extra(monkeypatch, tmp_path: Path) -> None:
    mod = _load_script("reproduce_paper")
    _hide(monkeypatch, "matplotlib")
    with pytest.raises(SystemExit) as exc:
        mod.main(["--out", str(tmp_path / "paper")])
    _one_line(str(exc.value), "plot")
    assert not (tmp_path / "paper").exists()


def test_evaluate_checks_extras_before_any_episode(monkeypatch, tmp_path: Path) -> None:
    mod = _load_script("evaluate")
    ran = []
    monkeypatch.setattr(mod, "run_episode", lambda *a, **k: ran.append(1))
    _hide(monkeypatch, "matplotlib")
    base = ["--policy", "zero", "--episodes", "1", "--out", str(tmp_path)]
    with pytest.raises(SystemExit) as exc:
        mod.main([*base, "--no-video"])
    _one_line(str(exc.value), "plot")
    _hide(monkeypatch, "imageio_ffmpeg")
    with pytest.raises(SystemExit) as exc:
        mod.main([*base, "--no-plots"])
    _one_line(str(exc.value), "video")
    _hide(monkeypatch, "stable_baselines3")
    with pytest.raises(SystemExit) as exc:
        mod.main(["--policy", "ppo:somewhere", "--no-plots", "--no-video", "--out", str(tmp_path)])
    _one_line(str(exc.value), "train")
    assert not ran


def test_evaluate_no_plots_runs_without_matplotlib(monkeypatch, tmp_path: Path) -> None:
    mod = _load_script("evaluate")
    _hide(monkeypatch, "matplotlib")
    task = 'RFSSwarmGroundTruth-v0@{"n_agents": 8, "max_steps": 4}'
    args = ["--task", task, "--policy", "zero", "--episodes", "1", "--no-plots", "--no-video"]
    summary = mod.main([*args, "--out", str(tmp_path)])
    assert summary["summary"][0]["episodes"] == 1
    assert not list(tmp_path.glob("*.png"))


def test_sb3_vec_env_without_the_train_extra(monkeypatch) -> None:
    _hide(monkeypatch, "stable_baselines3")
    monkeypatch.delitem(sys.modules, "rfs_swarm_env.envs.sb3", raising=False)
    with pytest.raises(ImportError) as exc:
        importlib.import_module("rfs_swarm_env.envs.sb3")
    _one_line(str(exc.value), "train")
