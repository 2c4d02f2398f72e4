"""Where shipped configs live (in a source checkout or an installed package), and output directories."""

from __future__ import annotations

import sys
from pathlib import Path

from .errors import ConfigError, UserError

_CANDIDATES = (
    Path(__file__).resolve().parent.parent / "configs",  # source checkout / editable install
    Path(sys.prefix) / "share" / "mono-ssl" / "configs",  # wheel install (data-files)
)


def configs_dir() -> Path:
    """The directory of shipped YAML configs."""
    for candidate in _CANDIDATES:
        if candidate.is_dir():
            return candidate
    raise ConfigError("cannot find the shipped configs directory; looked in "
                      + ", ".join(str(c) for c in _CANDIDATES))


def find_config(name_or_path: str | Path, subdir: str = "") -> Path:
    """A config path: an existing file as given, else ``configs/<subdir>/<name>.yaml`` shipped with mono-ssl."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    base = configs_dir() / subdir if subdir else configs_dir()
    for candidate in (base / path, base / f"{path}.yaml"):
        if candidate.is_file():
            return candidate
    shipped = sorted(p.stem for p in base.glob("*.yaml")) if base.is_dir() else []
    raise ConfigError(f"config {str(name_or_path)!r} not found (not a file, and not one of the shipped "
                      f"{subdir or 'top-level'} configs: {', '.join(shipped) or 'none'})")


def resolve_backend_config(name: str) -> dict | None:
    """The backend config that ``name`` stands for: a YAML path or a shipped ``configs/backends/<name>.yaml``,
    else ``{"type": name}`` for a registered backend type; ``None`` when it is neither (callers word the error).

    A path ending in ``.yaml``/``.yml`` that cannot be read raises its ConfigError.
    """
    from .config import load_config
    from .registry import names

    try:
        return load_config(find_config(name, "backends"))
    except ConfigError:
        if name.endswith((".yaml", ".yml")):
            raise
    return {"type": name} if name in names("backend") else None


def prepare_output_dir(out_dir: str | Path, flag: str = "--out") -> Path:
    """``out_dir`` as a directory that exists and can be written, created if need be; a
    :class:`~mono_ssl.errors.UserError` naming ``flag`` when it is a file or cannot be created or written.
    Called before any heavy work, so that a bad output path is reported at once."""
    import os

    path = Path(out_dir)
    if path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path}: is a file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{flag} {path}: cannot create the directory ({exc.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UserError(f"{flag} {path}: the directory is not writable")
    return path
