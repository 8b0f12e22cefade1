"""Test-time artifacts of a run: the per-sample table, the SSP heat maps and sample panels."""

from __future__ import annotations

import csv
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from lightning.pytorch.loggers import MLFlowLogger
from lightning.pytorch.utilities.rank_zero import rank_zero_info, rank_zero_only, rank_zero_warn
from torch.utils.data import default_collate

from pinowave.sensors import RADAR
from pinowave.sensors.radar import shadow_mask
from pinowave.tracking.figures import reconstruction_panel, ssp_heatmap

__all__ = ["DatasetInput", "TestArtifacts", "write_table"]

ARTIFACT_DIR = "test"


class DatasetInput(Callback):
    """Record the run's data file as an MLflow dataset input at the start of fit and test.

    Name, source path, content digest (:func:`pinowave.tracking.run.file_digest`), split
    sizes and case; runs on the same file then share a digest in the "Datasets" column.
    MLflow keeps one input per dataset and run, so a fit's own test adds nothing; a
    ``pinowave test`` run records the file with the context ``testing``.
    """

    def __init__(self) -> None:
        self.logged: set[tuple[str, str]] = set()

    @rank_zero_only
    def on_fit_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._log(trainer, "training")

    @rank_zero_only
    def on_test_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._log(trainer, "testing")

    def _log(self, trainer: Trainer, context: str) -> None:
        from pinowave.tracking.run import log_dataset_input

        logger, datamodule = trainer.logger, getattr(trainer, "datamodule", None)
        path = getattr(datamodule, "path", None)
        if not isinstance(logger, MLFlowLogger) or path is None or getattr(logger, "tracking_lost", False):
            return
        if (logger.run_id, context) in self.logged:
            return
        sizes = {split: int(len(datamodule.store.indices(split))) for split in ("train", "val", "test")}
        for attempt in range(2):
            try:
                log_dataset_input(
                    logger._tracking_uri, logger.run_id, path, context=context, split_sizes=sizes, case=datamodule.case
                )
                self.logged.add((logger.run_id, context))
                return
            except Exception as error:  # noqa: BLE001 - tracking must not stop training
                # Runs that start together on one file race to create its dataset row (a unique
                # key on the server); the loser's second try finds the row. Either way only the
                # input is lost: the run's metrics go on (a real outage stops them by itself).
                if attempt == 1:
                    rank_zero_warn(f"pinowave: the dataset input of run {logger.run_id} was not recorded ({(str(error).strip().splitlines() or [type(error).__name__])[0][:200]})")
                else:
                    time.sleep(1.0)


