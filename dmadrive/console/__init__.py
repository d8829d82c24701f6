"""The live monitoring console (``dmadrive console``): a textual app that watches a
running experiment's telemetry, a demo campaign, or a recorded run. It never commands.

- :mod:`.state` — what is shown, from the trial channels (sans-IO)
- :mod:`.sources` — recorded run, live telemetry, demo
- :mod:`.app` — the textual app
"""
