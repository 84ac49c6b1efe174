"""End-to-end PPO training throughput on the vector envs against the single-env loops (issue 12).

Runs ``baselines/train_ppo.py`` for a fixed budget in each setting and prints one table of
SB3 samples per second of wall clock (``config.json``'s ``timesteps_per_s``: the whole
``model.learn``, rollouts and updates):

* **single agent** on the env the committed reference PPO trains on (``RFSSwarmGroundTruth-v0``
  with the soft-min attraction weight 1, action repeat 5), in commander decisions per second:
  ``--vec-env dummy`` with the committed run's settings (2 envs, ``--n-steps 512``,
  ``--batch-size 128``, 10 epochs) against ``--vec-env native`` (256 swarms in one batched
  simulator, ``--n-steps 16``, ``--batch-size 1024``, 10 epochs: the same 4,096-sample
  rollouts, larger minibatches);
* **multi-agent**, parameter-shared, per-agent GM-PHD observers on (the committed
  difference-reward run: 20 agents, ``team_reward="difference"``), in agent-slot steps per
  second: ``--vec-env dummy`` (``ParallelSlotVecEnv`` over one parallel env, 64 slots,
  ``--n-steps 256``, ``--batch-size 2048``, 5 epochs) against ``--vec-env native``
  (``AgentSlotVecEnv`` over 16 swarms x 32 slots of the batched multi-agent env,
  ``--n-steps 64``, ``--batch-size 4096``, 5 epochs).

No evaluation or checkpoint runs inside the timed budget; one torch thread (the scripts'
default). Usage: ``python benchmarks/bench_training.py [--scale 1.0]`` (``--scale`` multiplies
every budget). Needs the ``train`` extra.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SINGLE_KWARGS = '{"reward": {"attraction_weight": 1.0}}'
MULTI_KWARGS = json.dumps(
    {
        "n_agents": 20,
        "team_reward": "difference",
        "reward": {"attraction_weight": 1.0},
        "observer": {"mode": "per_agent"},
    }
)
MULTI_PPO = ["--learning-rate", "3e-4", "--gamma", "0.95"]
"""The committed multi-agent run's PPO settings beside the defaults of ``train_ppo.py``."""


def ppo_args(
    env_kwargs: str, vec_env: str, n_envs: int, n_steps: int, batch_size: int, n_epochs: int
) -> list[str]:
    """The ``train_ppo.py`` options of one setting (its vector env, rollout and minibatches)."""
    options = {
        "--env-kwargs": env_kwargs,
        "--vec-env": vec_env,
        "--n-envs": n_envs,
        "--n-steps": n_steps,
        "--batch-size": batch_size,
        "--n-epochs": n_epochs,
    }
    return [str(x) for option in options.items() for x in option]


# name, unit, budget, arguments
RUNS = [
    (
        "single agent, --vec-env dummy (2 envs, the committed run's settings)",
        "decisions/s",
        8192,
        ppo_args(SINGLE_KWARGS, "dummy", 2, n_steps=512, batch_size=128, n_epochs=10),
    ),
    (
        "single agent, --vec-env native (256 swarms)",
        "decisions/s",
        65536,
        ppo_args(SINGLE_KWARGS, "native", 256, n_steps=16, batch_size=1024, n_epochs=10),
    ),
    (
        "multi-agent, --vec-env dummy (1 parallel env x 64 slots, the committed run's settings)",
        "agent-slot steps/s",
        65536,
        ["--multi-agent", "--n-slots", "64", *MULTI_PPO]
        + ppo_args(MULTI_KWARGS, "dummy", 1, n_steps=256, batch_size=2048, n_epochs=5),
    ),
    (
        "multi-agent, --vec-env native (16 swarms x 32 slots)",
        "agent-slot steps/s",
        196608,
        ["--multi-agent", "--n-slots", "32", *MULTI_PPO]
        + ppo_args(MULTI_KWARGS, "native", 16, n_steps=64, batch_size=4096, n_epochs=5),
    ),
]


def load_train_ppo():
    path = ROOT / "baselines" / "train_ppo.py"
    sys.path.insert(0, str(path.parent))
    spec = importlib.util.spec_from_file_location("train_ppo", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=1.0, help="multiplies every budget")
    args = parser.parse_args()
    train_ppo = load_train_ppo()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, unit, budget, extra) in enumerate(RUNS):
            total = max(int(budget * args.scale), 1)
            out = Path(tmp) / f"run{i}"
            train_ppo.main(
                [
                    *extra,
                    "--total-timesteps",
                    str(total),
                    "--eval-freq",
                    str(10 * total),
                    "--checkpoint-freq",
                    str(10 * total),
                    "--no-progress-bar",
                    "--verbose",
                    "0",
                    "--out",
                    str(out),
                ]
            )
            cfg = json.loads((out / "config.json").read_text())
            rows.append((name, cfg["timesteps_trained"], cfg["wall_clock_s"], cfg, unit))
            print(f"{name}: {cfg['timesteps_per_s']:,.0f} {unit}", flush=True)
    print("\n| setting | trained | wall (s) | throughput |")
    print("| --- | ---: | ---: | ---: |")
    for name, trained, wall, cfg, unit in rows:
        print(f"| {name} | {trained:,} | {wall:.1f} | {cfg['timesteps_per_s']:,.0f} {unit} |")


if __name__ == "__main__":
    main()
