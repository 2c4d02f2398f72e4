"""Configuration: YAML loading with source positions, and declared component parameters.

A component (backend, front-end, ...) declares its parameters once as a mapping of name to
:class:`Param`; :func:`parse_params` checks a config mapping against that declaration and raises
:class:`~mono_ssl.errors.ConfigError` naming the key, where it is in the file, and the allowed
choices.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()


class ConfigMap(dict):
    """A dict read from YAML that remembers where each key is (``file:line``)."""

    def __init__(self, *args: Any, source: str = "<config>", lines: Mapping[str, int] | None = None,
                 line: int | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.source = source
        self.lines = dict(lines or {})
        self.line = line

    def where(self, key: str | None = None) -> str:
        """``file:line`` of ``key`` (or of this mapping itself)."""
        line = self.lines.get(key) if key is not None else self.line
        if line is None:
            line = self.line
        return f"{self.source}:{line}" if line is not None else self.source


def where(config: Mapping[str, Any], key: str | None = None) -> str:
    """Where ``key`` of ``config`` came from, for error messages; ``<config>`` for plain dicts."""
    if isinstance(config, ConfigMap):
        return config.where(key)
    return "<config>"


def owner_suffix(config: Mapping[str, Any], owner: str, word: str) -> str:
    """``" <word> <owner>"`` for an error message, or ``""`` when :func:`where` already names ``owner`` (a
    config file's path), so that a message names its file once."""
    return "" if where(config).split(":")[0] == owner else f" {word} {owner}"


def _make_loader(source: str) -> type:
    class Loader(yaml.SafeLoader):
        pass

    def construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> ConfigMap:
        loader.flatten_mapping(node)
        out = ConfigMap(source=source, line=node.start_mark.line + 1)
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node, deep=True)
            if key in out:
                raise ConfigError(f"{source}:{key_node.start_mark.line + 1}: duplicate key {key!r}")
            out[key] = loader.construct_object(value_node, deep=True)
            out.lines[key] = key_node.start_mark.line + 1
        return out

    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, construct_mapping)
    return Loader


