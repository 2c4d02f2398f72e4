"""Range front-ends: turn a short audio segment into a range with an honest sigma.

Build them by name with :func:`mono_ssl.build_frontend`; this package never imports gtsam.
"""

from .base import RangeFrontend, SegmentContext

__all__ = ["RangeFrontend", "SegmentContext"]
