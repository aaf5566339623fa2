"""`toolkit corpus make|info|show`: the built-in speaker and database summaries."""

from toolkit.commands._common import add_group

ORDER = 20


def register(sub):
    p, verbs = add_group(sub, "corpus", "make, inspect and look at mouth databases")

    m = verbs.add_parser("make", help="generate the built-in (synthetic) speaker",
                         description="Generate a complete mouth database of the built-in "
                         "procedural speaker: sentences, phone alignments, coarticulated "
                         "articulation, rendered mouths and a background face sequence.")
    m.add_argument("--out", required=True, help="database file to write (.h5)")
    m.add_argument("--minutes", type=float, default=10.0, help="speech to generate (default 10)")
    m.add_argument("--fps", type=float, default=25.0, help="video frame rate (default 25)")
    m.add_argument("--size", type=int, default=64, help="mouth image size in pixels (default 64)")
    m.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    m.set_defaults(func=run_make)

    i = verbs.add_parser("info", help="print a summary of a database")
    i.add_argument("db", help="database file (.h5)")
    i.add_argument("--few", type=int, default=50,
                   help="flag phones with fewer samples than this (default 50)")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    i.set_defaults(func=run_info)

    s = verbs.add_parser("show", help="write a contact sheet of mouth samples (PNG)")
    s.add_argument("db", help="database file (.h5)")
    s.add_argument("--out", required=True, help="PNG file to write")
    s.add_argument("--phones", default=None,
                   help="comma-separated phones to show (default: a spread of visemes)")
    s.add_argument("--per-phone", type=int, default=6, help="samples per phone (default 6)")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=run_show)


def run_make(args):
    import time

    from toolkit.speaker import make_corpus

    t0 = time.perf_counter()
    db = make_corpus(args.out, minutes=args.minutes, fps=args.fps, size=args.size,
                     seed=args.seed)
    print(f"wrote {args.out}: {len(db)} samples, {db.n_sequences} sequences, "
          f"{len(db) / db.fps / 60:.1f} min at {db.fps:g} fps, "
          f"{db.image_shape[0]}x{db.image_shape[1]} mouths ({time.perf_counter() - t0:.1f} s)")
    return 0


def run_info(args):
    import json

    from toolkit.data.database import load_database

    db = load_database(args.db)
    s = db.summary(few=args.few)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"database   {s['path']}")
    print(f"kind       {'synthetic (built-in speaker)' if s['synthetic'] else 'recorded'}")
    print(f"samples    {s['samples']}")
    print(f"sequences  {s['sequences']}")
    print(f"duration   {s['minutes']:.2f} min at {s['fps']:g} fps")
    print(f"images     {s['image_size'][0]}x{s['image_size'][1]}x{s['image_size'][2]}")
    print(f"background {s['background_frames']} frames")
    if s["articulation"]:
        print(f"ground truth articulation: {', '.join(s['articulation'])}")
    prov = s["provenance"]
    if prov:
        print("provenance " + ", ".join(f"{k}={v}" for k, v in sorted(prov.items())
                                         if not isinstance(v, (dict, list))))
    print("phone counts:")
    items = list(s["phones"].items())
    for k in range(0, len(items), 6):
        print("  " + "  ".join(f"{p:<3} {c:>6}" for p, c in items[k:k + 6]))
    if s["few_samples"]:
        print(f"phones with fewer than {s['few_threshold']} samples: "
              + ", ".join(f"{p} ({s['phones'][p]})" for p in s["few_samples"]))
    return 0


def run_show(args):
    from toolkit.data.database import load_database
    from toolkit.report.sheet import contact_sheet

    db = load_database(args.db)
    phones = [p.strip().upper() for p in args.phones.split(",")] if args.phones else None
    contact_sheet(db, args.out, phones=phones, per_phone=args.per_phone, seed=args.seed)
    print(f"wrote {args.out}")
    return 0
