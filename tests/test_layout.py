"""The test suite's layout: tests mirror the package, share code only through helper modules.

- No test module (``test_*.py``) imports another test module: shared code lives in
  ``tests/support/`` (helpers) or ``tests/equivalence/oracles/`` (frozen reference implementations),
  so running or editing one test file never runs or breaks another's tests.
- Every stage package ``cpm_traffic/<stage>/`` has its test folder ``tests/<stage>/`` (a package,
  with at least one test module).
- Every module under ``tests/equivalence/`` starts with a docstring saying what it guards.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"
PACKAGE = ROOT / "cpm_traffic"


def _is_test_module(dotted: str) -> bool:
    """True for ``tests.<...>.test_x`` (a test module), False for helpers such as ``tests.support.x``."""
    parts = dotted.split(".")
    return parts[0] == "tests" and any(p.startswith("test_") for p in parts[1:])


def imported_test_modules(path: Path, root: Path = ROOT) -> list[str]:
    """The test modules that the file at ``path`` imports (absolute, relative or by ``from tests.x import test_y``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = path.relative_to(root).with_suffix("").parts[:-1]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if _is_test_module(a.name)]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package[: len(package) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            if _is_test_module(base):
                found.append(base)
            else:
                found += [f"{base}.{a.name}" for a in node.names if _is_test_module(f"{base}.{a.name}")]
    return found


def _python_files():
    return sorted(p for p in TESTS.rglob("*.py") if "__pycache__" not in p.parts)


def test_no_test_module_imports_another_test_module():
    offenders = {str(p.relative_to(ROOT)): imported_test_modules(p) for p in _python_files()}
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f"move the shared code to tests/support/ or tests/equivalence/oracles/: {offenders}"


@pytest.mark.parametrize("source, imported", [
    ("from tests.vehicle.test_messages import REFERENCE_FIELDS\n", "tests.vehicle.test_messages"),
    ("import tests.dds.test_dds_processes as p\n", "tests.dds.test_dds_processes"),
    ("from tests.dds import test_dds_processes\n", "tests.dds.test_dds_processes"),
    ("from .test_fastest_routes import _cost\n", "tests.traffic.test_fastest_routes"),
    ("def f():\n    from tests.equivalence.test_fast_paths import same\n", "tests.equivalence.test_fast_paths"),
])
def test_the_import_check_sees_every_form(tmp_path, source, imported):
    folder = tmp_path / "tests" / "traffic"
    folder.mkdir(parents=True)
    (folder / "test_probe.py").write_text(source + "from tests.support.arrays import same\n")
    assert imported_test_modules(folder / "test_probe.py", root=tmp_path) == [imported]


def _stages():
    return sorted(p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file())


@pytest.mark.parametrize("stage", _stages())
def test_every_stage_package_has_its_test_folder(stage):
    folder = TESTS / stage
    assert (folder / "__init__.py").is_file(), f"cpm_traffic/{stage}/ has no test package tests/{stage}/"
    assert list(folder.glob("test_*.py")), f"tests/{stage}/ holds no test module"


@pytest.mark.parametrize("path", sorted((TESTS / "equivalence").rglob("*.py")), ids=lambda p: p.name)
def test_equivalence_modules_say_what_they_guard(path):
    if path.name == "__init__.py" and not path.read_text().strip():
        return
    doc = ast.get_docstring(ast.parse(path.read_text()))
    assert doc and doc.strip(), f"{path.relative_to(ROOT)} has no docstring saying what it guards"