class TestArtifacts(Callback):
    """Log the test results of the LightningModule as MLflow artifacts of the run.

    After ``trainer.test`` on rank 0, under ``test/`` in the run's artifacts:
    ``per_sample.csv`` (the module's ``test_table``: sample, Lp, epsilon, Hs, seed, SSP(eta),
    SSP(Phi^s), amplitude factor, inference time), ``ssp_eta_heatmap.png`` and ``ssp_phis_heatmap.png`` (mean
    SSP per (Lp, epsilon), paper Figs. 4, 6) and ``panels/sample_<id>.png`` (paper Figs. 3, 5).
    Without ground truth only the table and the panels are logged.

    The module must expose ``test_table`` (dict of per-sample arrays) and ``reconstructor``
    (``fields(measurements) -> (eta, phis)``); the datamodule ``dataset("test")``, ``x``,
    ``t``, ``t_radar`` and ``case``.

    Args:
        panel_samples: Sample ids to draw; ``None``: the median and the worst SSP(eta) test
            sample (the first test sample without ground truth).
    """

    __test__ = False  # not a pytest test class, despite its name

    def __init__(self, panel_samples: list[int] | None = None) -> None:
        self.panel_samples = panel_samples
        self.logged: list[str] = []

    @rank_zero_only
    def on_test_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        logger = trainer.logger
        table: dict[str, np.ndarray] = getattr(pl_module, "test_table", {})
        if not isinstance(logger, MLFlowLogger) or not table or getattr(logger, "tracking_lost", False):
            return
        try:
            self._log_artifacts(trainer, pl_module, logger, table)
        except Exception as error:  # noqa: BLE001 - a failed upload must not lose the test results
            if hasattr(logger, "mark_tracking_lost"):
                logger.mark_tracking_lost(error, "logging test artifacts")
            else:
                raise

    def _log_artifacts(
        self, trainer: Trainer, pl_module: LightningModule, logger: MLFlowLogger, table: dict[str, np.ndarray]
    ) -> None:
        client, run_id = logger.experiment, logger.run_id
        with tempfile.TemporaryDirectory(prefix="pinowave-test-") as scratch:
            folder = Path(scratch)
            files = [write_table(table, folder / "per_sample.csv")]
            for field in ("eta", "phis"):
                path = ssp_heatmap(
                    table["peak_wavelength"], table["steepness"], table[f"ssp_{field}"],
                    folder / f"ssp_{field}_heatmap.png",
                    title=f"mean SSP({'eta' if field == 'eta' else 'Phi^s'}) on the test set",
                )
                if path is not None:
                    files.append(path)
            panel_folder = folder / "panels"
            for sample in self._chosen_samples(table):
                files.append(self._panel(trainer, pl_module, table, sample, panel_folder))
            for path in files:
                relative = path.parent.relative_to(folder)
                destination = ARTIFACT_DIR if str(relative) == "." else f"{ARTIFACT_DIR}/{relative}"
                client.log_artifact(run_id, str(path), destination)
                self.logged.append(f"{destination}/{path.name}")
        rank_zero_info(f"pinowave: logged {len(files)} test artifacts to MLflow run {run_id}")

    def _chosen_samples(self, table: dict[str, np.ndarray]) -> list[int]:
        samples = table["sample"].astype(int)
        if self.panel_samples is not None:
            chosen = [s for s in self.panel_samples if s in set(samples.tolist())]
            missing = sorted(set(self.panel_samples) - set(chosen))
            if missing:
                rank_zero_info(f"pinowave: panel samples {missing} are not in the test split; skipped")
            return chosen
        ssp_eta = table["ssp_eta"]
        if not np.isfinite(ssp_eta).any():
            return [int(samples[0])]
        order = np.argsort(np.where(np.isfinite(ssp_eta), ssp_eta, -np.inf))
        median, worst = int(samples[order[len(order) // 2]]), int(samples[order[-1]])
        return sorted({median, worst})

    def _panel(self, trainer: Trainer, pl_module: LightningModule, table: dict, sample: int, folder: Path) -> Path:
        datamodule = trainer.datamodule
        dataset = datamodule.dataset("test")
        item = dataset[dataset.position(sample)]
        batch = default_collate([item])
        with torch.no_grad():
            eta, phis = pl_module.reconstructor.fields(batch["input"].to(pl_module.device))
        row = int(np.flatnonzero(table["sample"] == sample)[0])
        title = _panel_title(sample, {name: values[row] for name, values in table.items()})
        return reconstruction_panel(
            x=datamodule.x,
            t=datamodule.t,
            case=datamodule.case,
            measurements=item["input"].numpy(),
            sensor_index=item["sensor_index"].numpy(),
            eta_pred=eta[0].cpu().numpy(),
            phis_pred=phis[0].cpu().numpy(),
            eta_ref=item["eta"].numpy() if "eta" in item else None,
            phis_ref=item["phis"].numpy() if "phis" in item else None,
            t_radar=datamodule.t_radar,
            shadow=_radar_shadow(datamodule, item),
            title=title,
            path=folder / f"sample_{sample:05d}.png",
        )


def _radar_shadow(datamodule: Any, item: dict[str, torch.Tensor]) -> np.ndarray | None:
    """Shadowed pixels of a radar sample ``(nx, n_snapshots)``, None for buoy data.

    From the reference surface at the snapshot times (paper Eq. 4, the generator's own
    geometry) when the file has ground truth; otherwise the pixels of zero intensity, which
    is what shadow looks like in noise-free data.
    """
    if datamodule.sensor_case is not RADAR:
        return None
    radar = datamodule.store.radar
    t = np.asarray(datamodule.t)
    snapshot_index = np.abs(t[None, :] - np.asarray(radar.t)[:, None]).argmin(axis=1)
    on_grid = np.allclose(t[snapshot_index], radar.t, atol=1e-6 * max(float(datamodule.dt), 1e-12))
    if "eta" in item and on_grid:
        eta = item["eta"][:, torch.as_tensor(snapshot_index)].double()
        x = torch.as_tensor(np.asarray(datamodule.x), dtype=torch.float64)
        if float(eta.max()) < radar.antenna_height:
            return shadow_mask(eta, x, antenna_height=radar.antenna_height).numpy()
    return (item["input"].numpy() <= 0.0)


def _panel_title(sample: int, row: dict[str, Any]) -> str:
    parts = [f"sample {sample}"]
    if np.isfinite(row["peak_wavelength"]):
        parts.append(f"Lp = {row['peak_wavelength']:g} m, eps = {row['steepness']:g}")
    if np.isfinite(row["ssp_eta"]):
        parts.append(f"SSP(eta) = {row['ssp_eta']:.4f}, SSP(Phi^s) = {row['ssp_phis']:.4f}")
    parts.append(f"reconstructed in {row['inference_time_s'] * 1e3:.1f} ms")
    return " | ".join(parts)


def write_table(table: dict[str, np.ndarray], path: str | Path) -> Path:
    """Write per-sample columns (equal-length arrays) as CSV with a header row."""
    path = Path(path)
    names = list(table)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        for values in zip(*(table[name].tolist() for name in names)):
            writer.writerow(values)
    return path
