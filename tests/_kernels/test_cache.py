"""Tests of _kernels.cache: a cached kernel recompiles when a kernel it calls, in another module,
is edited (numba alone would load the old machine code), and every kernel of the package uses
the stamped locator."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from numba.core.registry import CPUDispatcher

from rfs_swarm_env._kernels import cache

CALLER = """
from numba import njit
from kernpkg.callee import g

@njit(cache=True)
def f(x):
    return g(x) + 1.0
"""

CALLEE = """
from numba import njit

@njit
def g(x):
    return {factor} * x
"""

RUN = """
import sys
from pathlib import Path
if sys.argv[1] == "stamped":
    from rfs_swarm_env._kernels.cache import install
    install(Path(sys.argv[2]))
from kernpkg.caller import f
print(f(2.0), f.stats.cache_hits.get(f.signatures[0], 0) if f.signatures else 0)
"""


def _package(tmp_path: Path, factor: float) -> Path:
    pkg = tmp_path / "kernpkg"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "caller.py").write_text(textwrap.dedent(CALLER))
    (pkg / "callee.py").write_text(textwrap.dedent(CALLEE.format(factor=factor)))
    return pkg


def _run(tmp_path: Path, pkg: Path, mode: str, cache_dir: Path) -> tuple[float, int]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    out = subprocess.run(
        [sys.executable, "-c", RUN, mode, str(pkg)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    ).stdout.split()
    return float(out[0]), int(out[1])


@pytest.mark.parametrize("mode", ["numba", "stamped"])
def test_editing_a_callee_in_another_module(tmp_path: Path, mode: str) -> None:
    cache_dir = tmp_path / f"cache_{mode}"
    pkg = _package(tmp_path, 3.0)
    assert _run(tmp_path, pkg, mode, cache_dir) == (7.0, 0)  # compiled and written
    assert _run(tmp_path, pkg, mode, cache_dir) == (7.0, 1)  # loaded from the cache
    _package(tmp_path, 5.0)  # the callee's module is edited, the caller's is not
    value, hits = _run(tmp_path, pkg, mode, cache_dir)
    if mode == "numba":  # numba alone: the stale machine code of the old callee is loaded
        assert (value, hits) == (7.0, 1)
    else:  # stamped: the caller recompiles with the new callee
        assert (value, hits) == (11.0, 0)
        assert _run(tmp_path, pkg, mode, cache_dir) == (11.0, 1)


def test_digest_covers_kernel_modules_only(tmp_path: Path) -> None:
    pkg = _package(tmp_path, 3.0)
    (pkg / "plain.py").write_text("import numba\nX = 1\n")
    before = cache.kernel_sources_digest(pkg)
    (pkg / "plain.py").write_text("import numba\nX = 2\n")
    cache.kernel_sources_digest.cache_clear()
    assert cache.kernel_sources_digest(pkg) == before  # no kernel compiled there: no effect
    (pkg / "callee.py").write_text(textwrap.dedent(CALLEE.format(factor=4.0)))
    cache.kernel_sources_digest.cache_clear()
    assert cache.kernel_sources_digest(pkg) != before
    cache.kernel_sources_digest.cache_clear()


def test_install_is_idempotent() -> None:
    from numba.core import caching

    n = len(caching.CacheImpl._locator_classes)
    cache.install()
    assert len(caching.CacheImpl._locator_classes) == n


def _dispatchers() -> list[tuple[str, CPUDispatcher]]:
    """The dispatchers of every module of the package that compiles kernels."""
    out = []
    for path in cache.kernel_modules():
        rel = path.relative_to(cache.PACKAGE_ROOT.parent).with_suffix("")
        name = ".".join(rel.parts).removesuffix(".__init__")
        module = importlib.import_module(name)
        for attr, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.__module__ == name:
                out.append((f"{name}.{attr}", value))
    return out


def test_every_cached_kernel_of_the_package_is_stamped() -> None:
    kernels = [(n, d) for n, d in _dispatchers() if d._cache.__class__.__name__ != "NullCache"]
    assert len(kernels) > 50
    for name, dispatcher in kernels:
        locator = dispatcher._cache._impl.locator
        assert getattr(locator, "root", None) == cache.PACKAGE_ROOT, name
        assert locator.get_source_stamp()[1] == cache.kernel_sources_digest(), name
