"""Range front-ends: turn a short audio segment into a range with an honest sigma.

Build them by name with :func:`mono_ssl.build_frontend`; this package never imports gtsam.
"""

from .base import RangeFrontend, SegmentContext

#: Marks this as mono-ssl's package (see :func:`mono_ssl.registry.check_builtin_package`).
MONO_SSL_PACKAGE = True

__all__ = ["RangeFrontend", "SegmentContext"]
