"""Method registry: one decorator, one name -> builder (the shape of every registry, ``omnibench.registry``).

    @register_method("sgbm", help="OpenCV StereoSGBM on rectified adjacent pairs")
    def build_sgbm(**options) -> Method: ...

Builders receive the CLI's method options as keyword arguments (``checkpoint``, ``weights``,
``repo``, ``device``, ``pred_dir``, ``threads`` and the ``--option KEY=VALUE`` settings the entry
declares) and ignore those they do not use. Fusion, splatting and alignment are protocol settings
(:class:`~omnibench.eval.protocol.EvalConfig`), never method options: the harness fuses. Adapter
modules are imported lazily by :func:`available_methods` / :func:`build_method`, so importing the
registry costs nothing and a missing optional dependency only matters when its method is asked for.
Installed packages add methods through the ``omnibench.methods`` entry-point group
(``NAME = "pkg.module:builder"``, ``builder(**options) -> Method``).

Metadata on each entry (keyword arguments of :func:`register_method`):

* ``label``: display name in tables (default: the registered name);
* ``protocol_size``: ``(frames, height, width)`` the latency protocol times it at (docs/design.md §7);
  a width of 2 x height marks an ERP method (a given ``--height`` keeps W = 2H);
* ``input_norm``: the :class:`~omnibench.methods.normalization.Normalization` its network expects,
  or None for methods that take uint8 images (SGBM);
* ``timing_model``: None (latency times ``build_method(...).predict`` as a whole), or a hook
  ``timing_model(options, *, frames, height, width, seed, device) -> TimingModel`` that builds the
  method's network for model-only timing (:class:`~omnibench.methods.base.TimingModel`);
* ``exportable``: True when ``timing_model`` returns the FastViDAR network contract (``call`` None):
  latency may then export it (``--backend onnxruntime|tensorrt``) and time it end to end;
* ``fuses_itself``: False (the method returns per-view depth and confidence and the harness fuses
  them under ``EvalConfig.fusion``/``splat``), or True: its ``predict`` returns only ``fused_depth``
  in view 0's frame, made by its own fusion (VGGT, OmniStereo), and ``--fusion``/``--splat`` do not
  apply to it;
* ``options``: the ``--option KEY=VALUE`` settings it accepts, ``{"key": OptionType(...)}``
  (:class:`~omnibench.methods.options.OptionType`): values are type-checked and an unknown key is
  an error listing these; None (the default) passes every ``--option`` through unchecked.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

from omnibench.methods.options import check_options
from omnibench.registry import Entry, Registry

#: Modules that register the built-in methods when imported.
ADAPTER_MODULES = (
    "omnibench.methods.fastvidar",
    "omnibench.methods.predictions",
    "omnibench.methods.sgbm",
    "omnibench.methods.vggt",
    "omnibench.methods.lightstereo",
    "omnibench.methods.omnistereo",
)

#: The size a method is timed at when it says nothing: FastViDAR's 4 x 320 x 640 ERP.
DEFAULT_PROTOCOL_SIZE = (4, 320, 640)

METHODS: Registry = Registry(
    "method", "omnibench.methods", ADAPTER_MODULES,
    defaults={"label": "", "protocol_size": DEFAULT_PROTOCOL_SIZE, "input_norm": None, "timing_model": None,
              "exportable": False, "fuses_itself": False, "options": None})


def register_method(name: str, help: str = "", **metadata) -> Callable:
    """Decorator registering ``builder(**options) -> Method`` under ``name`` (metadata: module docstring)."""
    metadata.setdefault("label", name)
    return METHODS.register(name, help=help, **metadata)


def available_methods() -> dict[str, Entry]:
    """All registered methods by name (built-ins and entry points)."""
    return METHODS.entries()


def method_entry(name: str) -> Entry:
    """The entry of ``name``; unknown names raise OmnibenchError listing the known ones."""
    return METHODS.get(name)


def fuses_itself(name: str) -> bool:
    """Whether the method registered as ``name`` declares ``fuses_itself`` (False for a name that is
    not registered: a method built outside the registry returns per-view depth)."""
    entry = METHODS.entries().get(name)
    return bool(entry is not None and entry.fuses_itself)


def check_method_options(name: str, options: Mapping[str, Any], all_methods: Sequence[str] = ()) -> dict[str, Any]:
    """``options`` checked against the ``options`` the entry of ``name`` declares
    (:func:`omnibench.methods.options.check_options`); a key declared by another method of the run
    (``all_methods``) is left out for this one. Unknown names raise OmnibenchError listing the known."""
    others = [METHODS.get(m).options for m in all_methods if m != name]
    return check_options(name, METHODS.get(name).options, options, others)


def build_method(name: str, **options):
    """Build the method registered as ``name`` (a :class:`~omnibench.methods.base.Method`) from
    ``options`` checked by :func:`check_method_options`; unknown names give a clear error listing the known."""
    return METHODS.get(name).builder(**check_method_options(name, options))
