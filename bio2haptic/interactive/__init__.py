"""Interactive rendering: the knob's angle drives a needle (world.py) or a syringe's plunger (syringe.py),
the step that renders the tissue's answer as brake torque (step.py), the virtual operator
(operator.py), the session runner `play_case` (play.py), its checks (checks.py) and the step as C99
(export_c.py).
"""
