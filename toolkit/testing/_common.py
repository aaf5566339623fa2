"""What the conformance checks of every plugin kind share: running a list of checks with
every failure reported at once, and finding which heavy libraries a module imports."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import unittest
import warnings
from typing import NamedTuple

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


class CheckResult(NamedTuple):
    """Outcome of one conformance check.

    ``status`` is ``"passed"``, ``"skipped"`` (the check does not apply; ``message`` says
    why), ``"xfail"`` (failed, and declared in ``expected_failed_checks``) or ``"failed"``.
    """

    name: str
    status: str
    message: str = ""


def instance(plugin_or_class):
    """The plugin itself, or a default instance of a plugin class."""
    return plugin_or_class() if isinstance(plugin_or_class, type) else plugin_or_class


def bind_checks(checks, plugin, entry_point_check, entry_point_name=None):
    """Yield each of ``checks`` bound to ``plugin`` as a ``functools.partial``; the
    entry-point check also gets ``entry_point_name``."""
    for check in checks:
        if check is entry_point_check:
            yield functools.partial(check, plugin, entry_point_name=entry_point_name)
        else:
            yield functools.partial(check, plugin)


def check_name(check) -> str:
    """The name of a bound check (its function's name)."""
    return getattr(check, "func", check).__name__


def _outcomes():
    """Exception types that skip a check, and pytest's failure type (both BaseException)."""
    skip, fail = [unittest.SkipTest], []
    pytest = sys.modules.get("pytest")
    if pytest is not None:
        skip.append(pytest.skip.Exception)
        fail.append(pytest.fail.Exception)
    return tuple(skip), tuple(fail)


def check_expected_names(expected: dict, names) -> None:
    """Refuse ``expected_failed_checks`` that name no check (a typo would hide a failure)."""
    unknown = sorted(set(expected) - set(names))
    if unknown:
        raise ValueError(f"expected_failed_checks names unknown checks {unknown}; the "
                         f"checks are {', '.join(names)}")


def run_checks(checks, what: str, expected_failed_checks=None, *,
               on_skip=None) -> list[CheckResult]:
    """Run bound checks, collect every outcome and report all unexpected failures together.

    Parameters
    ----------
    checks : iterable of callables
        Each called with no arguments; ``check.func.__name__`` is the check's name. A check
        raising ``unittest.SkipTest`` (or pytest's skip) does not apply: it is neither passed
        nor failed.
    what : str
        The plugin, as the failure message names it.
    expected_failed_checks : dict of {check name: reason}, optional
        Checks known to fail: they are run, and their failure is recorded as ``xfail``.
    on_skip : {None, 'warn'}
        'warn': a ``sklearn.exceptions.SkipTestWarning`` names each check that did not
        apply, with the reason.

    Returns
    -------
    list of CheckResult
        One per check, in order.

    Raises
    ------
    ValueError
        If ``expected_failed_checks`` names a check that does not exist.
    AssertionError
        ``"<what> fails N conformance check(s):"`` and every unexpected failure.
    """
    if on_skip not in ("warn", None):
        raise ValueError(f"on_skip must be 'warn' or None, got {on_skip!r}")
    checks = list(checks)
    expected = dict(expected_failed_checks or {})
    check_expected_names(expected, [check_name(c) for c in checks])
    skip_types, fail_types = _outcomes()
    results = []
    for check in checks:
        name = check_name(check)
        try:
            check()
        except skip_types as e:
            results.append(CheckResult(name, "skipped", str(e)))
            if on_skip == "warn":
                from sklearn.exceptions import SkipTestWarning

                warnings.warn(f"{name} skipped: {e}", SkipTestWarning, stacklevel=3)
        except (Exception, *fail_types) as e:  # noqa: BLE001 - collect every failure
            status = "xfail" if name in expected else "failed"
            results.append(CheckResult(name, status, f"{type(e).__name__}: {e}"))
        else:
            results.append(CheckResult(name, "passed"))
    failed = [r for r in results if r.status == "failed"]
    if failed:
        raise AssertionError(f"{what} fails {len(failed)} conformance check(s):\n  "
                             + "\n  ".join(f"{r.name}: {r.message}" for r in failed))
    return results
