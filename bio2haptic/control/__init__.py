"""The knob's controllers: the seed paper's HHC (hhc.py), the PID and FF-PI baselines (baselines.py),
the identified look-up tables (tables.py), the guard that keeps a command finite (safety.py), the registry of
controllers (registry.py) and the HHC step as C99 (export_c.py).
"""
