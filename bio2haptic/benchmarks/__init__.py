"""Data for benchmarks of the engine, built on its public functions only (outside the engine packages).

:mod:`bio2haptic.benchmarks.blind` makes the blind diagnosis benchmark's recordings; the
scripts that run and print benchmarks are in the repository's ``benchmarks/`` folder.
"""
