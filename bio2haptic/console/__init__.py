"""The demo console: the case library and the live rig in a browser page (``bio2haptic console``).

A Bokeh server application over the same library functions as the CLI: ``cases`` for the
library, ``pipeline`` for references and renderings, ``interactive.play`` for the virtual
operator, ``rig.client.stream`` for the rig and ``diagnose`` for recordings.
See docs/console.md.
"""
