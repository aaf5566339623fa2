"""`toolkit plugins`: list the discovered feature spaces, selectors, metrics and landmark
sources."""

ORDER = 10

HEADER = ("name", "package", "plugin", "entry point", "status")


def register(sub):
    p = sub.add_parser("plugins", help="list installed feature spaces, selectors, metrics and "
                       "landmark sources",
                       description="List the plugins found through the entry points "
                       "'toolkit.features', 'toolkit.selectors', 'toolkit.metrics' and "
                       "'toolkit.landmarks', with their package versions and the plugin's own "
                       "version (v...); a plugin that fails to load is listed with its error, "
                       "and a landmark source whose optional packages are missing says which "
                       "extra installs them.")
    p.set_defaults(func=run)


def table(sections) -> list:
    """Lines of ``sections`` (title, rows of cells), with one set of column widths for all,
    so that every column lines up whatever the length of a name or package."""
    rows = [HEADER] + [r for _, rs in sections for r in rs]
    widths = [max(len(r[i]) for r in rows) for i in range(len(HEADER) - 1)]

    def line(cells):
        return "  " + "  ".join(c.ljust(w) for c, w in zip(cells, widths)) + "  " + cells[-1]

    out = [line(HEADER)]
    for title, rs in sections:
        out.append(title)
        out += [line(r) for r in rs] or ["  (none)"]
    return out


def run(args):
    import warnings

    from toolkit import registry

    sections = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # failures are listed below instead
        for group in registry.GROUPS.values():
            plugins = registry.discover(group)
            rows = []
            for name in sorted(plugins):
                info = plugins[name]
                own = (getattr(info.cls, "version", None) if info.ok else None) or "-"
                rows.append((name, f"{info.package or '-'} {info.version or ''}".strip(),
                             f"v{own}", info.value, _status(info)))
            sections.append((f"{registry.KINDS[group]}s ({group}):", rows))
    print("\n".join(table(sections)).rstrip())
    return 0


def _status(info) -> str:
    if not info.ok:
        return f"FAILED: {info.error}"
    missing = getattr(info.cls, "missing_dependencies", None)
    missing = missing() if callable(missing) else []
    if missing:
        return (f"ok (needs {', '.join(missing)}: pip install "
                f"'toolkit[{getattr(info.cls, 'extra', '') or 'all'}]')")
    return "ok"
