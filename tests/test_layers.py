"""The import contracts of pyproject.toml hold (DESIGN.md, Layout), and plugins use only
public names of the toolkit, as a third-party package would: no private toolkit name, and
no other plugin's module (shared code lives in the toolkit, e.g.
``toolkit.features.preprocessing``)."""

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


PLUGIN_FILES = sorted((ROOT / "plugins").rglob("*.py"))


def _plugin_id(path: Path) -> str:
    return path.relative_to(ROOT / "plugins").as_posix()


@pytest.mark.parametrize("path", PLUGIN_FILES, ids=_plugin_id)
def test_plugins_import_no_private_toolkit_name(path):
    for module, names, line in _toolkit_imports(path):
        private = [p for p in module.split(".") if p.startswith("_")] + \
            [n for n in names if n.startswith("_")]
        assert not private, f"{_plugin_id(path)}:{line} imports private {private} from {module}"


def _module_name(relative: str) -> str:
    """``lle/estimator.py`` -> ``toolkit_plugins.lle.estimator`` (``__init__`` dropped)."""
    parts = ["toolkit_plugins", *relative.removesuffix(".py").split("/")]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def foreign_plugin_imports(source: str, relative: str):
    """``(line, module)`` of every import of another plugin's module in a plugin file.

    ``relative`` is the file's path inside plugins/ (``lle/estimator.py``). A module may
    import its own subpackage (``toolkit_plugins.lle.*`` from inside plugins/lle/), never
    a sibling plugin: relative imports are resolved first, so ``from . import pca`` counts.
    """
    name = _module_name(relative)
    is_package = relative.endswith("__init__.py")
    package = name if is_package else name.rpartition(".")[0]
    parts = name.split(".")
    # the subpackage a module belongs to (None for the top-level modules and toolkit_plugins)
    own = ".".join(parts[:2]) if len(parts) > 2 or (is_package and len(parts) == 2) else None
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            # `from toolkit_plugins import pca` imports the module toolkit_plugins.pca
            targets = [f"{target}.{a.name}" for a in node.names] \
                if target == "toolkit_plugins" else [target]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            continue
        for t in targets:
            if t.split(".")[0] != "toolkit_plugins":
                continue
            if own is not None and (t == own or t.startswith(own + ".")):
                continue
            yield node.lineno, t


@pytest.mark.parametrize("path", PLUGIN_FILES, ids=_plugin_id)
def test_no_plugin_imports_another_plugin_module(path):
    found = list(foreign_plugin_imports(path.read_text(encoding="utf-8"), _plugin_id(path)))
    assert not found, (
        f"{_plugin_id(path)} imports other plugin modules "
        f"{[f'line {n}: {m}' for n, m in found]}; plugins share code through public toolkit "
        "modules (e.g. toolkit.features.preprocessing), as a third-party plugin must")


@pytest.mark.parametrize("relative, source, bad", [
    ("umap_.py", "from toolkit_plugins.pca import project", ["toolkit_plugins.pca"]),
    ("umap_.py", "def f():\n    import toolkit_plugins.pca", ["toolkit_plugins.pca"]),
    ("umap_.py", "from . import pca", ["toolkit_plugins.pca"]),
    ("umap_.py", "from .pca import project", ["toolkit_plugins.pca"]),
    ("umap_.py", "from toolkit_plugins import pca", ["toolkit_plugins.pca"]),
    ("lle/estimator.py", "from toolkit_plugins.pca import box_sums", ["toolkit_plugins.pca"]),
    ("lle/estimator.py", "from .. import pca", ["toolkit_plugins.pca"]),
    ("lle/estimator.py", "from toolkit_plugins.lle.neighbours import query_blocks", []),
    ("lle/estimator.py", "from .neighbours import query_blocks", []),
    ("lle/__init__.py", "from toolkit_plugins.lle.estimator import LLEFeatures", []),
    ("lle/__init__.py", "from .estimator import LLEFeatures", []),
    ("pca.py", "from toolkit.features.preprocessing import project", []),
    ("__init__.py", "from toolkit_plugins import lle", ["toolkit_plugins.lle"]),
])
def test_foreign_plugin_imports_are_found(relative, source, bad):
    assert [m for _, m in foreign_plugin_imports(source, relative)] == bad
