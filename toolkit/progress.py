"""Progress bars for long steps: tqdm on a terminal, silent when asked or when not a TTY."""

from __future__ import annotations

import os
import sys


def progress(iterable=None, *, total=None, desc=None, show=None, unit="it"):
    """Wrap ``iterable`` in a tqdm bar on stderr.

    ``show`` is what the toolkit's functions take as their ``progress`` argument: True or
    False forces the bar on or off; None shows it only when stderr is a terminal and
    ``TOOLKIT_PROGRESS`` is not ``0``, so logs and test output stay clean.
    """
    from tqdm.auto import tqdm

    disable = None if show is None else not show
    if disable is None:
        env = os.environ.get("TOOLKIT_PROGRESS")
        disable = (env == "0") if env is not None else not sys.stderr.isatty()
    return tqdm(iterable, total=total, desc=desc, disable=disable, unit=unit, leave=False,
                file=sys.stderr, dynamic_ncols=True)
