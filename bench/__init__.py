"""Benchmarks for uncal_localizer (run with `python -m bench`)."""
