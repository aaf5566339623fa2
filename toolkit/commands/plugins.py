"""`toolkit plugins`: list the discovered feature-space and selector plugins."""

ORDER = 10


def register(sub):
    p = sub.add_parser("plugins", help="list installed feature-space and selector plugins",
                       description="List the plugins found through the entry points "
                       "'toolkit.features' and 'toolkit.selectors', with their package "
                       "versions and the plugin's own version (v...); a plugin that fails to "
                       "load is listed with its error.")
    p.set_defaults(func=run)


def run(args):
    import warnings

    from toolkit import registry

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # failures are listed below instead
        for kind, group in registry.GROUPS.items():
            print(f"{kind} ({group}):")
            plugins = registry.discover(group)
            if not plugins:
                print("  (none)")
            for name in sorted(plugins):
                info = plugins[name]
                pkg = f"{info.package or '-'} {info.version or ''}".strip()
                own = (getattr(info.cls, "version", None) if info.ok else None) or "-"
                status = "ok" if info.ok else f"FAILED: {info.error}"
                print(f"  {name:<12} {pkg:<16} v{own!s:<6} {info.value:<48} {status}")
    return 0