def load_config(path: str | Path) -> ConfigMap:
    """Read a YAML config file into a :class:`ConfigMap` (nested mappings are ConfigMaps too)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from None
    return parse_config_text(text, source=str(path))


def parse_config_text(text: str, source: str = "<string>") -> ConfigMap:
    """Parse YAML text into a :class:`ConfigMap`; an empty document is an empty mapping."""
    try:
        data = yaml.load(text, Loader=_make_loader(source))  # noqa: S506 - SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        pos = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(f"{source}{pos}: invalid YAML: {problem}") from None
    if data is None:
        return ConfigMap(source=source, line=1)
    if not isinstance(data, ConfigMap):
        raise ConfigError(f"{source}:1: a config must be a mapping, got {type(data).__name__}")
    return data


@dataclass(frozen=True)
class Param:
    """A declared component parameter.

    ``kind`` is one of ``float``, ``int``, ``bool``, ``str``, ``vector`` (a list of ``length`` floats),
    ``matrix`` (``length`` x ``length`` floats), ``mapping`` or ``any``; ``choices`` restricts ``str``.
    ``check`` is an optional predicate with ``check_doc`` describing it (e.g. "> 0"). ``keywords`` are
    strings accepted as they are in place of a value of ``kind`` (e.g. ``"auto"`` for a vector), unchecked.
    """

    default: Any = REQUIRED
    kind: str = "float"
    doc: str = ""
    choices: Sequence[Any] | None = None
    length: int | None = None
    check: Callable[[Any], bool] | None = None
    check_doc: str = ""
    nullable: bool = False
    keywords: Sequence[str] = ()

    @property
    def required(self) -> bool:
        return self.default is REQUIRED


def positive(x: Any) -> bool:
    return x > 0


def non_negative(x: Any) -> bool:
    return x >= 0


def at_least_one(x: Any) -> bool:
    return x >= 1


def _type_name(value: Any) -> str:
    return type(value).__name__


def _coerce(name: str, param: Param, value: Any, loc: str, owner: str) -> Any:
    def fail(expected: str) -> ConfigError:
        alternatives = "".join(f" or {k!r}" for k in param.keywords)
        return ConfigError(f"{loc}: key {name!r} of {owner} must be {expected}{alternatives}, got {value!r} "
                           f"({_type_name(value)})")

    if value is None and param.nullable:
        return None
    if isinstance(value, str) and value in param.keywords:
        return value
    kind = param.kind
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise fail("a number")
        out: Any = float(value)
        if not math.isfinite(out):
            raise fail("a finite number")
    elif kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail("an integer")
        out = int(value)
    elif kind == "bool":
        if not isinstance(value, bool):
            raise fail("true or false")
        out = value
    elif kind == "str":
        if not isinstance(value, str):
            raise fail("a string")
        out = value
    elif kind == "vector":
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise fail(f"a list of {param.length} numbers")
        if param.length is not None and len(value) != param.length:
            raise fail(f"a list of {param.length} numbers")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
            raise fail("a list of finite numbers")
        out = tuple(float(v) for v in value)
    elif kind == "matrix":
        n = param.length
        ok = (isinstance(value, Sequence) and not isinstance(value, str) and (n is None or len(value) == n)
              and all(isinstance(r, Sequence) and not isinstance(r, str) and len(r) == len(value) for r in value)
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                      for r in value for v in r))
        if not ok:
            raise fail(f"a {n}x{n} list of lists of finite numbers")
        out = tuple(tuple(float(v) for v in r) for r in value)
    elif kind == "mapping":
        if not isinstance(value, Mapping):
            raise fail("a mapping")
        out = value
    elif kind == "any":
        out = value
    else:  # pragma: no cover - a programming error in a declaration
        raise TypeError(f"unknown Param kind {kind!r}")
    if param.choices is not None and out not in param.choices:
        choices = ", ".join(repr(c) for c in param.choices)
        raise ConfigError(f"{loc}: key {name!r} of {owner} must be one of {choices}; got {value!r}")
    if param.check is not None and not param.check(out):
        raise ConfigError(f"{loc}: key {name!r} of {owner} must be {param.check_doc or 'valid'}, got {value!r}")
    return out


def parse_params(declared: Mapping[str, Param], config: Mapping[str, Any], owner: str,
                 ignore: Sequence[str] = ("type",)) -> dict[str, Any]:
    """Check ``config`` against ``declared`` and return every parameter with defaults filled in.

    Raises :class:`ConfigError` for unknown keys (listing the allowed ones), missing required
    keys, and values of the wrong type or outside their choices.
    """
    if not isinstance(config, Mapping):
        raise ConfigError(f"{where(config)}: the config of {owner} must be a mapping, got {_type_name(config)}")
    allowed = sorted(declared)
    for key in config:
        if key in ignore:
            continue
        if key not in declared:
            raise ConfigError(f"{where(config, key)}: unknown key {key!r} for {owner}; "
                              f"allowed keys: {', '.join(allowed) or '(none)'}")
    out: dict[str, Any] = {}
    for name, param in declared.items():
        if name in config:
            out[name] = _coerce(name, param, config[name], where(config, name), owner)
        elif param.required:
            raise ConfigError(f"{where(config)}: missing required key {name!r} for {owner}"
                              + (f" ({param.doc})" if param.doc else ""))
        else:
            out[name] = param.default
    return out


def section(config: Mapping[str, Any], key: str, owner: str, required: bool = True) -> Mapping[str, Any] | None:
    """Return the sub-mapping ``config[key]``, with a ConfigError if it is missing or not a mapping."""
    if key not in config:
        if required:
            raise ConfigError(f"{where(config)}: missing required section {key!r}{owner_suffix(config, owner, 'in')}")
        return None
    value = config[key]
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where(config, key)}: section {key!r}{owner_suffix(config, owner, 'of')} must be a "
                          f"mapping, got {_type_name(value)}")
    return value


def plain(value: Any) -> Any:
    """``value`` in plain Python types, recursively: mappings (ConfigMaps included) as dicts with string keys,
    tuples and lists as lists, numpy scalars and arrays as numbers and lists, paths as strings; anything
    else as it is (torch tensors pass through). For JSON files and for checkpoints that load with
    ``torch.load(weights_only=True)``."""
    import numpy as np

    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return value
