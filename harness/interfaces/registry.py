"""Plugin discovery and the registry of extensions, with per-plugin isolation.

pluggy's own `load_setuptools_entrypoints` stops at the first plugin that fails to import, so we walk the
`rcrm_harness` entry points ourselves, one try/except per plugin, and call each plugin's hook implementations one at
a time so every registered class is checked knowing which plugin sent it. A broken plugin becomes a status line
(name, distribution, version, error) that `rcrm-harness list` shows; the others keep working, and a run that asks
for something the broken plugin would have provided exits 2 with its error.

Which plugins load:
- every entry point of the group, unless `RCRM_HARNESS_PLUGINS` is set: then only the comma-separated entry-point
  names listed there (tests pin the set this way, so a developer's installed plugins cannot change results);
- plus modules named with `--plugin some.module` (unpackaged, for quick experiments);
- minus those named `--plugin no:NAME`.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata as md
import importlib.util
import inspect
import os
import re
import sys
import traceback
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import pluggy

from harness.interfaces import hookspecs
from harness.interfaces.backbone import Backbone
from harness.interfaces.command import CORE_COMMANDS, Command
from harness.errors import UsageError, unknown_choice
from harness.interfaces.guard import Guard
from harness.interfaces.params import parse_params, validate_defaults
from harness.interfaces.reach import check_inputs
from harness.interfaces.suite import Suite
from harness.interfaces.stressor import CHANNEL_BASES, SEVERITIES, Stressor

PLUGINS_ENV = "RCRM_HARNESS_PLUGINS"
KINDS = ("suite", "backbone", "stressor", "guard", "command")
HOOK_FOR_KIND = {
    "suite": "register_suites",
    "backbone": "register_backbones",
    "stressor": "register_stressors",
    "guard": "register_guards",
    "command": "register_commands",
}
BASE_FOR_KIND: dict[str, type] = {"suite": Suite, "backbone": Backbone, "stressor": Stressor, "guard": Guard,
                                  "command": Command}
NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_\-]*$")


@dataclass(frozen=True)
class Origin:
    """Where an extension came from: an installed distribution's entry point, or a `--plugin` module."""

    plugin: str
    module: str
    distribution: str | None = None
    version: str | None = None

    def __str__(self) -> str:
        if self.distribution:
            return f"{self.distribution} {self.version or '?'}"
        return f"module {self.module}"

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Entry:
    kind: str
    name: str
    cls: type
    origin: Origin


@dataclass
class PluginStatus:
    name: str
    module: str
    distribution: str | None
    version: str | None
    error: str | None = None
    provides: list[str] = field(default_factory=list)
    # "kind name" of classes this plugin offered but the registry refused (so naming one reports this plugin).
    rejected: list[str] = field(default_factory=list)

    def line(self) -> str:
        where = f"{self.distribution} {self.version}" if self.distribution else f"module {self.module}"
        if self.error:
            return f"plugin '{self.name}' ({where}) failed: {self.error}"
        return f"plugin '{self.name}' ({where}): {', '.join(self.provides) or 'nothing registered'}"


class Registry:
    """All registered extensions by kind and name, and the load status of every plugin."""

    def __init__(self) -> None:
        self.entries: dict[str, dict[str, Entry]] = {k: {} for k in KINDS}
        self.aliases: dict[str, str] = {}
        self.plugins: list[PluginStatus] = []

    # -- lookup ---------------------------------------------------------------------------------------------------
    def names(self, kind: str) -> list[str]:
        return sorted(self.entries[kind])

    def get(self, kind: str, name: str) -> Entry:
        key = self.aliases.get(name, name) if kind == "suite" else name
        entry = self.entries[kind].get(key)
        if entry is not None:
            return entry
        broken = [p for p in self.plugins if p.error]
        wanted = f"{kind} {name}"
        named = [p for p in broken if p.name == name or wanted in p.provides or wanted in p.rejected]
        if named:
            raise UsageError(named[0].line())
        choices = list(self.entries[kind]) + ([a for a in self.aliases] if kind == "suite" else [])
        err = unknown_choice(kind, name, choices)
        if broken:
            err = UsageError(f"{err} (note: {'; '.join(p.line() for p in broken)})")
        raise err

    def default(self, kind: str) -> str | None:
        """The registered extension of `kind` that declares itself the default (`Guard.default`), if any."""
        return next((n for n, e in sorted(self.entries[kind].items()) if getattr(e.cls, "default", False) is True),
                    None)

    def broken(self) -> list[PluginStatus]:
        return [p for p in self.plugins if p.error]

    # -- registration ---------------------------------------------------------------------------------------------
    def add(self, kind: str, cls: Any, origin: Origin) -> Entry:
        check_extension(kind, cls)
        name = cls.name
        existing = self.entries[kind].get(name) or (
            self.entries[kind].get(self.aliases[name]) if kind == "suite" and name in self.aliases else None
        )
        if existing is not None:
            raise TypeError(f"{kind} '{name}' is already registered by {existing.origin}; {origin} registers it again")
        claimed = self.default(kind) if getattr(cls, "default", False) is True else None
        if claimed is not None:
            raise TypeError(f"{kind} '{name}' of {origin} declares itself the default, as {kind} '{claimed}' of "
                            f"{self.entries[kind][claimed].origin} already does; only one may")
        entry = Entry(kind=kind, name=name, cls=cls, origin=origin)
        if kind == "suite":
            for alias in getattr(cls, "aliases", ()):
                if alias in self.aliases or alias in self.entries["suite"]:
                    other = self.entries["suite"].get(self.aliases.get(alias, alias))
                    raise TypeError(f"suite alias '{alias}' of '{name}' clashes with {other.name if other else alias}")
            for alias in getattr(cls, "aliases", ()):
                self.aliases[alias] = name
        self.entries[kind][name] = entry
        return entry


