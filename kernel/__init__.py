"""The neutral floor under ``tissue_models`` and ``bio2haptic``: input checks, parameter files,
mechanism declarations, the math namespaces of step functions and their compile cache.

It imports neither package; both build on it (docs/architecture.md).
"""
