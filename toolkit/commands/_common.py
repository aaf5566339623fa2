"""Small helpers shared by the command modules (standard library only at import)."""

from __future__ import annotations


def add_group(sub, name: str, help: str):
    """A noun with verbs (``toolkit corpus make``); bare ``toolkit corpus`` prints its help."""
    p = sub.add_parser(name, help=help, description=help)
    p.set_defaults(_parser=p)
    return p, p.add_subparsers(dest=f"{name}_command", metavar="VERB")


def add_params_argument(p) -> None:
    """The one ``--params`` flag of every command that selects (read by
    :func:`toolkit.selection.params.load_params`)."""
    p.add_argument("--params", default=None, metavar="TOML",
                   help="cost parameters: a TOML file with a [costs] table, e.g. the "
                   "trained.toml written by `toolkit train`, or an experiment config "
                   "(default: the published values)")
