"""One registry shape for every extension point: scene sources, renderers, methods, metrics.

A :class:`Registry` maps a name to an entry (a builder plus that kind's metadata). Entries come
from three places, all resolved the first time the registry is *used* (never at import):

1. ``@registry.register("name", help=..., **metadata)`` on a builder in a module that is imported;
2. the registry's built-in modules (imported lazily, so listing names costs only those imports and
   a missing optional dependency of one built-in matters only when that one is asked for);
3. Python entry points of the registry's group (``importlib.metadata.entry_points(group=...)``): an
   installed package adds ``NAME = "pkg.module:builder"`` under ``[project.entry-points."GROUP"]``.
   The loaded object is registered under the entry point's name; when importing it already
   registered it with metadata (the decorator), that metadata is kept.

Asking for an unknown name raises :class:`~omnibench.errors.OmnibenchError` listing the known ones.
A plugin that fails to import never breaks the others: asking for its name reports why
(:meth:`Registry.problems` lists every such entry point), and a plugin cannot take a name already
registered (a built-in keeps it).
The groups and builder signatures are listed in docs/extending.md and docs/design.md §9.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import sys
import threading
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Generic, Iterable, Mapping, TypeVar

from omnibench.errors import OmnibenchError


@dataclass(frozen=True)
class Entry:
    """A registered extension: ``builder`` and its kind's metadata (``meta``, read-only)."""

    name: str
    builder: Callable[..., Any]
    help: str = ""
    meta: Mapping[str, Any] = field(default_factory=dict)
    origin: str = ""  # the module that registered it, or "entry point GROUP: VALUE"

    def __getattr__(self, key: str) -> Any:
        # metadata fields read as attributes (entry.protocol_size); unknown ones are an AttributeError
        meta = object.__getattribute__(self, "meta")
        if key in meta:
            return meta[key]
        raise AttributeError(f"{type(self).__name__} {object.__getattribute__(self, 'name')!r} has no {key!r}")


E = TypeVar("E", bound=Entry)


def _first_doc_line(obj: Any) -> str:
    return (getattr(obj, "__doc__", None) or "").strip().split("\n")[0]


