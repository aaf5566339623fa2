"""The built-in plugins, installed as the package ``toolkit_plugins``.

They reach the core only through the entry points declared in ``pyproject.toml``
(``toolkit.features`` and ``toolkit.selectors``), exactly as a third-party plugin does; the
core never imports this package.
"""
