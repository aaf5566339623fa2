"""Plugin discovery through entry points, with validation at registration.

Feature extractors are found in the entry-point group ``toolkit.features``, selectors in
``toolkit.selectors``, metrics in ``toolkit.metrics`` and landmark sources in
``toolkit.landmarks`` (constants in :mod:`toolkit`). The
built-in plugins are registered in this project's ``pyproject.toml`` exactly as a
third-party package registers its own.

Discovery never crashes the host: a plugin that fails to import or does not match its
contract becomes a :class:`PluginInfo` with ``error`` set, a ``RuntimeWarning`` names it,
and the other plugins stay usable. Asking for an unknown name raises
:class:`~toolkit.errors.PluginError` listing the installed names.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from importlib import metadata

from toolkit import (
    FEATURES_GROUP,
    LANDMARKS_GROUP,
    METRIC_NEEDS,
    METRICS_GROUP,
    SELECTORS_GROUP,
)
from toolkit.errors import PluginError

GROUPS = {"features": FEATURES_GROUP, "selectors": SELECTORS_GROUP, "metrics": METRICS_GROUP,
          "landmarks": LANDMARKS_GROUP}
#: What one plugin of each group is called in messages.
KINDS = {FEATURES_GROUP: "feature space", SELECTORS_GROUP: "selector", METRICS_GROUP: "metric",
         LANDMARKS_GROUP: "landmark source"}

#: Methods each kind of plugin must have.
_REQUIRED_METHODS = {FEATURES_GROUP: ("fit", "transform", "get_params"),
                     SELECTORS_GROUP: ("select",),
                     METRICS_GROUP: ("score",),
                     LANDMARKS_GROUP: ("locate", "get_params")}

# Entry points added at run time (tests, notebooks): group -> list of EntryPoint.
_extra: dict[str, list] = {g: [] for g in GROUPS.values()}
_cache: dict[str, dict] = {}


@dataclass
class PluginInfo:
    """One discovered plugin: its name, where it comes from, and its class or its error."""

    name: str
    group: str
    value: str
    package: str | None
    version: str | None
    cls: type | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def register_entry_point(group: str, name: str, value: str) -> None:
    """Register a plugin given as ``module:Class`` without installing a package."""
    if group not in _extra:
        raise PluginError(f"unknown entry-point group {group!r}; use one of {list(_extra)}")
    _extra[group].append(metadata.EntryPoint(name=name, value=value, group=group))
    _cache.pop(group, None)


def unregister_entry_point(group: str, name: str) -> None:
    _extra[group] = [ep for ep in _extra[group] if ep.name != name]
    _cache.pop(group, None)


def clear_cache() -> None:
    _cache.clear()


def _validate(cls, name: str, group: str) -> None:
    if not isinstance(cls, type):
        raise PluginError(f"entry point {name!r} must name a class, got {type(cls).__name__}")
    cls_name = getattr(cls, "name", None)
    if cls_name != name:
        raise PluginError(
            f"{cls.__module__}.{cls.__qualname__}.name is {cls_name!r} but its entry point is "
            f"named {name!r}; they must be equal (the name users type)"
        )
    if name != name.lower():
        raise PluginError(f"plugin name {name!r} must be lower case")
    missing = [m for m in _REQUIRED_METHODS[group] if not callable(getattr(cls, m, None))]
    if missing:
        raise PluginError(
            f"{cls.__module__}.{cls.__qualname__} lacks the method(s) {missing} that a "
            f"{group} plugin must have"
        )
    if group == METRICS_GROUP:
        validate_metric(cls)
    if group == LANDMARKS_GROUP:
        validate_landmark_source(cls)


def validate_landmark_source(source) -> None:
    """Check a landmark source's declared ``version``, ``reads_frames``, ``requires``,
    ``extra`` and ``notice`` (class or instance).

    Raises
    ------
    PluginError
        Naming the attribute that is wrong and what it must be.
    """
    cls = source if isinstance(source, type) else type(source)
    where = f"{cls.__module__}.{cls.__qualname__}"
    version = getattr(source, "version", None)
    if not isinstance(version, str) or not version:
        raise PluginError(f"{where}.version is {version!r}; it must be a non-empty str")
    reads = getattr(source, "reads_frames", None)
    if not isinstance(reads, bool):
        raise PluginError(f"{where}.reads_frames is {reads!r}; it must be True (a detector, "
                          "reading the frames) or False (a reader of a file made with path=)")
    requires = getattr(source, "requires", None)
    if not isinstance(requires, tuple) or not all(
            isinstance(r, tuple) and len(r) == 2 and all(isinstance(x, str) and x for x in r)
            for r in requires):
        raise PluginError(f"{where}.requires is {requires!r}; it must be a tuple of "
                          "(import name, distribution name) pairs of str")
    for attr in ("extra", "notice"):
        v = getattr(source, attr, None)
        if not isinstance(v, str):
            raise PluginError(f"{where}.{attr} is {v!r}; it must be a str")
    if requires and not getattr(source, "extra", ""):
        raise PluginError(f"{where}.extra is empty; a source with requires must name the pip "
                          "extra that installs them")


def validate_metric(metric) -> None:
    """Check a metric's declared direction, label and needs (class or instance).

    Raises
    ------
    PluginError
        Naming the attribute that is wrong and what it must be.
    """
    cls = metric if isinstance(metric, type) else type(metric)
    where = f"{cls.__module__}.{cls.__qualname__}"
    direction = getattr(metric, "direction", None)
    if isinstance(direction, bool) or direction not in (-1, 0, 1):
        raise PluginError(f"{where}.direction is {direction!r}; it must be +1 (higher is "
                          "better), -1 (lower is better) or 0 (informational)")
    label = getattr(metric, "label", None)
    if not isinstance(label, str) or not label.strip():
        raise PluginError(f"{where}.label is {label!r}; it must be a non-empty str (what a "
                          "report shows)")
    needs = getattr(metric, "needs", None)
    if isinstance(needs, str) or not isinstance(needs, (tuple, list, set, frozenset)):
        raise PluginError(f"{where}.needs is {needs!r}; it must be a tuple of names from "
                          f"{', '.join(METRIC_NEEDS)}")
    unknown = [n for n in needs if n not in METRIC_NEEDS]
    if unknown:
        raise PluginError(f"{where}.needs has unknown input(s) {unknown}; valid: "
                          f"{', '.join(METRIC_NEEDS)}")


def discover(group: str) -> dict[str, PluginInfo]:
    """All plugins of ``group`` by name, loaded and validated once (cached)."""
    if group in GROUPS:
        group = GROUPS[group]
    if group in _cache:
        return _cache[group]
    found: dict[str, PluginInfo] = {}
    eps = list(metadata.entry_points(group=group)) + list(_extra.get(group, []))
    for ep in eps:
        dist = getattr(ep, "dist", None)
        info = PluginInfo(name=ep.name, group=group, value=ep.value,
                          package=dist.metadata["Name"] if dist else None,
                          version=dist.version if dist else None)
        try:
            cls = ep.load()
            _validate(cls, ep.name, group)
            info.cls = cls
            if info.version is None:
                info.version = str(getattr(cls, "version", None) or "unknown")
        except Exception as e:  # noqa: BLE001 - any plugin failure must not crash the host
            info.error = f"{type(e).__name__}: {e}"
            warnings.warn(f"plugin {ep.name!r} ({ep.value}) in {group} failed to load: "
                          f"{info.error}", RuntimeWarning, stacklevel=2)
        found[ep.name] = info  # later registrations override earlier ones of the same name
    _cache[group] = found
    return found


def get_plugin(group: str, name: str) -> type:
    """The class of plugin ``name`` in ``group``; a clear error when unknown or broken."""
    group = GROUPS.get(group, group)
    plugins = discover(group)
    kind = KINDS.get(group, group)
    if name not in plugins:
        names = sorted(n for n, p in plugins.items() if p.ok)
        raise PluginError(f"unknown {kind} {name!r}; installed: {', '.join(names) or 'none'}")
    info = plugins[name]
    if not info.ok:
        raise PluginError(f"{kind} {name!r} is installed but failed to load: {info.error}")
    return info.cls


def get_feature_extractor(name: str) -> type:
    return get_plugin(FEATURES_GROUP, name)


def get_selector(name: str) -> type:
    return get_plugin(SELECTORS_GROUP, name)


def get_metric(name: str) -> type:
    return get_plugin(METRICS_GROUP, name)


def make_feature_extractor(name: str, **params):
    return get_feature_extractor(name)(**params)


def make_selector(name: str, **params):
    return get_selector(name)(**params)


def make_metric(name: str):
    return get_metric(name)()


def get_landmark_source(name: str) -> type:
    return get_plugin(LANDMARKS_GROUP, name)


def parse_names(text: str, group: str) -> list[str]:
    """Split ``'lle,pca'`` and check every name is an installed plugin of ``group``."""
    names = [t.strip() for t in str(text).split(",") if t.strip()]
    if not names:
        raise PluginError(f"no plugin names given in {text!r}")
    for n in names:
        get_plugin(group, n)
    return names
