"""Progress bars for long steps: tqdm on a terminal, silent when asked or when not a TTY."""

from __future__ import annotations

import os
import sys


def progress(iterable=None, *, total=None, desc=None, disable=None, unit="it"):
    """Wrap ``iterable`` in a tqdm bar on stderr.

    The bar is off when stderr is not a terminal or when ``TOOLKIT_PROGRESS=0``, so logs and
    test output stay clean; ``disable`` forces either way.
    """
    from tqdm.auto import tqdm

    if disable is None:
        env = os.environ.get("TOOLKIT_PROGRESS")
        disable = (env == "0") if env is not None else not sys.stderr.isatty()
    return tqdm(iterable, total=total, desc=desc, disable=disable, unit=unit, leave=False,
                file=sys.stderr, dynamic_ncols=True)
