"""Range-only estimators: each module one algorithm, all behind :class:`backends.base.Backend`.

Build them by name with :func:`mono_ssl.build_backend`; this package never imports torch.
"""

from .base import Backend

__all__ = ["Backend"]
