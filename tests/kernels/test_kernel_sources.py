"""Every compiled kernel lives in cpm_traffic/kernels/, and the numba cache is named by those files."""

import ast
import importlib
import os
import pkgutil
import shutil
import stat
import subprocess
import sys
import types
from pathlib import Path

import numba
import pytest

import cpm_traffic
import cpm_traffic.kernels
from cpm_traffic.kernels import jit

PACKAGE = Path(cpm_traffic.__file__).resolve().parent
KERNELS = PACKAGE / "kernels"
#: what a kernel module may import besides the modules of kernels/
ALLOWED_IMPORTS = {"__future__", "math", "numpy", "numba", "scipy", "hashlib", "os", "pathlib"}


def kernel_modules():
    return [importlib.import_module(f"cpm_traffic.kernels.{m.name}") for m in pkgutil.iter_modules([str(KERNELS)])]


def test_kernel_modules_import_only_kernels_and_libraries():
    for path in sorted(KERNELS.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                assert name.startswith("cpm_traffic.kernels") or name.split(".")[0] in ALLOWED_IMPORTS, \
                    f"{path.name} imports {name}: a kernel must find every helper and constant in kernels/"


def test_every_global_a_kernel_reads_is_defined_in_kernels():
    seen = 0
    for mod in kernel_modules():
        for value in vars(mod).values():
            if not isinstance(value, numba.core.registry.CPUDispatcher) or value.py_func.__module__ != mod.__name__:
                continue
            seen += 1
            fn = value.py_func
            names = set()
            stack = [fn.__code__]
            while stack:  # the function's code and any nested code (comprehensions, closures)
                code = stack.pop()
                names.update(code.co_names)
                stack.extend(c for c in code.co_consts if isinstance(c, types.CodeType))
            for name in names & set(fn.__globals__):
                g = fn.__globals__[name]
                if isinstance(g, types.ModuleType):
                    assert g.__name__.split(".")[0] in ("math", "numpy") or g.__name__.startswith("cpm_traffic.kernels"), \
                        (fn.__qualname__, name)
                elif isinstance(g, numba.core.registry.CPUDispatcher):
                    assert g.py_func.__module__.startswith("cpm_traffic.kernels."), (fn.__qualname__, name)
                else:  # a constant: defined (not imported from outside, see the test above) in a kernels module
                    assert isinstance(g, (int, float, bool)) or callable(g), (fn.__qualname__, name, type(g))
    assert seen >= 30


def test_no_kernel_outside_kernels():
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.parent == KERNELS:
            continue
        text = path.read_text()
        assert "@kernel" not in text and "@njit" not in text and "kernels.jit import" not in text \
            and "import numba" not in text, path.relative_to(PACKAGE)


def test_cache_is_named_by_all_of_kernels_and_nothing_else():
    assert jit._kernel_sources() == sorted(KERNELS.glob("*.py"))


def _cache_dir_of(package_parent: Path) -> str:
    code = "from cpm_traffic.kernels import jit; print(jit._cache_dir())"
    env = {**os.environ, "PYTHONPATH": str(package_parent), "PYTHONDONTWRITEBYTECODE": "1"}
    env.pop("NUMBA_CACHE_DIR", None)
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300,
                       cwd=package_parent)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_a_new_kernel_module_changes_the_cache_dir(tmp_path):
    shutil.copytree(PACKAGE, tmp_path / "cpm_traffic", ignore=shutil.ignore_patterns("__pycache__"))
    before = _cache_dir_of(tmp_path)
    assert before == jit._cache_dir()  # the same files, the same name
    (tmp_path / "cpm_traffic" / "kernels" / "extra.py").write_text(
        "from cpm_traffic.kernels.jit import f8, kernel\n\n\n@kernel(f8(f8))\ndef twice(x):\n    return 2.0 * x\n")
    after = _cache_dir_of(tmp_path)
    assert after != before and Path(after).parent == Path(before).parent


def _listing(root: Path) -> dict:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*")}


def test_read_only_package_with_an_empty_cache_dir_imports_and_writes_nothing_into_it(tmp_path):
    src = tmp_path / "site"
    shutil.copytree(PACKAGE, src / "cpm_traffic", ignore=shutil.ignore_patterns("__pycache__"))
    cache = tmp_path / "numba_cache"
    cache.mkdir()
    for p in [src, *src.rglob("*")]:
        p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    before = _listing(src)
    # a few kernel modules, not all: compiling every kernel from nothing takes minutes
    code = "import cpm_traffic, cpm_traffic.vehicle.dynamics, cpm_traffic.sim.collisions; print(cpm_traffic.__file__)"
    # (bytecode is Python's own business, not the kernels': off, since as root a read-only mode is no barrier)
    env = {**os.environ, "PYTHONPATH": str(src), "NUMBA_CACHE_DIR": str(cache), "PYTHONDONTWRITEBYTECODE": "1"}
    try:
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600,
                           cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert Path(r.stdout.strip()).is_relative_to(src)  # the copy was imported, not the installed package
        assert _listing(src) == before  # nothing written into the package
        assert any(cache.rglob("*.nbi")), "compiled kernels went to NUMBA_CACHE_DIR"
    finally:
        for p in [src, *src.rglob("*")]:
            p.chmod(p.stat().st_mode | stat.S_IWUSR)
