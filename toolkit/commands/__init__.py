"""One module per `toolkit` subcommand, each with ``register(subparsers)``.

Modules here import only the standard library at module level (``toolkit --help`` must
answer in well under a second); they set ``func`` on their parser to a function that takes
the parsed arguments and returns an exit status.
"""
