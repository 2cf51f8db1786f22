"""latstab.comparison: closed loop, metrics, tables, reports and the CLI.

Builds no solver itself: it drives ``realtime`` and ``reference``.
"""
