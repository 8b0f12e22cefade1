"""Workflows: what joins training (``pinowave.training``) to tracking (``pinowave.tracking``).

- :mod:`pinowave.workflows.fit`: ``pinowave fit|validate|test|predict`` (``PinowaveCLI``,
  LightningCLI with the MLflow run), ``FitResult``;
- :mod:`pinowave.workflows.runner`: ``fit_from_config``, the same from Python;
- :mod:`pinowave.workflows.reconstruct`: ``pinowave reconstruct`` and
  ``load_model_and_data``, which ``forecast`` and ``stream`` reuse.

This package sits above both, so that neither imports the other. Import the module you
need (Lightning and MLflow are slow to import, and ``reconstruct`` needs neither at once).
"""