def check_extension(kind: str, cls: Any) -> None:
    """Raise TypeError naming what is wrong with a class offered as a `kind` extension."""
    base = BASE_FOR_KIND[kind]
    if not inspect.isclass(cls) or not issubclass(cls, base):
        raise TypeError(f"{cls!r} is not a subclass of {base.__module__}.{base.__name__}")
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise TypeError(f"{cls.__name__}.name must be lower-case letters, digits, '-' or '_' (got {name!r})")
    version = getattr(cls, "version", None)
    if not isinstance(version, str) or not version:
        raise TypeError(f"{kind} '{name}' needs a version string")
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(getattr(cls, "__abstractmethods__", ())))
        raise TypeError(f"{kind} '{name}' does not implement {missing}")
    params_cls = getattr(cls, "Params", None)
    if params_cls is not None:
        validate_defaults(params_cls, name)
    if kind == "stressor":
        channel = getattr(cls, "channel", None)
        if channel not in CHANNEL_BASES or not issubclass(cls, CHANNEL_BASES[channel]):
            raise TypeError(f"stressor '{name}' must subclass one channel base of harness.interfaces.stressor")
        table = getattr(cls, "severities", {})
        if sorted(table) != list(SEVERITIES):
            raise TypeError(f"stressor '{name}' severities must map each level 0..5 (got {sorted(table)})")
        for level, values in table.items():
            try:
                parse_params(cls.Params, values, owner=f"{name}@severity{level}")
            except UsageError as exc:
                raise TypeError(f"severity table: {exc}") from None
        if getattr(cls, "default_severity", None) not in SEVERITIES:
            raise TypeError(f"stressor '{name}' default_severity must be in 0..5")
        check_inputs(getattr(cls, "touches", None), f"stressor '{name}' touches")
    if kind == "command" and name in CORE_COMMANDS:
        raise TypeError(f"command '{name}' is a core command of rcrm-harness; a plugin's command needs a name of its own")
    if kind == "suite":
        steps = getattr(cls, "max_steps", None)
        if not isinstance(steps, int) or steps < 1:
            raise TypeError(f"suite '{name}' needs a positive integer max_steps")
        for alias in getattr(cls, "aliases", ()):
            if not isinstance(alias, str) or not NAME_RE.match(alias):
                raise TypeError(f"suite '{name}' alias {alias!r} is not a valid name")


# A plugin file already executed, by (path, mtime, size): a plugin's own command builds its parser from one registry
# and then its own registry, and a module with side effects at import must not run twice. A changed file runs again.
_LOADED_FILES: dict[tuple[str, int, int], Any] = {}


def load_local_module(spec: str) -> Any:
    """Import a `--plugin` module: a dotted name importable from here (the working directory counts, as it does
    for `python -m`), or the path of a `.py` file (executed once per version of the file)."""
    if spec.endswith(".py") or os.sep in spec:
        path = os.path.abspath(spec)
        if not os.path.isfile(path):
            raise ImportError(f"no plugin file {path}")
        stat = os.stat(path)
        key = (path, stat.st_mtime_ns, stat.st_size)
        if key in _LOADED_FILES:
            return _LOADED_FILES[key]
        name = "rcrm_local_" + re.sub(r"\W", "_", os.path.splitext(os.path.basename(path))[0])
        module_spec = importlib.util.spec_from_file_location(name, path)
        assert module_spec is not None and module_spec.loader is not None
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[name] = module
        module_spec.loader.exec_module(module)
        _LOADED_FILES[key] = module
        return module
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)
    return importlib.import_module(spec)


