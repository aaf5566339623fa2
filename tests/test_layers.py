"""The import contracts of pyproject.toml hold (DESIGN.md, Layout), and plugins use only
public names of the toolkit, as a third-party package would."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or \
        shutil.which("lint-imports")
    if exe is None:
        pytest.fail("lint-imports is not installed; install the test extra: "
                    "pip install -e '.[test]'")
    out = subprocess.run([exe, "--config", str(ROOT / "pyproject.toml"), "--no-cache"],
                         cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "BROKEN" not in out.stdout and "KEPT" in out.stdout


def _toolkit_imports(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and \
                node.module.split(".")[0] == "toolkit":
            yield node.module, [a.name for a in node.names], node.lineno
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "toolkit":
                    yield a.name, [], node.lineno


@pytest.mark.parametrize("path", sorted((ROOT / "plugins").glob("*.py")), ids=lambda p: p.name)
def test_plugins_import_no_private_toolkit_name(path):
    for module, names, line in _toolkit_imports(path):
        private = [p for p in module.split(".") if p.startswith("_")] + \
            [n for n in names if n.startswith("_")]
        assert not private, f"{path.name}:{line} imports private {private} from {module}"
