"""Readers for public validation data sets (the data are never shipped with the package)."""
