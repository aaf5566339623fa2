"""The built-in plugins, installed as the package ``toolkit_plugins``.

They reach the core only through the entry points declared in ``pyproject.toml``
(``toolkit.features``, ``toolkit.selectors`` and ``toolkit.metrics``), exactly as a
third-party plugin does; the core never imports this package.
"""
