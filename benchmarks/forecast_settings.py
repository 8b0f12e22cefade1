"""The measurements behind the forecast's defaults: state time and propagation resolution.

With a trained buoy model and a wave store with a recorded future (e.g. the CPU preset on
``data/paper.h5``), the script reconstructs the test split and prints

1. the reconstruction's SSP(eta) over the central x region per time of the window, and
2. the forecast SSP inside the predictable zone at 5, 30, 60 and 90 s for 40 test samples
   (a fixed random subset), for several state times (with the share of the sensors' zone
   that the trust bound keeps), for several propagation resolutions and HOSM orders.

    python benchmarks/forecast_settings.py --model checkpoints/<run>/best-008.ckpt --data data/paper.h5
    python benchmarks/forecast_settings.py --model ... --rows order     # HOSM order M = 4, 3, 2, 1

docs/forecast.md, "Which snapshot to propagate" and "Resolution of the propagation", reports
its figures (the resolution rows there were measured before the zone gained its trust bound,
from the state at the end of the central region).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True)
    parser.add_argument("--data", default="data/paper.h5")
    parser.add_argument("--samples", type=int, default=40)
    parser.add_argument(
        "--rows", nargs="+", choices=["state", "resolution", "order"], default=["state", "resolution"],
        help="which comparisons to run: state times, propagation resolutions, HOSM orders",
    )
    args = parser.parse_args()

    from pinowave.metrics import ssp
    from pinowave.physics import central_slices
    from pinowave.prediction import forecast_fields, masked_ssp, zone_bounds
    from pinowave.workflows.reconstruct import load_model_and_data

    reconstructor, data, _ = load_model_and_data(args.model, args.data, None, batch_size=8, split="test")
    reconstructor.eval()
    parts = []
    for batch in data.predict_dataloader():
        eta, phis = reconstructor.fields(batch["input"])
        parts.append((eta.double(), phis.double(), batch["eta"].double(), batch["sample"].numpy()))
    eta, phis, truth = (torch.cat([p[i] for p in parts]) for i in range(3))
    samples = np.concatenate([p[3] for p in parts])
    nx, nt = eta.shape[-2:]
    rows, columns = central_slices(nx, nt)
    per_time = ssp(eta[:, rows].transpose(-1, -2)[..., None], truth[:, rows].transpose(-1, -2)[..., None]).mean(0)
    print("reconstruction SSP(eta) over the central x region, per time:")
    for index in (0, columns.start, nt // 2, columns.stop - 1, nt - 1):
        print(f"  t = {data.t[index]:6.1f} s: {float(per_time[index]):.4f}")

    picked = np.sort(np.random.default_rng(0).choice(len(samples), min(args.samples, len(samples)), replace=False))
    future = data.store.read_many(samples[picked], ["eta_future"])["eta_future"][:, :: data.x_stride]
    t_future = data.store.t_future
    x, t = data.x, data.t
    sensors = (float(x[data.sensor_index].min()), float(x[data.sensor_index].max()))
    network = reconstructor.network
    k_model = 2 * math.pi * network.modes / ((network.nx + network.padding) * data.dx)

    def score(label: str, **options) -> None:
        started = time.perf_counter()
        forecast = forecast_fields(
            eta[picked], phis[picked], x=x, t=t, sensor_x=sensors, depth=data.depth, horizon=100.0, **options
        )
        elapsed = (time.perf_counter() - started) / len(picked)
        index = np.rint((forecast.t - t_future[0]) / (t_future[1] - t_future[0])).astype(int)
        kept = index < t_future.size
        values = masked_ssp(forecast.eta[..., kept], future[..., index[kept]], forecast.zone[..., kept])
        horizon = forecast.t[kept] - t[-1]
        sensors_only = [zone_bounds(forecast.t, sensor_x=sensors, window=(t[0], t[-1]), band=b) for b in forecast.bands]
        width = np.stack([np.clip(high - low, 0, None) for low, high in sensors_only])
        share = np.clip(forecast.zone_x_high - forecast.zone_x_low, 0, None).sum() / width.sum()
        cells = " ".join(f"{h:3d} s: {np.nanmean(values[:, np.abs(horizon - h) < 2.1]):.4f}" for h in (5, 30, 60, 90))
        print(f"{label:44s} {elapsed:5.2f} s/sample, zone share {share:.2f} | {cells}", flush=True)

    fast = {"max_wavenumber": 2 * k_model, "time_step": float(data.dt)}
    if "state" in args.rows:
        for fraction in (0.96, 0.86, 0.8, 0.75, 0.7, 0.6):
            state = int(round(fraction * (nt - 1)))
            score(f"state t = {t[state]:.1f} s, default resolution", state=state, **fast)
    if "resolution" in args.rows:
        score("all modes, solver's step")
        score("all modes, record's step", time_step=float(data.dt))
        score("k <= 1.5 k_model, record's step", max_wavenumber=1.5 * k_model, time_step=float(data.dt))
        score("k <= 2 k_model, record's step (default)", **fast)
        score("linear", order=1, **fast)
    if "order" in args.rows:
        for order in (4, 3, 2, 1):
            score(f"HOSM order M = {order}, default state and resolution", order=order, **fast)


if __name__ == "__main__":
    main()
