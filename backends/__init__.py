"""Range-only estimators: each module one algorithm, all behind :class:`backends.base.Backend`.

Build them by name with :func:`mono_ssl.build_backend`; this package never imports torch.
"""

from .base import Backend

#: Marks this as mono-ssl's package (see :func:`mono_ssl.registry.check_builtin_package`).
MONO_SSL_PACKAGE = True

__all__ = ["Backend"]
