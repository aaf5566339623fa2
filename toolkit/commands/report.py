"""`toolkit report results.json`: re-render the reports from a results file alone."""

ORDER = 60


def register(sub):
    p = sub.add_parser("report", help="re-render report.html and report.md from a results.json",
                       description="Render report.html and report.md from a results file alone "
                       "(nothing is recomputed). The videos are rendered from the selections "
                       "the results store and the database they were made from, when that "
                       "database is at hand (the one the results' config names, or --db); "
                       "otherwise the report says so.")
    p.add_argument("results", help="results.json written by `toolkit compare` or `toolkit train`")
    p.add_argument("--out", help="output folder (default: beside the results file)")
    p.add_argument("--db", help="the database the results were made from (default: the one "
                   "their config names; the built-in speaker only if cached)")
    p.add_argument("--no-embed", action="store_true",
                   help="link the videos (videos/*.webm beside the report) instead of "
                   "embedding them in report.html")
    p.set_defaults(func=run)


def run(args):
    from pathlib import Path

    from toolkit.evaluation.results import load_results
    from toolkit.report.videos import results_database, videos_line

    res = load_results(args.results)
    out = Path(args.out) if args.out else Path(args.results).parent
    if res.get("kind") == "train":
        from toolkit.report.train import render_train_report as render
    else:
        from toolkit.report.compare import render_report as render
    db, why = results_database(res, args.db)
    paths = render(res, out, db, embed=not args.no_embed, db_missing=why or "")
    print(f"wrote {paths['html']} and {paths['md']}")
    print(videos_line(paths["videos"], not args.no_embed))
    return 0
