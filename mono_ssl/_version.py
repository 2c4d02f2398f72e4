"""The package version: one place, read by the package face, the CLI and the checkpoint writer."""

__version__ = "0.1.0"
