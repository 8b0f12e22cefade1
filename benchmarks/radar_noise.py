"""Radar case B under receiver noise: test SSP at noise levels given as fractions of the
intensity range.

For each level a copy of a generation config is made with ``sensors.radar.noise_std = level
* range`` (additive Gaussian noise on every pixel, shadowed ones included, as
``pinowave.sensors.radar.radar_snapshots`` draws it), the dataset is generated (same seeds,
so the same seas: only the noise differs), and a PINO is trained and tested on it with a
training config (MLflow run per level, experiment ``radar-noise``)::

    python benchmarks/radar_noise.py --levels 0 0.05 0.10 --epochs 15
    python benchmarks/radar_noise.py --levels 0 0.05 0.10 --epochs 15 --tag radar-image-w1 -- --model.radar_weight=1

Arguments after ``--`` go to the training config as overrides; ``--tag`` names the runs apart.

``range`` is the intensity range of the noise-free radar model with c1 = 1, c2 = 0: from 0
(shadow, facets facing away) to 1 (normal incidence at the antenna's foot), so 5 % is a
noise standard deviation of 0.05. The far-range wave modulation is a few hundredths
(docs/radar.md), so 10 % is noise well above the far-range signal.
Prints one line per level and a closing table.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from pinowave.data.config import GenerationConfig
from pinowave.data.generate import generate_dataset
from pinowave.workflows.runner import fit_from_config

INTENSITY_RANGE = 1.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data-config", default="conf/data/quickstart.yaml")
    parser.add_argument("--train-config", default="conf/quickstart.yaml")
    parser.add_argument("--levels", type=float, nargs="+", default=[0.0, 0.05, 0.10])
    parser.add_argument("--epochs", type=int, default=15)
    parser.add_argument("--out-dir", default="data/radar_noise")
    parser.add_argument("--tag", default="", help="appended to each MLflow run name")
    parser.add_argument("overrides", nargs="*", help="training-config overrides (after --)")
    args = parser.parse_args()
    base = GenerationConfig.from_yaml(args.data_config)
    rows = []
    for level in args.levels:
        radar = dataclasses.replace(base.sensors.radar, noise_std=level * INTENSITY_RANGE)
        config = dataclasses.replace(base, sensors=dataclasses.replace(base.sensors, radar=radar))
        path = Path(args.out_dir) / f"{Path(args.data_config).stem}_noise{level:.2f}.h5"
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            generate_dataset(config, path, progress=False)
        result = fit_from_config(
            args.train_config,
            [
                f"--data.path={path}",
                "--data.case=radar",
                "--model.input_normalization=standardize",
                f"--trainer.max_epochs={args.epochs}",
                "--trainer.enable_progress_bar=false",
                "--mlflow.experiment_name=radar-noise",
                *args.overrides,
            ],
            mlflow_run_name=f"noise-{level:.2f}" + (f"-{args.tag}" if args.tag else ""),
            mlflow_tags={"radar_noise_level": f"{level:g}"},
            run_test=True,
        )
        row = (level, result.test_metrics.get("test/sensor"), result.test_metrics.get("test/ssp_eta"),
               result.test_metrics.get("test/ssp_phis"), result.mlflow_run_id)
        rows.append(row)
        print(f"noise {level:.2f}: test sensor {row[1]:.4f}, SSP(eta) {row[2]:.4f}, SSP(Phi^s) {row[3]:.4f}, run {row[4]}", flush=True)
    print("| noise std / intensity range | test calibration term | test SSP(eta) | test SSP(Phi^s) | MLflow run |")
    print("|---|---|---|---|---|")
    for level, sensor, ssp_eta, ssp_phis, run in rows:
        print(f"| {level:.0%} | {sensor:.3f} | {ssp_eta:.3f} | {ssp_phis:.3f} | {run} |")


if __name__ == "__main__":
    main()
