"""`toolkit features fit|plot`: fit and cache feature spaces, and look at them."""

from toolkit.commands._common import add_group

ORDER = 30


def _add_common(p):
    p.add_argument("--db", required=True, help="database file (.h5)")
    p.add_argument("--features", default="lle,pca",
                   help="comma-separated feature spaces (default: lle,pca; "
                        "`toolkit plugins` lists them)")
    p.add_argument("--config", help="TOML experiment config: its [split] decides the held-out "
                                    "sequences and [features.params.NAME] the parameters "
                                    "(default: the built-in defaults, as `toolkit compare`)")
    p.add_argument("--exclude", help="comma-separated sequences (names or numbers) to hold out "
                                     "instead of the config's split")
    p.add_argument("--all", action="store_true",
                   help="fit on every sequence (hold nothing out)")
    p.add_argument("--cache-dir", help="where fitted spaces are cached "
                                       "(default: $TOOLKIT_CACHE/features)")


def register(sub):
    p, verbs = add_group(sub, "features", "fit, cache and plot visual feature spaces")

    f = verbs.add_parser(
        "fit", help="fit feature spaces on a database and cache them",
        description="Fit each feature space on the training sequences (the held-out test "
        "sequences of the split are transformed out of sample), join the mouth geometry, "
        "scale to natural frame steps, and cache the result so that `toolkit compare` and "
        "`toolkit train` reuse it.")
    _add_common(f)
    f.add_argument("--refit", action="store_true", help="ignore and overwrite cached spaces")
    f.set_defaults(func=run_fit)

    pl = verbs.add_parser(
        "plot", help="scatter the first two coordinates of feature spaces by viseme",
        description="One panel per feature space: the first two coordinates of every sample, "
        "coloured by viseme class (as the source's Fig. 3 compares LLE and PCA).")
    _add_common(pl)
    pl.add_argument("--out", required=True, help="PNG file to write")
    pl.add_argument("--max-points", type=int, default=20000,
                    help="plot at most this many samples, a seeded random subset "
                         "(default 20000)")
    pl.set_defaults(func=run_plot)


def _setup(args):
    """Database, feature names, held-out sequences and per-plugin parameters."""
    from toolkit.config import load_config
    from toolkit.data.database import load_database
    from toolkit.evaluation.protocol import split_sequences
    from toolkit.registry import parse_names

    db = load_database(args.db)
    names = parse_names(args.features, "features")
    cfg = load_config(args.config)
    if args.all:
        held_out = []
    elif args.exclude:
        held_out = sorted({db.sequence_id(s.strip()) for s in args.exclude.split(",")
                           if s.strip()})
    else:
        sp = cfg["split"]
        held_out = split_sequences(db, sp["test_fraction"], sp["seed"], sp["test_sequences"])
    params = {n: dict(cfg["features"]["params"].get(n, {})) for n in names}
    return db, names, held_out, params


def _fit_all(args, db, names, held_out, params, *, log=print):
    import time

    from toolkit.features import fit_feature_space

    spaces = {}
    for name in names:
        t0 = time.perf_counter()
        space = fit_feature_space(db, name, params[name], exclude_os=held_out,
                                  cache_dir=args.cache_dir, progress=None,
                                  refit=getattr(args, "refit", False))
        wall = time.perf_counter() - t0
        how = (f"cached (fitted in {space.fit_seconds:.1f} s), loaded in {wall:.1f} s"
               if space.cache_hit else f"fitted in {space.fit_seconds:.1f} s")
        n_train = int(space.train_mask.sum())
        log(f"{name:<12} d={space.dim:<3} train {n_train} / held out {len(db) - n_train} "
            f"samples  {how}")
        # what the fit did beyond the usual (LLE: the joining of a disconnected graph)
        for note in space.fit_notes:
            log(f"{'':<12} note: {note}")
        spaces[name] = space
    return spaces


def run_fit(args):
    import time

    t0 = time.perf_counter()
    db, names, held_out, params = _setup(args)
    held = ", ".join(db.sequence_names[o] for o in held_out) or "none"
    print(f"database {db.path}: {len(db)} samples, {db.n_sequences} sequences; "
          f"held out: {held}")
    _fit_all(args, db, names, held_out, params)
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


def run_plot(args):
    import matplotlib
    import numpy as np

    from toolkit.data.phones import VISEMES, viseme_of
    from toolkit.files import atomic_path

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    db, names, held_out, params = _setup(args)
    spaces = _fit_all(args, db, names, held_out, params)
    rng = np.random.default_rng(0)
    pick = np.arange(len(db))
    if len(db) > args.max_points > 0:
        pick = np.sort(rng.choice(len(db), size=args.max_points, replace=False))
    labels = np.array([viseme_of(db.inventory[p]) for p in db.phone[pick]])
    classes = [v for v in list(VISEMES) + ["other"] if np.any(labels == v)]
    cmap = plt.get_cmap("tab10" if len(classes) <= 10 else "tab20")

    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 5), squeeze=False)
    for ax, name in zip(axes[0], names):
        space = spaces[name]
        xy = space.features[pick, :2]
        order = rng.permutation(len(pick))  # no class hidden under the one drawn last
        colours = {v: cmap(k % cmap.N) for k, v in enumerate(classes)}
        ax.scatter(xy[order, 0], xy[order, 1], s=3, alpha=0.6, linewidths=0,
                   c=[colours[v] for v in labels[order]])
        ax.set_title(f"{name} (d={space.dim})")
        ax.set_xlabel(f"{space.column_names[0]} (frame steps)")
        ax.set_ylabel(f"{space.column_names[1]} (frame steps)")
        ax.set_aspect("equal", adjustable="datalim")
    handles = [plt.Line2D([], [], marker="o", ls="", color=cmap(k % cmap.N), label=v)
               for k, v in enumerate(classes)]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(classes), 8), frameon=False)
    kind = "synthetic, built-in speaker" if db.synthetic else "recorded"
    fig.suptitle(f"{db.path} ({kind}): first two coordinates, coloured by viseme")
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    with atomic_path(args.out, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0
