"""The rates of a timed loop of batched env steps, shared by ``bench_vector_env.py`` (the native
and Gymnasium envs) and ``vmas_anchor.py`` (VMAS). Rates count sub-environment steps::

    env-steps/s = num_envs * (batched steps) / (wall seconds),
    agent-steps/s = (agents per env) * env-steps/s.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Timing:
    """Rates of one timed loop (warm-up excluded)."""

    num_envs: int
    steps: int  # batched steps timed (env.step calls)
    seconds: float  # wall seconds of the timed loop
    alive: float  # mean agents per env over the timed steps

    @property
    def env_steps_per_s(self) -> float:
        """Sub-environment steps per second, ``num_envs * steps / seconds``."""
        return self.num_envs * self.steps / self.seconds

    @property
    def agent_steps_per_s(self) -> float:
        """Agent steps per second, ``alive * env_steps_per_s``."""
        return self.alive * self.env_steps_per_s

    @property
    def ms_per_step(self) -> float:
        """Wall milliseconds per batched step."""
        return 1000.0 * self.seconds / self.steps
