"""The one thread policy of the compiled kernels.

Every kernel whose outer loop is a ``prange`` is compiled twice by :func:`parallel_kernel`:
threaded (``parallel=True``) and serial (``prange`` runs as ``range``). A call passes its
amount of *work* (the number of innermost evaluations, e.g. component pairs or
component-measurement pairs) and its number of independent *tasks* (the ``prange`` length);
the policy (:func:`use_threads`) is:

- run the **serial** build when numba has a single thread, when there is a single task, or when
  ``work < PARALLEL_MIN_WORK`` (waking numba's thread pool costs tens of microseconds per
  call, which small problems do not win back);
- otherwise run the **threaded** build, in dynamic chunks of about ``tasks / (8 threads)``
  tasks, so that a thread that the OS descheduled (shared machine) does not hold up the call.

The decision depends on the call's sizes only, never on the machine's load, so a run's speed is
reproducible too.

Idle threads sleep: unless ``OMP_WAIT_POLICY`` is set already, importing this module sets it to
``PASSIVE`` before numba starts its OpenMP thread pool (the ``omp`` threading layer). With
OpenMP's default a worker spins after each threaded call and burns a core through the serial
Python between calls, which shows as process CPU time, and as a core taken from the other
processes of a vector env, without a gain in wall time (README, Performance). Set
``OMP_WAIT_POLICY=ACTIVE`` before the import to keep the spinning; like every OpenMP setting it
is read once per OpenMP runtime, when that runtime loads.

Results are identical either way (the tasks are independent); only the wall time differs.
:func:`set_policy` changes the threshold (``None``: never threaded) for the whole package, e.g.
to run serially beside other jobs on a shared machine.
"""

from __future__ import annotations

import os
import types
from collections.abc import Callable
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before numba loads its OpenMP runtime

import numba
from numba import njit

__all__ = [
    "PARALLEL_MIN_WORK",
    "ParallelKernel",
    "another_build",
    "compile_twice",
    "parallel_kernel",
    "set_policy",
    "use_threads",
]

PARALLEL_MIN_WORK: int | None = 50_000
"""Calls with at least this much work run threaded (None: never)."""


def set_policy(min_work: int | None) -> int | None:
    """Set :data:`PARALLEL_MIN_WORK` (``None``: always serial); returns the previous value."""
    global PARALLEL_MIN_WORK
    if min_work is not None:
        if isinstance(min_work, bool) or not isinstance(min_work, int) or min_work < 0:
            raise ValueError(f"min_work must be an int >= 0 or None, got {min_work!r}")
    previous, PARALLEL_MIN_WORK = PARALLEL_MIN_WORK, min_work
    return previous


def use_threads(work: float, tasks: int) -> bool:
    """Whether a call with ``work`` innermost evaluations over ``tasks`` tasks runs threaded."""
    limit = PARALLEL_MIN_WORK
    return not (limit is None or tasks <= 1 or work < limit or numba.get_num_threads() <= 1)


def compile_twice(fn: Callable[..., Any], **flags: Any) -> tuple[Any, Any]:
    """``fn`` compiled threaded (``parallel=True``) and serial (``prange`` as ``range``).

    The serial build is a copy with its own qualified name, so that numba caches the two builds
    under different names. Use :class:`ParallelKernel` from Python; this pair directly only
    where a compiled caller picks the build (it then asks :func:`use_threads` which).
    """
    return njit(parallel=True, **flags)(fn), another_build(fn, "_serial", **flags)


def another_build(fn: Callable[..., Any], suffix: str, **flags: Any) -> Any:
    """``fn``'s source compiled again with ``flags``, under the qualified name ``fn`` +
    ``suffix`` (so that numba caches the builds apart)."""
    copy = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + suffix)
    copy.__qualname__ = fn.__qualname__ + suffix
    copy.__doc__ = fn.__doc__
    return njit(**flags)(copy)


class ParallelKernel:
    """A ``prange`` kernel in a threaded and a serial build, dispatched by :func:`use_threads`.

    Attributes
    ----------
    parallel, serial : numba dispatchers
    """

    def __init__(self, fn: Callable[..., Any], **flags: Any) -> None:
        self.parallel, self.serial = compile_twice(fn, **flags)
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__

    def __call__(self, *args: Any, work: float, tasks: int) -> Any:
        if not use_threads(work, tasks):
            return self.serial(*args)
        chunk = max(1, tasks // (8 * numba.get_num_threads()))
        with numba.parallel_chunksize(chunk):
            return self.parallel(*args)


def parallel_kernel(fn: Callable[..., Any] | None = None, **flags: Any) -> Any:
    """Decorator: ``@parallel_kernel(cache=True)`` turns ``fn`` into a :class:`ParallelKernel`."""
    if fn is None:
        return lambda f: ParallelKernel(f, **flags)
    return ParallelKernel(fn, **flags)
