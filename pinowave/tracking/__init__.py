"""MLflow tracking of training runs: settings, the run and its logger, artifacts, the model."""

from pinowave.tracking.settings import DEFAULT_TRACKING_URI, MlflowSettings, resolve_tracking_uri, ui_command

__all__ = ["DEFAULT_TRACKING_URI", "MlflowSettings", "resolve_tracking_uri", "ui_command"]
