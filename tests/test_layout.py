"""The package's layout: imports go one way through the layers, and no attribute shadows a module.

Layers, lowest first (``CONTRIBUTING.md``)::

    utils < _kernels < gm < swarm < render < envs, control < experiments, cli < the package

A module may import its own subpackage and any lower layer, never a higher one nor a sibling
of the same rank (``envs`` and ``control`` are independent: policies read environments by duck
typing). Both module-level and function-level imports count.
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
from pathlib import Path

import pytest

import rfs_swarm_env

PACKAGE = Path(rfs_swarm_env.__file__).resolve().parent
RANK = {
    "utils": 0,
    "_kernels": 1,
    "gm": 2,
    "swarm": 3,
    "render": 4,
    "envs": 5,
    "control": 5,
    "experiments": 6,
    "cli": 6,
    "__init__": 7,
}


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def _layer(path: Path) -> str:
    rel = path.relative_to(PACKAGE).parts
    return rel[0] if len(rel) > 1 else Path(rel[0]).stem


def _imported_layers(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
            if node.module == "rfs_swarm_env":  # from rfs_swarm_env import x
                names = [f"rfs_swarm_env.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            assert not (isinstance(node, ast.ImportFrom) and node.level), (
                f"{path}: relative import; use absolute imports"
            )
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "rfs_swarm_env" and len(parts) > 1:
                out.add(parts[1])
    return out


def test_every_module_has_a_layer() -> None:
    assert {_layer(p) for p in _modules()} <= set(RANK)


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_go_one_way(path: Path) -> None:
    own = _layer(path)
    for layer in _imported_layers(path) - {own}:
        assert layer in RANK, f"{path.name} imports unknown rfs_swarm_env.{layer}"
        assert RANK[layer] < RANK[own], (
            f"{path.relative_to(PACKAGE)} (layer {own!r}) imports rfs_swarm_env.{layer} "
            f"(layer {layer!r}): imports go one way, {own} may only use lower layers"
        )


def test_no_package_attribute_shadows_a_module() -> None:
    """``rfs_swarm_env.x`` is never a function or class where ``rfs_swarm_env.x`` is a module."""
    packages = [rfs_swarm_env]
    for info in pkgutil.walk_packages(rfs_swarm_env.__path__, "rfs_swarm_env."):
        if info.ispkg:
            packages.append(importlib.import_module(info.name))
    for package in packages:
        for info in pkgutil.iter_modules(package.__path__):
            attr = getattr(package, info.name, None)
            if attr is not None:
                module = importlib.import_module(f"{package.__name__}.{info.name}")
                assert attr is module, f"{package.__name__}.{info.name} is shadowed by {attr!r}"


# the one exception: ``_kernels`` installs the kernel cache's locator before any kernel exists
EXPECTED_BODY = {"_kernels": "from rfs_swarm_env._kernels import cache as _cache\n_cache.install()"}


def _is_docstring(node: ast.stmt) -> bool:
    return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)


def test_subpackages_export_nothing() -> None:
    """Subpackage ``__init__`` files hold a docstring only (the package's names are top level)."""
    for init in PACKAGE.glob("*/__init__.py"):
        tree = ast.parse(init.read_text())
        body = "\n".join(ast.unparse(n) for n in tree.body if not _is_docstring(n))
        assert body == EXPECTED_BODY.get(init.parent.name, ""), (
            f"{init.relative_to(PACKAGE)} should hold a docstring only"
        )
