"""The layers run one way and no package has an import cycle (the
import-linter contracts of pyproject.toml, which ``make test`` also runs
before pytest); an import inside a function is for an optional or heavy
dependency only, and says why (docs/architecture.md)."""
from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("models", "fmus", "master")
# what may be imported inside a function: optional dependencies, and heavy
# ones that most commands never need (each such import carries its reason)
LATE = {"distributed", "matplotlib", "libcosimpy", "pythonfmu"}


def _inner_imports(path: Path):
    """(line, module, has a reason) of every import inside a function."""
    lines = path.read_text().splitlines()
    tree = ast.parse("\n".join(lines))
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = ["." * node.level + (node.module or "")]
            else:
                continue
            # the reason: a comment on the line itself or the one above
            here, above = lines[node.lineno - 1], lines[node.lineno - 2].strip()
            for name in names:
                yield node.lineno, name, "#" in here or above.startswith("#")


def test_imports_inside_functions_are_for_optional_or_heavy_dependencies():
    bad = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            for line, name, reason in _inner_imports(path):
                late = any(name == m or name.startswith(m + ".") for m in LATE) \
                    or rel == "master/cli.py"  # a command's module, when it runs
                if not late:
                    bad.append(f"{rel}:{line}: {name} (move it to the top of the module)")
                elif not reason:
                    bad.append(f"{rel}:{line}: {name} (say why it is imported here)")
    assert not bad, "\n".join(bad)


def test_the_checker_finds_an_import_inside_a_function(tmp_path):
    """The walk above sees a late import, and its reason."""
    f = tmp_path / "m.py"
    f.write_text("import os\n\ndef f():\n    # heavy\n    import matplotlib\n"
                 "    from .cosim import x\n    return os\n")
    assert [(n, r) for _, n, r in _inner_imports(f)] == [("matplotlib", True),
                                                        (".cosim", False)]
    f.write_text("def f():\n    import json\n")
    assert [(n, r) for _, n, r in _inner_imports(f)] == [("json", False)]


@pytest.mark.skipif(shutil.which("lint-imports", path=str(Path(sys.executable).parent))
                    is None, reason="import-linter is in the test extra")
def test_the_import_contracts_hold():
    """lint-imports on the installed package: the layers and no cycles."""
    exe = Path(sys.executable).parent / "lint-imports"
    r = subprocess.run([str(exe), "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "0 broken" in r.stdout and "Analyzed" in r.stdout, r.stdout[-2000:]
