"""Command-line tools: one module per command (its arguments and the calls into the library).

``build-patches``, ``build-cost-patches``, ``confidence``, ``evaluate``, ``quickstart``, ``score`` and ``sgbm``; what
other code uses lives in the library (e.g. :mod:`stereo_lightning.baselines`, :mod:`stereo_lightning.tasks.comparison`).
"""
