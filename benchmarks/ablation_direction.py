"""How much of a reconstructed sea travels the wrong way: truth against trained models.

The paper's linear surface potential assumes waves travelling towards +x. A model whose
Phi^s is a free network output (``model.surface_potential: network``) loses that prior;
this script measures what it does instead. For each test sample, the fraction of
``|FFT2(eta)|^2`` over the central region in the quadrants where wavenumber and frequency
have the same sign (waves towards -x) is averaged over the test split::

    python benchmarks/ablation_direction.py --data data/quickstart.h5 --experiment ablation-quickstart \
        --runs ablation_quickstart-trial-000 ablation_quickstart-trial-004 ablation_quickstart-trial-008

Prints one line for the truth and one per run (its ``surface_potential`` beside it).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def minus_x_fraction(eta: torch.Tensor) -> np.ndarray:
    """Per sample, the share of the space-time spectrum of ``eta`` (batch, nx, nt) travelling towards -x."""
    from pinowave.physics.regions import central_slices

    x_slice, t_slice = central_slices(*eta.shape[-2:])
    spectrum = np.fft.fft2(eta[:, x_slice, t_slice].double().numpy())
    wavenumber = np.fft.fftfreq(spectrum.shape[-2])[:, None]
    frequency = np.fft.fftfreq(spectrum.shape[-1])[None, :]
    power = np.abs(spectrum) ** 2
    # exp(-i (k x + omega t)) transforms: cos(k x - omega t) sits where k and omega differ in sign
    towards_minus_x = np.sign(wavenumber) * np.sign(frequency) > 0
    return (power * towards_minus_x).sum(axis=(-2, -1)) / power.sum(axis=(-2, -1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default="data/quickstart.h5")
    parser.add_argument("--tracking-uri", default="sqlite:///mlflow.db")
    parser.add_argument("--experiment", default="ablation-quickstart")
    parser.add_argument("--runs", nargs="+", required=True, help="MLflow run names of trained models")
    args = parser.parse_args()

    import mlflow

    from pinowave.data.datamodule import WaveDataModule
    from pinowave.tracking.models import load_logged_model

    data = WaveDataModule(args.data, case="buoy", batch_size=1024)
    data.setup("test")
    batch = next(iter(data.test_dataloader()))
    print(f"truth: {minus_x_fraction(batch['eta']).mean():.4f} of the energy travels towards -x")
    client = mlflow.MlflowClient(args.tracking_uri)
    experiment = client.get_experiment_by_name(args.experiment)
    for name in args.runs:
        [run] = client.search_runs([experiment.experiment_id], filter_string=f"attributes.run_name = '{name}'")
        model, _ = load_logged_model(f"runs:/{run.info.run_id}/model", args.tracking_uri)
        eta, _ = model.fields(batch["input"])
        potential = run.data.params.get("model.surface_potential", "linear")
        print(f"{name} ({potential}): {minus_x_fraction(eta).mean():.4f}")


if __name__ == "__main__":
    main()
