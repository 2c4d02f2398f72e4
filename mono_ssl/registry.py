"""The one registry that maps a config's ``type:`` to a component class.

Built-in components are listed here by import path so that naming one imports only its module
(``backends`` never pulls in torch, ``frontends`` never pulls in gtsam). Other packages add
components with :func:`register` (or the ``mono_ssl.backends`` / ``mono_ssl.frontends`` entry-point
groups) without editing this file.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from importlib import metadata
from typing import Any, TypeVar

from .config import Param, parse_params, where
from .errors import ConfigError

T = TypeVar("T")

KINDS = ("backend", "frontend")

_BUILTIN: dict[str, dict[str, str]] = {
    "backend": {
        "ekf": "backends.ekf:ExtendedKalmanBackend",
        "ukf": "backends.ukf:UnscentedKalmanBackend",
        "isam2": "backends.isam2:ISAM2Backend",
        "batch": "backends.batch:BatchBackend",
    },
    "frontend": {
        "oracle": "frontends.oracle:OracleFrontend",
        "neural": "frontends.neural:NeuralFrontend",
        "seldnet": "frontends.neural:SeldNetFrontend",
        "toa": "frontends.toa:ToaFrontend",
    },
}
_REGISTERED: dict[str, dict[str, Any]] = {kind: {} for kind in KINDS}
_ENTRY_POINTS_LOADED: set[str] = set()


def register(kind: str, name: str) -> Callable[[T], T]:
    """Class decorator: make ``cls`` buildable as ``{"type": name}`` for ``kind``."""
    if kind not in KINDS:
        raise ValueError(f"unknown component kind {kind!r}; kinds: {', '.join(KINDS)}")

    def decorate(cls: T) -> T:
        _REGISTERED[kind][name] = cls
        return cls

    return decorate


def _load_entry_points(kind: str) -> None:
    if kind in _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED.add(kind)
    for ep in metadata.entry_points(group=f"mono_ssl.{kind}s"):
        _REGISTERED[kind].setdefault(ep.name, ep)


def names(kind: str) -> list[str]:
    """Every registered name of ``kind``, sorted."""
    _load_entry_points(kind)
    return sorted(set(_BUILTIN[kind]) | set(_REGISTERED[kind]))


def lookup(kind: str, name: str) -> Any:
    """The class registered as ``name``; ConfigError listing the choices if there is none."""
    _load_entry_points(kind)
    target = _REGISTERED[kind].get(name)
    if target is None and name in _BUILTIN[kind]:
        module_name, attr = _BUILTIN[kind][name].split(":")
        target = getattr(importlib.import_module(module_name), attr)
        _REGISTERED[kind][name] = target
    if isinstance(target, metadata.EntryPoint):
        target = target.load()
        _REGISTERED[kind][name] = target
    if target is None:
        raise ConfigError(f"unknown {kind} type {name!r}; choices: {', '.join(names(kind))}")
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
    """Mixin: a component whose constructor takes exactly its declared ``params`` as keywords."""

    #: Parameter declarations: name -> Param(default, kind, doc, ...).
    params: dict[str, Param] = {}
    #: The registered name, set by subclasses (used in error messages).
    type_name: str = ""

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
