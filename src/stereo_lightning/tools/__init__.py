"""Command-line tools: ``build-patches``, ``evaluate``, ``quickstart``, ``score`` and ``sgbm``."""