def _distribution_of(ep: md.EntryPoint) -> tuple[str | None, str | None]:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return None, None
    return dist.metadata["Name"], dist.version


def _selected(names: str | None) -> set[str] | None:
    if names is None:
        return None
    return {n.strip() for n in names.split(",") if n.strip()}


def build_registry(
    plugin_args: Sequence[str] = (), environ: dict[str, str] | None = None
) -> Registry:
    """Discover entry points and `--plugin` modules, register every extension, isolate failures per plugin."""
    environ = dict(os.environ) if environ is None else environ
    allow = _selected(environ.get(PLUGINS_ENV))
    blocked = {a[3:] for a in plugin_args if a.startswith("no:")}
    extra_modules = [a for a in plugin_args if not a.startswith("no:")]

    candidates: list[tuple[str, str, str | None, str | None, Any]] = []  # name, module, dist, version, loader
    seen: set[str] = set()
    for ep in sorted(md.entry_points(group=hookspecs.ENTRY_POINT_GROUP), key=lambda e: e.name):
        if ep.name in seen:
            continue
        seen.add(ep.name)
        if (allow is not None and ep.name not in allow) or ep.name in blocked:
            continue
        dist, version = _distribution_of(ep)
        candidates.append((ep.name, ep.value, dist, version, ep.load))
    for missing in sorted((allow or set()) - seen - blocked):
        # A name in RCRM_HARNESS_PLUGINS that no installed distribution provides: say so instead of loading nothing.
        candidates.append((missing, missing, None, None, lambda m=missing: _no_entry_point(m)))
    for module in extra_modules:
        if module in blocked:
            continue
        candidates.append((module, module, None, None, lambda m=module: load_local_module(m)))

    registry = Registry()
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    for name, module, dist, version, load in candidates:
        status = PluginStatus(name=name, module=module, distribution=dist, version=version)
        registry.plugins.append(status)
        try:
            obj = load()
            pm.register(obj, name=name)
        except Exception as exc:  # noqa: BLE001 - any import failure is this plugin's, not ours
            status.error = _one_line(exc)
            continue
        origin = Origin(plugin=name, module=module, distribution=dist, version=version)
        status.error = _register_from(pm, registry, name, obj, origin, status)
    return registry


def _no_entry_point(name: str) -> Any:
    raise ImportError(
        f"{PLUGINS_ENV} names '{name}', but no installed distribution has an entry point '{name}' in group "
        f"{hookspecs.ENTRY_POINT_GROUP}"
    )


def _register_from(
    pm: pluggy.PluginManager, registry: Registry, name: str, obj: Any, origin: Origin, status: PluginStatus
) -> str | None:
    unknown = [
        attr
        for attr in dir(obj)
        if attr.startswith("register_") and attr not in HOOK_FOR_KIND.values() and callable(getattr(obj, attr))
    ]
    if unknown:
        pm.unregister(obj)
        return f"unknown hook {unknown[0]}() (valid hooks: {', '.join(sorted(HOOK_FOR_KIND.values()))})"
    errors: list[str] = []
    for kind, hook_name in HOOK_FOR_KIND.items():
        hook = getattr(pm.hook, hook_name)
        for impl in hook.get_hookimpls():
            if impl.plugin_name != name:
                continue

            def register(cls: Any, _kind: str = kind) -> None:
                try:
                    registry.add(_kind, cls, origin)
                    status.provides.append(f"{_kind} {cls.name}")
                except TypeError as exc:
                    errors.append(str(exc))
                    if isinstance(getattr(cls, "name", None), str):
                        status.rejected.append(f"{_kind} {cls.name}")

            try:
                impl.function(**{arg: register for arg in impl.argnames if arg == "register"})
            except Exception as exc:  # noqa: BLE001
                errors.append(f"{hook_name} raised {_one_line(exc)}")
    return "; ".join(errors) if errors else None


def _one_line(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".strip().replace("\n", " ")
    if not isinstance(exc, (ImportError, SyntaxError)):
        frames = traceback.extract_tb(exc.__traceback__)
        if frames:
            last = frames[-1]
            text += f" (at {os.path.basename(last.filename)}:{last.lineno})"
    return text[:500]


def resolve_names(kind: str, names: Iterable[str], registry: Registry) -> list[Entry]:
    return [registry.get(kind, n) for n in names]
