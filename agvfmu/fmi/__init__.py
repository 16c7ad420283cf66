"""The FMI layer: the FMU interfaces (declared once), the pythonfmu slave base, the FMU build
and its C status guard, the documentation, one fmpy-backed FMU instance, and the native C
FMUs generated from the core.

Importing this package imports nothing else: the FMUs carry ``interface`` and ``slave``.
"""
