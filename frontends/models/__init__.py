"""Shipped model weights: ``filter_attention.pt`` (a mono-ssl checkpoint), loaded by the ``neural`` front-end."""
