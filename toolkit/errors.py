"""Exceptions a user can act on: each message names the file, key or value and the fix."""


class ToolkitError(Exception):
    """Base class of the errors the CLI reports as one clean line instead of a traceback."""


class DatabaseError(ToolkitError):
    """A mouth database file is missing, malformed or inconsistent."""


class AlignmentError(ToolkitError):
    """A phone alignment file is malformed."""


class PluginError(ToolkitError):
    """A plugin is unknown, fails to load or does not match its contract."""


class ConfigError(ToolkitError):
    """A configuration key or value is unknown or out of range."""


class MissingDependencyError(ToolkitError, ImportError):
    """An optional dependency is needed for the requested feature and is not installed."""

    def __init__(self, package: str, extra: str, purpose: str):
        self.package = package
        self.extra = extra
        super().__init__(
            f"{purpose} needs the package '{package}', which is not installed; "
            f"install it with: pip install 'toolkit[{extra}]'"
        )
