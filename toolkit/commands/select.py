"""`toolkit select`: re-synthesise one recorded sequence (held out) and show the chosen path."""

from toolkit.commands._common import add_params_argument

ORDER = 50


def register(sub):
    p = sub.add_parser(
        "select", help="re-synthesise a recorded sequence by unit selection and show the path",
        description="Synthesise one recorded sequence from its own phone alignment, with its "
        "frames excluded from the candidates and the feature space fitted without it, and "
        "print the chosen path as runs of recorded frames with the cost breakdown.")
    p.add_argument("--db", required=True, help="mouth database (.h5)")
    p.add_argument("--sequence", required=True, help="sequence name or number to re-synthesise")
    p.add_argument("--features", default="lle", help="feature space plugin (default lle)")
    p.add_argument("--selector", default="viterbi", help="selector plugin (default viterbi)")
    add_params_argument(p)
    p.add_argument("--max-candidates", type=int, default=None,
                   help="keep the K candidates per target with the lowest target cost "
                   "(0: all)")
    p.add_argument("--allow-own", action="store_true",
                   help="let the sequence supply its own frames (a sanity check only)")
    p.add_argument("--export", metavar="FILE", default=None,
                   help="also write the selection frame by frame (time, phone, viseme, source "
                   "sequence and frame, mouth size, cost parts) to FILE.json or FILE.tsv")
    p.set_defaults(func=run)


def format_path(db, path, phones_per_run: int = 8) -> str:
    """The path as runs of recorded frames, then the cost breakdown and the timing."""
    lines = [f"{'steps':>11}  {'sequence':<16} {'frames':>11}  phones"]
    labels = db.phones
    # a held image (the same sample on consecutive steps) is one line, not one per step
    rows = []
    for r in path.runs():
        last = rows[-1] if rows else None
        if (last and last["first_fn"] == last["last_fn"] == r["first_fn"] == r["last_fn"]
                and last["os"] == r["os"]):
            last["stop"] = r["stop"]
        else:
            rows.append(dict(r))
    for r in rows:
        ph = labels[path.indices[r["start"]:r["stop"]]]
        collapsed = [p for k, p in enumerate(ph) if k == 0 or ph[k - 1] != p]
        more = " ..." if len(collapsed) > phones_per_run else ""
        name = db.sequence_names[r["os"]] if r["os"] < db.n_sequences else str(r["os"])
        n = r["stop"] - r["start"]
        if r["last_fn"] != r["first_fn"]:
            frames = f"{r['first_fn']}-{r['last_fn']}"
        else:
            frames = f"{r['first_fn']}" + (f" (held {n})" if n > 1 else "")
        lines.append(f"{r['start']:>5}-{r['stop'] - 1:<5}  {name:<16} {frames:>11}  "
                     + " ".join(collapsed[:phones_per_run]) + more)
    b = path.breakdown()
    T = len(path)
    runs = len(path.runs())
    lines.append("")
    lines.append(f"{T} frames in {runs} runs (mean run {T / runs:.1f} frames)")
    lines.append(f"cost: TC {b['tc']:.3f}  g {b['g']:.3f}  f {b['f']:.3f}  CC {b['cc']:.3f}  "
                 f"total {b['total']:.3f} (alpha_t {path.alpha_t:g}, alpha_c {path.alpha_c:g})")
    speech = T / db.fps
    lat_s = path.info.get("lattice_seconds", 0.0)
    comp = path.seconds + lat_s
    rtf = speech / comp if comp > 0 else float("inf")
    lines.append(f"selection {path.selector}: {path.seconds * 1000:.1f} ms search + "
                 f"{lat_s * 1000:.1f} ms lattice for {speech:.2f} s of speech "
                 f"({rtf:.0f}x real time)")
    return "\n".join(lines)


def run(args):
    import warnings

    from toolkit.data.database import load_database
    from toolkit.errors import ConfigError
    from toolkit.features import fit_feature_space
    from toolkit.registry import get_selector
    from toolkit.selection import synthesise
    from toolkit.selection.export import check_export_path, write_selection
    from toolkit.selection.params import check_training, read_params
    from toolkit.selection.targets import sequence_targets

    if args.export:
        check_export_path(args.export)  # a wrong suffix fails before any work
    params, training = read_params(args.params)
    if args.max_candidates is not None:
        params = params.replace(max_candidates=args.max_candidates)
    sel = get_selector(args.selector)()  # an unknown name fails before any work
    db = load_database(args.db)
    os_ = db.sequence_id(args.sequence)
    try:
        notes = check_training(training, database=db.content_hash,
                               test_sequences=[db.sequence_names[os_]],
                               features={args.features: {}}, source=args.params)
    except ConfigError as e:  # a look at one sequence, not a measurement: say so, go on
        notes = [f"{e}; the path below is not a held-out result"]
    for note in notes:
        warnings.warn(note, UserWarning, stacklevel=1)
    space = fit_feature_space(db, args.features, exclude_os=() if args.allow_own else (os_,))
    # the sequence's own alignment over its whole frame range, as the evaluation uses it
    targets = sequence_targets(db, os_)
    path = synthesise(db, space.features, targets=targets, selector=sel, params=params,
                      exclude_os=() if args.allow_own else (os_,))
    held = "own frames allowed" if args.allow_own else "held out"
    print(f"{db.sequence_names[os_]} ({held}), features {args.features}, selector "
          f"{args.selector}, {len(db)} samples")
    print(format_path(db, path))
    if args.export:
        write_selection(args.export, db, path, targets,
                        source={"sequence": db.sequence_names[os_], "features": args.features,
                                "held_out": not args.allow_own})
        print(f"wrote {args.export} ({len(path)} frames)")
    return 0
