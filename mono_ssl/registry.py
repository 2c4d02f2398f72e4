"""The one registry that maps a config's ``type:`` to a component class.

Components come from the entry-point groups ``mono_ssl.backends`` and ``mono_ssl.frontends``: the
built-in ones (``backends.ekf``, ``frontends.neural``, ...) are declared there in ``pyproject.toml``
exactly as a third-party plug-in declares its own, so this module knows no component by name and naming
one imports only its module (``backends`` never pulls in torch, ``frontends`` never pulls in gtsam).
:func:`register` adds a class at run time (tests, notebooks) and wins over an entry point of the same name.

The built-ins live in the top-level packages ``backends`` and ``frontends``. Another installed package of
the same name would shadow them; :func:`lookup` detects that (each of ours carries the marker
``MONO_SSL_PACKAGE``) and says which file took the name.
"""

from __future__ import annotations

import importlib
import inspect
import sys
from collections.abc import Callable, Mapping
from importlib import metadata
from typing import Any, TypeVar

from .config import Param, parse_params, where
from .errors import ConfigError

T = TypeVar("T")

KINDS = ("backend", "frontend")
#: The top-level packages that hold the built-in components; each defines ``MONO_SSL_PACKAGE = True``.
BUILTIN_PACKAGES = ("backends", "frontends")

_registered: dict[str, dict[str, Any]] = {kind: {} for kind in KINDS}
_entry_points: dict[str, dict[str, metadata.EntryPoint]] = {}


def register(kind: str, name: str) -> Callable[[T], T]:
    """Class decorator: make ``cls`` buildable as ``{"type": name}`` for ``kind``."""
    if kind not in KINDS:
        raise ValueError(f"unknown component kind {kind!r}; kinds: {', '.join(KINDS)}")

    def decorate(cls: T) -> T:
        _registered[kind][name] = cls
        return cls

    return decorate


def unregister(kind: str, name: str) -> None:
    """Forget a class added with :func:`register` (entry points stay)."""
    _registered[kind].pop(name, None)


def _group(kind: str) -> dict[str, metadata.EntryPoint]:
    if kind not in _entry_points:
        _entry_points[kind] = {ep.name: ep for ep in metadata.entry_points(group=f"mono_ssl.{kind}s")}
    return _entry_points[kind]


def names(kind: str) -> list[str]:
    """Every registered name of ``kind``, sorted."""
    return sorted(set(_group(kind)) | set(_registered[kind]))


def check_builtin_package(top: str) -> None:
    """ConfigError if the import name ``top`` (one of :data:`BUILTIN_PACKAGES`) is not mono-ssl's package."""
    try:
        module = sys.modules.get(top) or importlib.import_module(top)
    except ImportError as exc:
        raise ConfigError(f"mono-ssl's package {top!r} cannot be imported ({exc}); reinstall mono-ssl "
                          f"(pip install -e .)") from None
    if not getattr(module, "MONO_SSL_PACKAGE", False):
        raise ConfigError(f"the import name {top!r} belongs to another package ({getattr(module, '__file__', '?')}), "
                          f"which hides mono-ssl's {top}; uninstall or rename that package, or put mono-ssl "
                          f"ahead of it on sys.path")


def _load(kind: str, name: str, ep: metadata.EntryPoint) -> Any:
    top = ep.value.split(":")[0].split(".")[0]
    if top in BUILTIN_PACKAGES:
        check_builtin_package(top)
    try:
        return ep.load()
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"the {kind} type {name!r} ({ep.value}) cannot be loaded: {exc}") from None


def lookup(kind: str, name: str) -> Any:
    """The class registered as ``name``; ConfigError listing the choices if there is none."""
    target = _registered[kind].get(name)
    if target is None and name in _group(kind):
        target = _load(kind, name, _group(kind)[name])
        _registered[kind][name] = target
    if target is None:
        choices = names(kind)
        if not choices:
            raise ConfigError(f"no {kind} types are registered: mono-ssl's entry points are missing; install it "
                              f"(pip install -e .)")
        raise ConfigError(f"unknown {kind} type {name!r}; choices: {', '.join(choices)}")
    return target


def build(kind: str, config: Mapping[str, Any]) -> Any:
    """Build a ``kind`` component from a mapping with ``type:`` and the component's own keys."""
    if not isinstance(config, Mapping):
        raise ConfigError(f"{where(config)}: a {kind} config must be a mapping with a 'type' key, "
                          f"got {type(config).__name__}")
    if "type" not in config:
        raise ConfigError(f"{where(config)}: missing required key 'type' for the {kind}; "
                          f"choices: {', '.join(names(kind))}")
    name = config["type"]
    if not isinstance(name, str):
        raise ConfigError(f"{where(config, 'type')}: key 'type' of the {kind} must be a string; "
                          f"choices: {', '.join(names(kind))}")
    try:
        cls = lookup(kind, name)
    except ConfigError as exc:
        raise ConfigError(f"{where(config, 'type')}: {exc}") from None
    return cls.from_config(config)


class Configurable:
    """Mixin: a component whose constructor takes exactly its declared ``params`` as keywords.

    The ``params`` table is the one source of a parameter's default. A class that defines both ``params``
    and ``__init__`` writes each declared parameter in ``__init__`` as keyword-only *without* a default
    (``def __init__(self, *, noise_std: float, ...)``); the defaults are filled in from the table when the
    class is created, so ``Component()`` and ``build(..., {"type": ...})`` agree. A default written in
    ``__init__`` for a declared parameter must equal the table's (else ``TypeError`` at class creation);
    a declared parameter missing from ``__init__`` is a ``TypeError`` too. Classes whose ``__init__``
    takes ``**config`` are left as they are.
    """

    #: Parameter declarations: name -> Param(default, kind, doc, ...).
    params: dict[str, Param] = {}
    #: The registered name, set by subclasses (used in error messages).
    type_name: str = ""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        init, params = cls.__dict__.get("__init__"), cls.__dict__.get("params")
        if init is None or params is None:
            return
        signature = inspect.signature(init)
        if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in signature.parameters.values()):
            return
        defaults = dict(init.__kwdefaults__ or {})
        for name, declared in params.items():
            parameter = signature.parameters.get(name)
            if parameter is None:
                raise TypeError(f"{cls.__name__}.__init__ lacks the declared parameter {name!r}")
            written = parameter.default
            if written is not inspect.Parameter.empty and (declared.required or written != declared.default):
                table = "it is required" if declared.required else repr(declared.default)
                raise TypeError(f"{cls.__name__}.__init__ gives {name!r} the default {written!r}, but "
                                f"{cls.__name__}.params says {table}")
            if parameter.kind is inspect.Parameter.KEYWORD_ONLY and not declared.required:
                defaults[name] = declared.default
        init.__kwdefaults__ = defaults

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> Any:
        owner = f"type {cls.type_name!r}" if cls.type_name else cls.__name__
        return cls(**parse_params(cls.params, config, owner=owner))

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        return {name: p.default for name, p in cls.params.items() if not p.required}


def build_backend(config: Mapping[str, Any]) -> Any:
    """Build a backend from ``{"type": "ekf" | "ukf" | "isam2" | "batch" | <registered>, ...}``."""
    return build("backend", config)


def build_frontend(config: Mapping[str, Any]) -> Any:
    """Build a front-end from ``{"type": "neural" | "seldnet" | "oracle" | <registered>, ...}``."""
    return build("frontend", config)
