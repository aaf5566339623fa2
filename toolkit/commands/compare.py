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
    p.add_argument("--db", action="append", metavar="FILE",
                   help="database file (default: the built-in speaker, cached); repeat it "
                   "to compare several speakers in one run, with pooled statistics")
    p.add_argument("--out", help="output folder (default: reports/compare-YYYYmmdd-HHMMSS)")
    p.add_argument("--jobs", type=int, help="parallel workers (default: from the config; -1: all)")
    p.add_argument("--sweep", action="append", metavar="PATH=V1,V2,...",
                   help="sweep a parameter, e.g. features.lle.n_neighbors=8,12,20 or "
                   "costs.alpha_c=0.1,1,10 (repeatable; added to the config's [sweep])")
    p.add_argument("--sweep-mode", choices=("product", "zip"),
                   help="every combination of the swept values (product, the default) or "
                   "the i-th values together (zip): sweep.mode")
    add_cluster_arguments(p)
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
def add_cluster_arguments(p) -> None:
    """``--scheduler``, ``--cluster`` and the TLS files (``[run]``), shared with train."""
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on the Dask cluster of this scheduler, tcp://HOST:PORT (a trusted "
                   "network only: Dask runs the pickled tasks it is sent) or tls://HOST:PORT "
                   "(default: run.scheduler)")
    p.add_argument("--cluster", metavar="local:N",
                   help="start a Dask LocalCluster of N worker processes on this machine")
    p.add_argument("--tls-ca-file", metavar="FILE",
                   help="tls://: the CA certificate (default: run.tls_ca_file, else dask's "
                   "distributed.comm.tls.ca-file)")
    p.add_argument("--tls-cert", metavar="FILE",
                   help="tls://: this client's certificate (distributed.comm.tls.client.cert)")
    p.add_argument("--tls-key", metavar="FILE",
                   help="tls://: this client's private key (distributed.comm.tls.client.key)")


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
        dbs = [args.db] if isinstance(args.db, str) else list(args.db)
        ov.setdefault("corpus", {})["db"] = dbs[0] if len(dbs) == 1 else dbs
    if getattr(args, "jobs", None) is not None:
        ov.setdefault("run", {})["jobs"] = args.jobs
    for flag, key in (("scheduler", "scheduler"), ("cluster", "cluster"),
                      ("tls_ca_file", "tls_ca_file"), ("tls_cert", "tls_cert"),
                      ("tls_key", "tls_key")):
        if getattr(args, flag, None):
            ov.setdefault("run", {})[key] = getattr(args, flag)
    if getattr(args, "scheduler", None):
        ov["run"].setdefault("cluster", "")  # the command line's scheduler wins
    if getattr(args, "cluster", None):
        ov["run"].setdefault("scheduler", "")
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
    from toolkit.evaluation.protocol import database_files, open_database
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
    out = Path(args.out or f"reports/compare-{time.strftime('%Y%m%d-%H%M%S')}")
    if len(database_files(cfg)) > 1:
        return run_speakers(args, cfg, training, out)
    db = check_params_file(training, cfg, args.params)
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


def run_speakers(args, cfg, training, out):
    """Several databases: each speaker's results and report in ``OUT/speakers/NAME/``, the
    pooled ones (a per-speaker table, blocked statistics) in ``OUT``."""
    from toolkit.data.database import load_database
    from toolkit.evaluation.compare import run_compare_speakers
    from toolkit.evaluation.protocol import database_files, speaker_names
    from toolkit.evaluation.results import write_results
    from toolkit.report.compare import render_report, terminal_table
    from toolkit.report.videos import videos_line

    files = database_files(cfg)
    dbs = []
    for name, f in zip(speaker_names(files), files):
        db = load_database(f)
        check_params_file(training, cfg, args.params, db)
        dbs.append((name, db))
    pooled, per = run_compare_speakers(cfg, dbs, allow_own=args.allow_own)
    for (name, db) in dbs:
        sub = out / "speakers" / name
        write_results(per[name], sub)
        render_report(per[name], sub, db, embed=not args.no_embed)
    write_results(pooled, out)
    paths = render_report(pooled, out, None, embed=not args.no_embed,
                          db_missing="several speakers were pooled: each speaker's report "
                          "(speakers/NAME/report.html) has its videos")
    print()
    print(terminal_table(pooled))
    print(f"\nwrote {out / 'results.json'}, {out / 'results.csv'}, {paths['html']}, "
          f"{paths['md']} and per speaker {out / 'speakers'}/NAME/ "
          f"({pooled['wall_seconds']:.0f} s)")
    print(videos_line(paths["videos"], not args.no_embed))
    return 0