class Registry(Generic[E]):
    """Name -> entry for one extension point.

    kind: what the entries are, for messages (``"method"``, ``"scene source"``).
    group: the entry-point group read at first use (``"omnibench.methods"``).
    builtins: modules whose import registers the built-in entries.
    defaults: the metadata every entry has, with its default value; ``register`` rejects other keys
        so a misspelt field fails at registration, not when it is read.
    sort: list entries by name (True) or in registration order (False: metric columns).
    """

    def __init__(self, kind: str, group: str, builtins: Iterable[str] = (),
                 defaults: Mapping[str, Any] | None = None, *, sort: bool = True):
        self.kind = kind
        self.group = group
        self.builtins = tuple(builtins)
        self.defaults = dict(defaults or {})
        self.sort = sort
        self._entries: dict[str, Entry] = {}
        self._decorated: dict[int, Entry] = {}  # id(builder) -> what its decorator registered
        self._builtins_done = False
        self._scanned_path: tuple[str, ...] | None = None  # sys.path the entry points were read for
        self._from_entry_points: set[str] = set()
        self._loading = False
        self._lock = threading.RLock()
        self._entry_point_errors: dict[str, str] = {}

    # -------------------------------------------------------------------------- registration

    def register(self, name: str, builder: Callable | None = None, *, help: str = "", **meta):
        """Register ``builder`` under ``name``; usable as ``@registry.register("name", ...)``."""
        unknown = set(meta) - set(self.defaults)
        if unknown:
            raise TypeError(f"{self.kind} {name!r}: unknown metadata {sorted(unknown)}; "
                            f"known: {sorted(self.defaults)}")
        if not name or not isinstance(name, str):
            raise TypeError(f"{self.kind} name must be a non-empty string, got {name!r}")

        def deco(fn: Callable) -> Callable:
            entry = Entry(name, fn, help or _first_doc_line(fn), {**self.defaults, **meta},
                          getattr(fn, "__module__", "") or "")
            with self._lock:
                prev = self._entries.get(name)
                if prev is not None and prev.builder is not fn:
                    raise OmnibenchError(f"{self.kind} {name!r} is registered twice "
                                         f"({prev.origin} and {entry.origin})")
                self._entries[name] = entry
                self._decorated[id(fn)] = entry
            return fn

        return deco(builder) if builder is not None else deco

    # -------------------------------------------------------------------------- discovery

    def _load(self) -> None:
        """Import the built-ins once; read the entry points again whenever ``sys.path`` changed."""
        with self._lock:
            if self._loading or (self._builtins_done and self._scanned_path == tuple(sys.path)):
                return
            self._loading = True
            try:
                if not self._builtins_done:
                    for mod in self.builtins:
                        try:
                            importlib.import_module(mod)
                        except ModuleNotFoundError as e:
                            if e.name and (mod == e.name or mod.startswith(e.name + ".")):
                                continue  # that built-in module is absent: the others still register
                            raise
                    self._builtins_done = True
                path = tuple(sys.path)
                if self._scanned_path is not None:
                    importlib.invalidate_caches()  # sys.path changed: see new or removed distributions
                self._load_entry_points()
                self._scanned_path = path
            finally:
                self._loading = False

    def _load_entry_points(self) -> None:
        for name in self._from_entry_points:
            self._entries.pop(name, None)
        self._from_entry_points = set()
        self._entry_point_errors.clear()
        seen: set[str] = set()
        for ep in importlib.metadata.entry_points(group=self.group):
            if ep.name in seen:
                continue  # the same distribution found twice on sys.path: the first one wins
            seen.add(ep.name)
            before = set(self._entries)
            try:
                obj = ep.load()
            except Exception as e:  # a broken plugin must not break the built-ins; asking for it reports why
                self._entry_point_errors[ep.name] = (f"entry point {self.group}: {ep.name} = {ep.value} "
                                                     f"failed to load ({type(e).__name__}: {e})")
                continue
            self._from_entry_points |= set(self._entries) - before  # registered by the plugin's import
            origin = f"entry point {self.group}: {ep.value}"
            prev = self._entries.get(ep.name)
            if prev is not None and prev.builder is not obj:
                # the one registered first (a built-in) keeps the name; the clash is reported, not fatal
                self._entry_point_errors[ep.name] = (f"entry point {self.group}: {ep.name} = {ep.value} is "
                                                     f"ignored: {ep.name!r} is already registered by {prev.origin}")
                continue
            decorated = self._decorated.get(id(obj))
            if decorated is not None and decorated.builder is obj:  # keep the decorator's metadata
                entry = replace(decorated, name=ep.name, origin=origin)
            elif callable(obj):
                entry = Entry(ep.name, obj, _first_doc_line(obj), dict(self.defaults), origin)
            else:
                self._entry_point_errors[ep.name] = (f"entry point {self.group}: {ep.name} = {ep.value} "
                                                     f"is not callable ({type(obj).__name__})")
                continue
            if prev is None or prev.origin != entry.origin:
                self._entries[ep.name] = entry
            if ep.name not in before:
                self._from_entry_points.add(ep.name)

    def problems(self) -> dict[str, str]:
        """Entry points that could not be registered (failed import, not callable, name taken), by name."""
        self._load()
        return dict(self._entry_point_errors)

    def refresh(self) -> None:
        """Read the entry points again now (e.g. after installing a plugin into a running process)."""
        with self._lock:
            self._scanned_path = None
        self._load()

    # -------------------------------------------------------------------------- use

    def entries(self) -> dict[str, Entry]:
        """Every entry by name (sorted, or in registration order when ``sort`` is False)."""
        self._load()
        return dict(sorted(self._entries.items())) if self.sort else dict(self._entries)

    def names(self) -> tuple[str, ...]:
        return tuple(self.entries())

    def __contains__(self, name: object) -> bool:
        return name in self.entries()

    def get(self, name: str) -> Entry:
        """The entry registered as ``name``; unknown names raise OmnibenchError listing the known."""
        entries = self.entries()
        if name in entries:
            return entries[name]
        if name in self._entry_point_errors:
            raise OmnibenchError(f"{self.kind} {name!r}: {self._entry_point_errors[name]}")
        raise OmnibenchError(f"unknown {self.kind} {name!r}; available: {', '.join(entries) or '(none)'}")

    def build(self, name: str, *args, **kwargs) -> Any:
        """``get(name).builder(*args, **kwargs)``."""
        return self.get(name).builder(*args, **kwargs)
