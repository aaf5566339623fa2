"""The `toolkit` command line.

Every subcommand lives in its own module under :mod:`toolkit.commands` and exposes
``register(subparsers)``; this module finds them, so adding a command touches no shared file.
Command modules import only the standard library at module level, so ``toolkit --help``
stays fast; the heavy work is imported when a command runs.

Convention: ``toolkit NOUN [VERB] [--db DB] [--out PATH] ...``. Errors a user can act on
(:class:`~toolkit.errors.ToolkitError`) are printed as one line, exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from toolkit import __version__


def build_parser() -> argparse.ArgumentParser:
    import toolkit.commands as commands

    parser = argparse.ArgumentParser(
        prog="toolkit",
        description="A research bench for image-based talking heads: mouth databases, "
        "feature spaces, unit selection, comparison and training.",
    )
    parser.add_argument("--version", action="version", version=f"toolkit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    mods = []
    for info in pkgutil.iter_modules(commands.__path__):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"toolkit.commands.{info.name}")
        mods.append((getattr(mod, "ORDER", 100), info.name, mod))
    for _, _, mod in sorted(mods, key=lambda t: (t[0], t[1])):
        mod.register(sub)
    return parser


def main(argv=None) -> int:
    from toolkit.errors import ToolkitError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        # `toolkit` alone, or a noun without its verb
        target = getattr(args, "_parser", parser)
        target.print_help()
        return 0 if args.command is None else 2
    try:
        rc = args.func(args)
    except ToolkitError as e:
        print(f"toolkit: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("toolkit: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # output piped into `head` and the like: stop quietly, as Unix tools do
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return int(rc or 0)


if __name__ == "__main__":
    raise SystemExit(main())
