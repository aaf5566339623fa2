"""What the conformance checks of every plugin kind share: running a list of checks with
every failure reported at once, and finding which heavy libraries a module imports."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import unittest

#: Libraries a plugin module must not import at module level (``toolkit plugins`` and
#: ``toolkit --help`` import every plugin module; these cost seconds or need a GPU stack).
HEAVY_MODULES = ("torch", "tensorflow", "jax", "umap", "numba", "pynndescent", "matplotlib",
                 "cv2", "h5py", "av", "skimage", "dlib")


def heavy_imports_of(module: str) -> list[str]:
    """The HEAVY_MODULES that importing ``module`` in a fresh interpreter imports.

    Raises
    ------
    AssertionError
        If the module cannot be imported (with the end of its traceback).
    """
    code = ("import json, sys, importlib; importlib.import_module(%r); "
            "print(json.dumps([m for m in %r if m in sys.modules]))" % (module, HEAVY_MODULES))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([p for p in sys.path if p]
                                        + [env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120)
    assert out.returncode == 0, f"importing {module} failed: {out.stderr.strip()[-500:]}"
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_checks(checks, what: str, expected_failed_checks=None) -> list[str]:
    """Run ``checks`` (callables whose ``func.__name__`` is the check's name).

    A check raising ``unittest.SkipTest`` does not apply: it is neither passed nor failed.
    Failures of checks in ``expected_failed_checks`` are not errors.

    Returns
    -------
    list of str
        Names of the checks that passed.

    Raises
    ------
    AssertionError
        ``"<what> fails N conformance check(s):"`` and every unexpected failure.
    """
    expected = dict(expected_failed_checks or {})
    passed, failed = [], []
    for check in checks:
        name = getattr(check, "func", check).__name__
        try:
            check()
        except unittest.SkipTest:
            continue
        except Exception as e:  # noqa: BLE001 - collect every failure, report them together
            if name not in expected:
                failed.append(f"{name}: {type(e).__name__}: {e}")
        else:
            passed.append(name)
    if failed:
        raise AssertionError(f"{what} fails {len(failed)} conformance check(s):\n  "
                             + "\n  ".join(failed))
    return passed
