"""`toolkit report results.json`: re-render the reports from a results file alone."""

ORDER = 60


def register(sub):
    p = sub.add_parser("report", help="re-render report.html and report.md from a results.json",
                       description="Render report.html and report.md from a results file alone "
                       "(nothing is recomputed).")
    p.add_argument("results", help="results.json written by `toolkit compare` or `toolkit train`")
    p.add_argument("--out", help="output folder (default: beside the results file)")
    p.set_defaults(func=run)


def run(args):
    from pathlib import Path

    from toolkit.evaluation.results import load_results

    res = load_results(args.results)
    out = Path(args.out) if args.out else Path(args.results).parent
    if res.get("kind") == "train":
        from toolkit.report.train import render_train_report as render
    else:
        from toolkit.report.compare import render_report as render
    paths = render(res, out)
    print(f"wrote {paths['html']} and {paths['md']}")
    return 0
