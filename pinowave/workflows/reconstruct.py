"""``pinowave reconstruct``: wave fields from a measurement file with a trained model.

::

    pinowave reconstruct --model checkpoints/<run>/best-052.ckpt --input buoys.h5 --out fields.h5
    pinowave reconstruct --model runs:/<run_id>/model --input buoys.h5 --out fields.h5

The input is any wave store with the measurements of the model's case (ground truth is not
needed and not used). The output is a wave store of the same schema on the model's grid
(the input subsampled as in training) whose ``eta`` and ``phis`` are the reconstructions,
with the measurements that went in, the input's sample metadata and split, and the source
attribute naming the model. The reconstruction time of each sample goes to
``<out>.times.csv`` (sample, reconstruction_time_s); it is measured per batch after one
warm-up batch and divided by the batch size (default 1, so it is the latency of one sample).

Both files appear complete or not at all: the store is written to ``<out>.part`` and renamed
when done, the table likewise.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from jsonargparse.typing import NonNegativeInt, PositiveFloat, PositiveInt

from pinowave.commands import sample_progress
from pinowave.sensors import RADAR
from pinowave.training.errors import ReconstructionError

__all__ = ["fields_function", "load_model_and_data", "load_reconstructor", "main", "reconstruct"]


def reconstruct(
    model: str,
    input: str,
    out: str,
    batch_size: PositiveInt = 1,
    device: Optional[str] = None,
    tracking_uri: Optional[str] = None,
    overwrite: bool = False,
    t_stride: Optional[PositiveInt] = None,
    refine_steps: NonNegativeInt = 0,
    refine_lr: PositiveFloat = 1e-3,
    progress: bool = True,
) -> dict[str, float]:
    """Reconstruct every sample of a measurement file and write a wave store (module docstring).

    Args:
        model: A pinowave checkpoint file, an MLflow model URI (runs:/<run_id>/model,
            models:/<name>/<version>) or a local MLflow model folder.
        input: Wave store (HDF5) with the measurements of the model's case.
        out: Output wave store (.h5); <out>.times.csv is written next to it.
        batch_size: Samples per forward pass.
        device: cpu, cuda, cuda:1, ... (default: cuda when available).
        tracking_uri: MLflow tracking URI for runs:/ and models:/ URIs (default:
            $MLFLOW_TRACKING_URI, then sqlite:///mlflow.db).
        overwrite: Replace an existing output file.
        t_stride: Keep every ``t_stride``-th time step of the input (default: the model's
            own). A divisor of the model's ``t_stride`` reconstructs a buoy model on a finer
            time grid than it was trained on (``PINO.refine_time``): a model of
            ``conf/cpu_buoy.yaml`` (dt = 0.8 s) gives the paper's 0.2 s grid with ``1``.
        refine_steps: Instance-wise refinement (0: off): each sample's fields come from a copy
            of the model fine-tuned for this many Adam steps on that sample's own training
            loss (measurements and physics, no truth; ``pinowave.training.refinement``). More
            accurate, and slower by about the cost of that many training steps of one sample.
        refine_lr: Adam's learning rate of the refinement.
        progress: Show a progress bar (on stderr).

    Returns:
        ``{"samples": n, "mean_time_s": ..., "max_time_s": ...}``.

    Raises:
        ReconstructionError, StoreError, DataConfigError, CheckpointError, ModelLoadError:
            bad arguments or inputs, with a one-line message; nothing is written then.
    """
    from pinowave.data.output_files import check_output_path

    out, input_path = Path(out), Path(input)
    check_output_path(out, overwrite=overwrite)
    if input_path.exists() and out.exists() and out.resolve() == input_path.resolve():
        raise ReconstructionError(f"{out}: the output would overwrite the input")
    if out.suffix in {".csv", ".part"}:
        raise ReconstructionError(f"{out}: choose an .h5 output path")

    reconstructor, data, source = load_model_and_data(
        model, input_path, tracking_uri, batch_size=batch_size, split="all", t_stride=t_stride
    )
    target = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    reconstructor = reconstructor.to(target).eval()
    fields_of = fields_function(reconstructor, model, tracking_uri, dt=data.dt, refine_steps=refine_steps, refine_lr=refine_lr, device=target)

    loader = data.predict_dataloader()
    eta = np.empty((len(data.dataset("predict")), data.nx, data.nt), np.float32)
    phis = np.empty_like(eta)
    times = np.empty(eta.shape[0])
    inputs, calibration = [], []
    row = 0
    warmed_up = False
    with sample_progress("reconstruct", len(eta), enabled=progress) as advance:
        for batch in loader:
            measurements = batch["input"].to(target)
            if not warmed_up:
                reconstructor.fields(measurements)  # first call pays for allocations and FFT plans
                warmed_up = True
            _synchronize(target)
            started = time.perf_counter()
            eta_batch, phis_batch = fields_of(batch)
            _synchronize(target)
            n = measurements.shape[0]
            times[row : row + n] = (time.perf_counter() - started) / n
            eta[row : row + n] = eta_batch.cpu().numpy()
            phis[row : row + n] = phis_batch.cpu().numpy()
            inputs.append(batch["input"].numpy())
            calibration.append(batch["eta_cal"].numpy())
            row += n
            advance(n)
    if not np.isfinite(eta).all() or not np.isfinite(phis).all():
        raise ReconstructionError(f"{model}: the reconstruction of {input_path} is not finite (NaN/inf); nothing written")

    _write_output(out, data, np.concatenate(inputs), np.concatenate(calibration), eta, phis, times, source)
    return {"samples": float(eta.shape[0]), "mean_time_s": float(times.mean()), "max_time_s": float(times.max())}


def load_model_and_data(
    model: str,
    input_path: str | Path,
    tracking_uri: str | None,
    *,
    batch_size: int,
    split: str,
    t_stride: int | None = None,
) -> tuple[torch.nn.Module, object, str]:
    """The reconstructor, a ``WaveDataModule`` over ``input_path`` on the model's grid (the
    strides it was trained with, its case; checked against its layout) serving ``split`` for
    prediction, and a provenance string. A ``t_stride`` that divides the model's puts the
    model on that finer time grid (``PINO.refine_time``)."""
    from pinowave.data.datamodule import WaveDataModule
    from pinowave.models import PINOError

    reconstructor, layout, source = load_reconstructor(model, tracking_uri)
    trained_stride = int(layout.get("t_stride", 1))
    stride = trained_stride if t_stride is None else t_stride
    if trained_stride % stride:
        raise ReconstructionError(
            f"t_stride = {stride} must divide the t_stride of the model {model} ({trained_stride}): "
            "a model reconstructs on its own time grid or a finer one"
        )
    data = WaveDataModule(
        str(input_path),
        case=layout["case"],
        x_stride=int(layout.get("x_stride", 1)),
        t_stride=stride,
        batch_size=batch_size,
        predict_split=split,
    )
    refinement = trained_stride // stride
    if refinement == 1:
        data.check_layout(layout, what=f"the model {model}")
        return reconstructor, data, source
    # On the finer grid dt shrinks by the refinement, and the record must hold the model's
    # number of trained steps at its own stride.
    data.check_layout(
        {**{key: value for key, value in layout.items() if key != "nt"}, "dt": float(layout["dt"]) / refinement},
        what=f"the model {model} at t_stride {stride}",
    )
    nt_at_trained_stride = -(-data.nt // refinement)  # ceil: the points a coarser stride keeps
    if nt_at_trained_stride != layout["nt"]:
        raise ReconstructionError(
            f"{input_path}: nt is {data.nt} at t_stride {stride}, {nt_at_trained_stride} at the model's "
            f"t_stride {trained_stride}; the model {model} expects {layout['nt']}"
        )
    try:
        reconstructor.network.refine_time(data.nt, refinement)
    except PINOError as error:
        raise ReconstructionError(f"{model}: {error}") from None
    return reconstructor, data, source


def load_reconstructor(model: str, tracking_uri: str | None) -> tuple[torch.nn.Module, dict, str]:
    """The reconstructor, the data layout it expects, and a provenance string."""
    from pinowave.tracking.models import load_logged_model
    from pinowave.training.module import load_checkpoint

    path = Path(model)
    if path.is_file():
        module, layout = load_checkpoint(str(path))
        return module.reconstructor, layout, f"pinowave reconstruct, checkpoint {path.resolve()}"
    if path.is_dir() and not (path / "MLmodel").is_file():
        raise ReconstructionError(f"{model}: a folder without an MLmodel file is no MLflow model")
    if not path.exists() and "://" not in model and not model.startswith(("runs:/", "models:/")):
        raise ReconstructionError(f"{model}: no such checkpoint file or MLflow model URI")
    module, metadata = load_logged_model(model, tracking_uri)
    return module, dict(metadata["data"]), f"pinowave reconstruct, MLflow model {model}"


def fields_function(
    reconstructor: torch.nn.Module,
    model: str,
    tracking_uri: str | None,
    *,
    dt: float,
    refine_steps: int,
    refine_lr: float,
    device: torch.device,
) -> Callable[[dict], tuple[torch.Tensor, torch.Tensor]]:
    """``batch -> (eta, phis)``, each ``(batch, nx, nt)`` on ``device`` without gradients: the
    reconstructor's fields, or with ``refine_steps`` its instance-wise refined ones (the loss
    rebuilt from the training hyperparameters of ``model``, on a time grid of step ``dt`` [s]).

    ``batch`` holds what the loss reads (:mod:`pinowave.data.datamodule`): ``input``, and for
    refinement ``eta_cal``, ``sensor_index`` and optionally ``eta_cal_valid`` (plus the radar
    keys of a radar model)."""
    if not refine_steps:
        return lambda batch: reconstructor.fields(batch["input"].to(device))
    from pinowave.training.module import PINOModule

    refiner = PINOModule.for_inference(
        reconstructor, _training_hyperparameters(model, tracking_uri), dt=dt, refine_steps=refine_steps, refine_lr=refine_lr
    ).to(device)
    return lambda batch: refiner.refined_fields({key: value.to(device) for key, value in batch.items() if isinstance(value, torch.Tensor)})


def _training_hyperparameters(model: str, tracking_uri: str | None) -> dict:
    """The training module's hyperparameters of a checkpoint or logged model (for its loss)."""
    from pinowave.tracking.models import logged_model_metadata
    from pinowave.training.module import read_checkpoint

    if Path(model).is_file():
        return dict(read_checkpoint(model)["hyper_parameters"])
    return dict(logged_model_metadata(model, tracking_uri)["model"])


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _write_output(
    out: Path,
    data,
    measurements: np.ndarray,
    calibration: np.ndarray,
    eta: np.ndarray,
    phis: np.ndarray,
    times: np.ndarray,
    source: str,
) -> None:
    """Write the reconstruction store and the time table, each complete or not at all."""
    from dataclasses import replace

    from pinowave.data.layout import Grid, StoreError, StoreLayout
    from pinowave.data.writer import WaveStoreWriter
    from pinowave.tracking.callback import write_table

    store = data.store
    samples = data.dataset("predict").indices
    radar = data.sensor_case is RADAR
    layout = StoreLayout(
        grid=Grid(x=data.x, t=data.t, depth=data.depth),
        metadata=store.metadata.subset(samples),
        buoy_index=None if radar else data.sensor_index.astype(np.int64),
        radar=replace(store.radar) if radar else None,
        calibration_index=int(data.sensor_index[0]) if radar else None,
        ground_truth=True,
        source=source,
        generator_config=store.layout.generator_config,
    )
    # the case's fields: its input, then (radar) the calibration buoy's series
    fields = {"eta": eta, "phis": phis, **dict(zip(data.sensor_case.fields, (measurements, calibration[:, 0])))}
    times_path = out.with_name(out.name + ".times.csv")
    times_part = times_path.with_name(times_path.name + ".part")
    # A reconstruction is written in one go, so a stale <out>.part (a killed run) is never
    # resumed; an existing <out> was checked before.
    out.with_name(out.name + ".part").unlink(missing_ok=True)
    with WaveStoreWriter(out, layout, overwrite=True, resumable=False) as writer:
        try:
            writer.write(np.arange(len(samples)), **fields)
            write_table({"sample": samples, "reconstruction_time_s": times}, times_part)
            writer.finalize()
        except BaseException:
            try:
                writer.close()
            except StoreError:
                pass  # the error being raised is the one to report
            writer.part_path.unlink(missing_ok=True)
            times_part.unlink(missing_ok=True)
            raise
    os.replace(times_part, times_path)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``pinowave reconstruct``; ``argv`` excludes the subcommand."""
    from pinowave.commands import run_command

    return run_command(
        reconstruct, argv, prog="pinowave reconstruct", description=__doc__.split("\n\n")[0], report=_report,
        skip={"progress"},
    )


def _report(summary: dict[str, float], options: dict) -> None:
    out = options["out"]
    print(
        f"pinowave reconstruct: wrote {int(summary['samples'])} samples to {out} "
        f"(reconstruction time per sample: mean {summary['mean_time_s']:.4f} s, max {summary['max_time_s']:.4f} s; "
        f"per sample in {out}.times.csv)"
    )
