"""Readers for public range-only data sets (used by path; the data never live in this repository)."""

from .plaza import PlazaData, load_plaza

__all__ = ["PlazaData", "load_plaza"]
