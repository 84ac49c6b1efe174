"""Numba's on-disk cache (``njit(cache=True)``), made safe against edits of other kernels.

Numba checks a cached kernel against its own source file only. A kernel compiles the kernels it
calls into its own machine code, so after an edit of a callee in another module (a kernel in
:mod:`~rfs_swarm_env._kernels.divergence` called by one in
:mod:`~rfs_swarm_env.control.mpc_problem`) the caller's cache still loads, and runs the callee
as it was when the cache was written: old results, or old timings, with no sign of it.

:func:`install` puts a cache locator in front of numba's own: for a function defined in this
package it is numba's locator (the same cache folder and file names), with a source stamp that
also covers :func:`kernel_sources_digest`, the contents of every module of the package that
compiles kernels. Editing any of them makes every kernel of the package recompile on first use;
nothing else changes. ``rfs_swarm_env._kernels`` installs it on import, before any kernel
exists (every module that compiles kernels imports this subpackage first).
"""

from __future__ import annotations

import functools
import hashlib
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from numba.core import caching

__all__ = ["KERNEL_MARKERS", "install", "kernel_modules", "kernel_sources_digest"]

PACKAGE_ROOT = Path(__file__).resolve().parent.parent


KERNEL_MARKERS = re.compile(rb"njit|parallel_kernel|compile_twice|another_build")
"""What marks a module that compiles kernels (a kernel reads no global of any other module)."""


def kernel_modules(root: Path = PACKAGE_ROOT) -> list[Path]:
    """The ``*.py`` files below ``root`` that compile kernels (:data:`KERNEL_MARKERS`), sorted."""
    return [p for p in sorted(root.rglob("*.py")) if KERNEL_MARKERS.search(p.read_bytes())]


@functools.cache
def kernel_sources_digest(root: Path = PACKAGE_ROOT) -> bytes:
    """SHA-256 over the path and contents of every module of :func:`kernel_modules`.

    Read once per process and root: a source edited while the process runs is compiled from
    memory anyway; the next process sees the new digest.
    """
    h = hashlib.sha256()
    for path in kernel_modules(root):
        h.update(str(path.relative_to(root)).encode())
        h.update(b"\0")
        h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.digest()


def _stamped(base: type, root: Path) -> type:
    """``base`` (a numba locator class) for the functions defined below ``root`` only, its
    source stamp extended by :func:`kernel_sources_digest` of ``root``."""

    class Locator(base):  # type: ignore[misc, valid-type]
        @classmethod
        def from_function(cls, py_func: Callable, py_file: str) -> caching._CacheLocator | None:
            try:
                inside = Path(py_file).resolve().is_relative_to(root)
            except (OSError, ValueError):
                inside = False
            return super().from_function(py_func, py_file) if inside else None

        def get_source_stamp(self) -> tuple[Any, bytes]:
            return (super().get_source_stamp(), kernel_sources_digest(root))

    Locator.__name__ = Locator.__qualname__ = f"KernelSources{base.__name__}"
    Locator.root = root
    return Locator


def install(root: Path = PACKAGE_ROOT) -> None:
    """Put the stamped locators for the functions below ``root`` in front of numba's.

    Numba's own order is kept: ``NUMBA_CACHE_DIR`` if set, else the ``__pycache__`` beside the
    source, else the user-wide cache. Installing a root twice does nothing.
    """
    root = Path(root).resolve()
    classes = caching.CacheImpl._locator_classes
    if any(getattr(c, "root", None) == root for c in classes):
        return
    bases = (
        caching.UserProvidedCacheLocator,
        caching.InTreeCacheLocator,
        caching.UserWideCacheLocator,
    )
    classes[:0] = [_stamped(base, root) for base in bases]
