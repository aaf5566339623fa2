"""`toolkit train`: train the unit-selection weights on the speaker's recorded sequences."""

from toolkit.commands.compare import add_cluster_arguments, add_seed_arguments

ORDER = 55


def register(sub):
    p = sub.add_parser(
        "train", help="train alpha_c/alpha_t (and optionally more) on held-out training sequences",
        description="Re-synthesise training sequences from their alignments (own frames "
        "excluded), compare with the recordings and search the cost parameters: a log grid of "
        "alpha_c/alpha_t, a derivative-free refinement, an optional further search, a Pareto "
        "front of lip sync and smoothness. Writes trained.toml, results.json and reports.")
    p.add_argument("--features", default="lle", help="feature space (default: lle)")
    p.add_argument("--selector", default="viterbi", help="selector (default: viterbi)")
    p.add_argument("--config", help="TOML experiment config ([train] table and the rest)")
    p.add_argument("--db", action="append", metavar="FILE",
                   help="database file (default: the built-in speaker, cached)")
    p.add_argument("--out", help="output folder (default: reports/train-FEATURES-SELECTOR); "
                   "an interrupted run in the same folder resumes")
    p.add_argument("--jobs", type=int, help="parallel workers (default: from the config)")
    add_cluster_arguments(p)
    add_seed_arguments(p, "seed of the training targets, the folds, the further search and "
                       "the statistics: run.seed")
    p.add_argument("--no-embed", action="store_true",
                   help="link the report's videos (videos/*.webm) instead of embedding them")
    p.set_defaults(func=run)


def run(args):
    from pathlib import Path

    from toolkit.commands.compare import overrides_from_args
    from toolkit.config import load_config
    from toolkit.evaluation.protocol import open_database
    from toolkit.evaluation.results import write_results
    from toolkit.evaluation.train import run_train, trained_toml
    from toolkit.files import write_text_atomic
    from toolkit.report.train import render_train_report
    from toolkit.report.videos import videos_line

    ov = overrides_from_args(args)
    ov.pop("features", None)
    cfg = load_config(args.config, ov)
    out = Path(args.out or f"reports/train-{args.features}-{args.selector}")
    db = open_database(cfg)
    res = run_train(cfg, args.features, args.selector, out, db=db)
    write_text_atomic(out / "trained.toml", trained_toml(res))
    write_results(res, out)
    paths = render_train_report(res, out, db, embed=not args.no_embed)
    comp = res["test"]["comparison"]["lip"]
    print(f"\nchosen alpha_c/alpha_t = {res['chosen']['ratio']:.4g} "
          f"(default {res['default_params']['alpha_c'] / res['default_params']['alpha_t']:.4g})")
    print(f"held-out lip-sync error ({res['objective']}, the primary endpoint): trained "
          f"{comp['trained']['mean']:.4g} vs default {comp['default']['mean']:.4g}, paired "
          f"Wilcoxon p = {comp['p']:.3g} "
          f"({'significant' if comp['significant'] else 'not significant'}, n = {comp['n']})")
    sm = res["test"]["comparison"]["smooth"]
    print(f"held-out smoothness |log p95 change ratio| (0: like the recording): trained "
          f"{sm['trained']['mean']:.4g} vs default {sm['default']['mean']:.4g}, Holm-adjusted "
          f"p = {sm['p_holm']:.3g}")
    cv = res["cv_summary"]
    if cv.get("n"):
        print(f"cross-validated lip-sync error of the procedure ({cv['n']} training sequences): "
              f"trained {cv['trained_lip']:.4g} vs default {cv['default_lip']:.4g}")
    print(f"wrote {out / 'trained.toml'}, {out / 'results.json'}, {paths['html']}, {paths['md']}")
    print(videos_line(paths["videos"], not args.no_embed))
    return 0
