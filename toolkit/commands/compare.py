"""`toolkit compare`: score every feature space x selector on held-out recorded sequences."""

from toolkit.commands._common import add_params_argument

ORDER = 50


def register(sub):
    p = sub.add_parser(
        "compare", help="compare feature spaces and selectors on held-out sequences",
        description="Synthesise held-out recorded sequences from their phone alignments alone, "
        "for every feature space x selector, score them against the recordings, and write "
        "results.json, results.csv, report.html and report.md.")
    p.add_argument("--features", help="comma-separated feature spaces (default: from the config)")
    p.add_argument("--selectors", help="comma-separated selectors (default: from the config)")
    p.add_argument("--metrics", help="comma-separated metrics (default: from the config; there "
                   "empty: every installed metric the database can feed; see `toolkit plugins`)")
    p.add_argument("--config", help="TOML experiment config (default: configs/default.toml values)")
    p.add_argument("--db", help="database file (default: the built-in speaker, cached)")
    p.add_argument("--out", help="output folder (default: reports/compare-YYYYmmdd-HHMMSS)")
    p.add_argument("--jobs", type=int, help="parallel workers (default: from the config; -1: all)")
    p.add_argument("--sweep", action="append", metavar="PATH=V1,V2,...",
                   help="sweep a parameter, e.g. features.lle.n_neighbors=8,12,20 or "
                   "costs.alpha_c=0.1,1,10 (repeatable; added to the config's [sweep])")
    p.add_argument("--sweep-mode", choices=("product", "zip"),
                   help="every combination of the swept values (product, the default) or "
                   "the i-th values together (zip): sweep.mode")
    add_params_argument(p)
    add_seed_arguments(p, "seed of the statistics (bootstrap resamples): run.seed")
    p.add_argument("--allow-own", action="store_true",
                   help="sanity check: let each test sequence's own frames be candidates")
    p.add_argument("--no-embed", action="store_true",
                   help="link the report's videos (videos/*.webm beside it) instead of "
                   "embedding them in report.html")
    p.set_defaults(func=run)


def add_seed_arguments(p, seed_help: str) -> None:
    """``--split-seed`` (split.seed: which sequences are held out) and ``--seed`` (run.seed),
    so that the statistics can be redrawn on the same split and the other way round."""
    p.add_argument("--split-seed", type=int, metavar="N",
                   help="seed of the held-out test sequences: split.seed")
    p.add_argument("--seed", type=int, metavar="N", help=seed_help)


def parse_sweep(texts) -> dict:
    """``--sweep PATH=V1,V2`` flags as a ``[sweep]`` table; each value is read as TOML
    (``8`` an int, ``0.1`` a float, ``true`` a bool), else kept as a string."""
    import tomllib

    from toolkit.errors import ConfigError

    out = {}
    for text in texts or ():
        path, eq, values = str(text).partition("=")
        path = path.strip()
        if not eq or not path or not values.strip():
            raise ConfigError(f"--sweep {text!r}: expected PATH=V1,V2,..., e.g. "
                              "--sweep features.lle.n_neighbors=8,12,20")
        vals = []
        for v in values.split(","):
            v = v.strip()
            if not v:
                raise ConfigError(f"--sweep {text!r}: an empty value; separate values by "
                                  "single commas")
            try:
                vals.append(tomllib.loads(f"v = {v}")["v"])
            except tomllib.TOMLDecodeError:
                vals.append(v)
        if path in out:
            raise ConfigError(f"--sweep {path} is given twice; list all its values in one flag")
        out[path] = vals
    return out


def overrides_from_args(args) -> dict:
    """Command-line flags as config overrides (shared by compare and train)."""
    ov = {}
    if getattr(args, "features", None):
        ov.setdefault("features", {})["names"] = [s.strip() for s in args.features.split(",") if s.strip()]
    if getattr(args, "selectors", None):
        ov.setdefault("selectors", {})["names"] = [s.strip() for s in args.selectors.split(",") if s.strip()]
    if getattr(args, "metrics", None):
        ov.setdefault("metrics", {})["names"] = [s.strip() for s in args.metrics.split(",") if s.strip()]
    if getattr(args, "db", None):
        ov.setdefault("corpus", {})["db"] = args.db
    if getattr(args, "jobs", None) is not None:
        ov.setdefault("run", {})["jobs"] = args.jobs
    if getattr(args, "seed", None) is not None:
        ov.setdefault("run", {})["seed"] = args.seed
    if getattr(args, "split_seed", None) is not None:
        ov.setdefault("split", {})["seed"] = args.split_seed
    if getattr(args, "sweep", None):
        ov.setdefault("sweep", {}).update(parse_sweep(args.sweep))
    if getattr(args, "sweep_mode", None):
        ov.setdefault("sweep", {})["mode"] = args.sweep_mode
    return ov


def check_params_file(training, cfg, source, db=None):
    """Refuse a trained file whose training saw the comparison's test sequences; warn
    when it was trained on another database or for another feature space. Returns the
    database (opened here when a check needs it)."""
    import warnings

    from toolkit.evaluation.protocol import open_database, split_sequences
    from toolkit.evaluation.variants import plan_comparison
    from toolkit.selection.params import check_training

    if training is None:
        return db
    db = open_database(cfg) if db is None else db
    sp = cfg["split"]
    test = split_sequences(db, sp["test_fraction"], sp["seed"], sp["test_sequences"])
    # by plugin: a variant is the plugin it runs, with its parameters
    features = {v.plugin: v.params for v in plan_comparison(cfg).features.values()}
    for w in check_training(training, database=db.content_hash,
                            test_sequences=[db.sequence_names[o] for o in test],
                            features=features, source=source):
        warnings.warn(w, UserWarning, stacklevel=2)
    return db


def run(args):
    import time
    from pathlib import Path

    from toolkit.config import load_config
    from toolkit.evaluation.compare import run_compare
    from toolkit.evaluation.protocol import open_database
    from toolkit.evaluation.results import write_results
    from toolkit.report.compare import render_report, terminal_table
    from toolkit.report.videos import videos_line
    from toolkit.selection.params import costs_table, read_params

    ov = overrides_from_args(args)
    training = None
    if args.params:
        params, training = read_params(args.params)
        ov["costs"] = costs_table(params)
    cfg = load_config(args.config, ov)
    db = check_params_file(training, cfg, args.params)
    out = Path(args.out or f"reports/compare-{time.strftime('%Y%m%d-%H%M%S')}")
    db = db if db is not None else open_database(cfg)
    res = run_compare(cfg, db=db, allow_own=args.allow_own)
    write_results(res, out)
    paths = render_report(res, out, db, embed=not args.no_embed)
    print()
    print(terminal_table(res))
    print(f"\nwrote {out / 'results.json'}, {out / 'results.csv'}, {paths['html']}, {paths['md']} "
          f"({res['wall_seconds']:.0f} s)")
    print(videos_line(paths["videos"], not args.no_embed))
    return 0
