"""Optional dependencies (the ``pyproject.toml`` extras) checked up front, in one readable line.

The core install (``pip install -e .``) runs the environments, the filters and the MPC. Videos,
plots and training need an extra; a command that needs one calls :func:`require_extra` before it
does any work, so that a missing package is reported as one line naming the extra to install
instead of a traceback (after minutes of episodes).

==========  =====================================  ================================
extra       modules checked                        needed by
==========  =====================================  ================================
``video``   ``imageio_ffmpeg``                     mp4 output (``rfs-swarm demo``)
``plot``    ``matplotlib``                         plots of the baselines scripts
``train``   ``stable_baselines3``, ``torch``       PPO training and PPO policies
``rllib``   ``ray.rllib``, ``torch``               RLlib training (``rllib_env``)
==========  =====================================  ================================
"""

from __future__ import annotations

import importlib

__all__ = ["EXTRAS", "MissingExtraError", "missing_extra", "require_extra"]

EXTRAS: dict[str, tuple[str, ...]] = {
    "video": ("imageio_ffmpeg",),
    "plot": ("matplotlib",),
    "train": ("stable_baselines3", "torch"),
    "rllib": ("ray", "ray.rllib", "torch"),
}
"""Extra name -> the modules whose import it provides (the ones checked)."""


class MissingExtraError(ImportError):
    """An optional dependency is missing; the message is one line naming the extra."""


def missing_extra(extra: str, purpose: str) -> str | None:
    """The one-line message if a module of ``extra`` cannot be imported, else ``None``.

    ``purpose`` says what needs it (``"rfs-swarm demo --video"``), e.g. ``"rfs-swarm demo
    --video needs the 'video' extra (imageio_ffmpeg is not installed): pip install -e
    \".[video]\""``.
    """
    try:
        modules = EXTRAS[extra]
    except KeyError:
        raise ValueError(f"unknown extra {extra!r}; choose one of {sorted(EXTRAS)}") from None
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:
            return (
                f"{purpose} needs the '{extra}' extra ({name} is not installed): "
                f'pip install -e ".[{extra}]"'
            )
    return None


def require_extra(extra: str, purpose: str) -> None:
    """Raise :class:`MissingExtraError` (one line) unless every module of ``extra`` imports."""
    message = missing_extra(extra, purpose)
    if message is not None:
        raise MissingExtraError(message)
