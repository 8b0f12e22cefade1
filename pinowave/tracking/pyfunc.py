"""MLflow's loader of pinowave models: weights and a config, no pickle.

A pinowave model folder (``MLmodel`` with the ``python_function`` flavor,
``loader_module: pinowave.tracking.pyfunc``) keeps its data in ``data/pinowave/``:

- ``weights.pt``: the reconstructor's ``state_dict`` (tensors only, read with
  ``torch.load(weights_only=True)``, so loading never runs code from the file);
- ``config.json``: ``{"format": 1, "pinowave_version": ..., "model": <PINOModule
  hyperparameters>, "data": <the data layout it was trained on>}``.

The network is rebuilt from the config by the installed pinowave, so a model outlives a
class that is renamed or moved, as long as the constructor arguments keep their meaning.
``mlflow.pyfunc.load_model(uri).predict(measurements)`` calls :func:`_load_pyfunc`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pinowave.errors import PinowaveError, first_line

__all__ = ["MODEL_FORMAT", "CONFIG_FILE", "WEIGHTS_FILE", "PinowavePyfunc", "load_model_folder", "write_model_folder"]

MODEL_FORMAT = 1
"""Version of the weights + config layout; bumped if its meaning changes."""
WEIGHTS_FILE = "weights.pt"
CONFIG_FILE = "config.json"


class ModelFolderError(PinowaveError):
    """A model data folder that is not a readable pinowave model (one line naming the file)."""


def write_model_folder(folder: Path, reconstructor: torch.nn.Module, metadata: dict[str, Any]) -> None:
    """Write ``weights.pt`` and ``config.json`` of ``reconstructor`` into ``folder``.

    Args:
        folder: Created if missing.
        reconstructor: A :class:`pinowave.training.reconstructor.WaveReconstructor`.
        metadata: ``{"model": PINOModule hyperparameters, "data": data layout}``.
    """
    from pinowave import __version__

    folder.mkdir(parents=True, exist_ok=True)
    state = {name: tensor.detach().cpu().clone() for name, tensor in reconstructor.state_dict().items()}
    torch.save(state, folder / WEIGHTS_FILE)
    config = {"format": MODEL_FORMAT, "pinowave_version": __version__, **metadata}
    (folder / CONFIG_FILE).write_text(json.dumps(config, indent=1, sort_keys=True))


def load_model_folder(folder: str | Path) -> tuple[torch.nn.Module, dict[str, Any]]:
    """The reconstructor (eval mode, CPU) and its config from a folder of :func:`write_model_folder`.

    Raises:
        ModelFolderError: A missing or unreadable file, an unknown format, or weights that
            do not fit the network the config describes.
    """
    from pinowave.training.module import PINOModule

    folder = Path(folder)
    try:
        config = json.loads((folder / CONFIG_FILE).read_text())
    except (OSError, ValueError) as error:
        raise ModelFolderError(f"{folder / CONFIG_FILE}: not a readable pinowave model config ({error})") from None
    if config.get("format") != MODEL_FORMAT:
        raise ModelFolderError(
            f"{folder / CONFIG_FILE}: model format {config.get('format')!r}, this pinowave reads {MODEL_FORMAT}"
        )
    try:
        state = torch.load(folder / WEIGHTS_FILE, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - any unreadable file is the same user error
        reason = first_line(error)
        raise ModelFolderError(f"{folder / WEIGHTS_FILE}: not readable with weights_only=True ({reason})") from None
    hparams = {k: v for k, v in config["model"].items() if not k.startswith("_")}
    reconstructor = PINOModule(**hparams).reconstructor
    try:
        reconstructor.load_state_dict(state)
    except RuntimeError as error:
        raise ModelFolderError(
            f"{folder / WEIGHTS_FILE}: weights do not fit the network of its config ({first_line(error)})"
        ) from None
    return reconstructor.eval(), config


class PinowavePyfunc:
    """What ``mlflow.pyfunc.load_model`` wraps: measurements in, eta out (numpy)."""

    def __init__(self, reconstructor: torch.nn.Module, config: dict[str, Any]) -> None:
        self.reconstructor = reconstructor
        self.config = config

    def predict(self, model_input: Any, params: dict[str, Any] | None = None) -> np.ndarray:
        """eta [m] ``(batch, nx, nt)`` float32 from measurements ``(batch, a, b)``.

        ``model_input`` is the array, or ``{"measurements": array}`` as MLflow passes it after
        checking the signature's named tensor. ``params={"refine_steps": N, "refine_lr": lr}``
        refines each sample on its own loss first (buoy models; ``pinowave reconstruct
        --refine_steps`` does the same), as the signature's parameters declare.
        """
        if isinstance(model_input, dict):
            model_input = model_input["measurements"]
        measurements = torch.as_tensor(np.asarray(model_input, dtype=np.float32))
        params = params or {}
        steps = int(params.get("refine_steps") or 0)
        if steps:
            return self._refined(measurements, steps, float(params.get("refine_lr", 1e-3))).numpy()
        with torch.no_grad():
            return self.reconstructor(measurements).numpy()

    def _refined(self, measurements: torch.Tensor, steps: int, lr: float) -> torch.Tensor:
        from pinowave.training.module import PINOModule

        model, layout = self.config["model"], self.config["data"]
        if model.get("case") != "buoy":
            # A radar model's loss also needs the calibration buoy's series, which predict does not take.
            raise PinowaveError(
                f"refine_steps: predict refines buoy models only, this one is a {model.get('case')} model "
                "(use pinowave reconstruct --refine_steps)"
            )
        # PINOModule checks the two settings (one-line errors) and ignores the keys it does not take.
        refiner = PINOModule.for_inference(self.reconstructor, model, dt=float(layout["dt"]), refine_steps=steps, refine_lr=lr)
        sensors = torch.as_tensor(layout["sensor_index"], dtype=torch.int64)
        batch = {"input": measurements, "eta_cal": measurements, "sensor_index": sensors.expand(measurements.shape[0], -1)}
        eta, _ = refiner.refined_fields(batch)
        return eta


def _load_pyfunc(data_path: str) -> PinowavePyfunc:
    """Entry point of MLflow's ``python_function`` flavor (``loader_module``)."""
    return PinowavePyfunc(*load_model_folder(data_path))
