"""`toolkit survey make|serve|export|analyse`: subjective tests on a compare run."""

from toolkit.commands._common import add_group

ORDER = 75


def register(sub):
    p, verbs = add_group(sub, "survey", "make, serve and analyse subjective tests (turing, "
                         "ab, mos) on a compare run")

    m = verbs.add_parser(
        "make", help="render the clips and rater lists of a survey",
        description="Build a subjective test from a compare run: short clips of the recorded "
        "and synthesised test sequences rendered onto the background face, every rater seeing "
        "every sentence once per condition in its own seeded order, with attention checks.")
    m.add_argument("--results", required=True, help="results.json of a `toolkit compare` run")
    m.add_argument("--out", required=True, help="survey folder to create")
    m.add_argument("--design", choices=["turing", "ab", "mos"], default="turing",
                   help="turing: recording or computer-made?; ab: which of two is more "
                   "natural?; mos: 1-5 ratings (default turing)")
    m.add_argument("--db", help="the database the comparison ran on (default: the one its "
                   "config names, e.g. the cached built-in speaker)")
    m.add_argument("--raters", type=int, default=20, help="rater lists to make (default 20)")
    m.add_argument("--sentences", type=int, help="use this many test sequences (default all)")
    m.add_argument("--combinations", help="comma-separated features/selector keys (default: "
                   "every combination that ran)")
    m.add_argument("--seconds", type=float, default=3.0,
                   help="longest clip in seconds (default 3)")
    m.add_argument("--checks", type=int, default=2, help="attention checks per rater (default 2)")
    m.add_argument("--seed", type=int, default=0, help="seed of the orders and clip names")
    m.set_defaults(func=run_make)

    s = verbs.add_parser(
        "serve", help="serve a survey to raters over HTTP",
        description="Serve the survey as a web page, one link per rater (printed, and written "
        "to links.txt); answers go to answers.sqlite in the survey folder as they come.")
    s.add_argument("folder", help="survey folder (from `toolkit survey make`)")
    s.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1; 0.0.0.0 for a local network)")
    s.add_argument("--port", type=int, default=8000, help="port (default 8000; 0: any free)")
    s.set_defaults(func=run_serve)

    e = verbs.add_parser("export", help="write a survey's answers as CSV")
    e.add_argument("folder", help="survey folder")
    e.add_argument("--out", help="CSV file to write (default FOLDER/answers.csv; - for stdout)")
    e.set_defaults(func=run_export)

    a = verbs.add_parser(
        "analyse", help="statistics and a report of a survey's answers",
        description="Exclude raters who failed attention checks, then: turing, proportion "
        "judged a recording with Wilson intervals and exact binomial tests; ab, Bradley-Terry "
        "strengths; mos, mean scores; bootstrap intervals over raters and sentences.")
    a.add_argument("folder", help="survey folder")
    a.add_argument("--out", help="report folder (default reports/survey-FOLDERNAME)")
    a.add_argument("--bootstrap", type=int, default=2000, help="bootstrap replicates (default 2000)")
    a.add_argument("--alpha", type=float, default=0.05, help="1 - confidence level (default 0.05)")
    a.add_argument("--min-check-pass", type=float, default=1.0,
                   help="share of its attention checks a rater must pass (default 1: all)")
    a.add_argument("--seed", type=int, default=0)
    a.set_defaults(func=run_analyse)


def run_make(args):
    from toolkit.data.database import load_database
    from toolkit.survey import make_survey

    db = load_database(args.db) if args.db else None
    combos = [c.strip() for c in args.combinations.split(",") if c.strip()] \
        if args.combinations else None
    make_survey(args.results, args.out, design=args.design, db=db, raters=args.raters,
                sentences=args.sentences, combinations=combos, seconds=args.seconds,
                checks=args.checks, seed=args.seed)
    return 0


def run_serve(args):
    from toolkit.survey import serve

    serve(args.folder, host=args.host, port=args.port)
    return 0


def run_export(args):
    import sys
    from pathlib import Path

    from toolkit.survey import AnswerStore

    store = AnswerStore(args.folder)
    if args.out == "-":
        sys.stdout.write(store.export_csv())
        return 0
    out = Path(args.out) if args.out else Path(args.folder) / "answers.csv"
    store.export_csv(out)
    print(f"wrote {out}: {len(store.answers())} answers")
    return 0


def run_analyse(args):
    from pathlib import Path

    from toolkit.survey import AnswerStore, analyse, render_report

    store = AnswerStore(args.folder)
    res = analyse(store.manifest, store.answers(), n_boot=args.bootstrap, alpha=args.alpha,
                  seed=args.seed, min_check_pass=args.min_check_pass)
    out = Path(args.out or f"reports/survey-{Path(args.folder).resolve().name}")
    paths = render_report(res, out)
    r = res["raters"]
    print(f"{res['design']}: {r['kept']} of {r['total']} raters kept ({r['failed_attention']} "
          f"failed attention checks, {r['no_check_answered']} answered none, "
          f"{r['total'] - r['started']} did not start); {res['answers']['used']} answers used")
    print(f"wrote {paths['json']}, {paths['html']}, {paths['md']}")
    return 0
