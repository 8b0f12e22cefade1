"""How well the forecast's propagation reproduces the recorded future from the TRUE state.

For test samples of a wave store with a recorded future (schema 2, e.g. ``data/paper.h5``),
the true (eta, Phi^s) at the forecast's default state time is propagated exactly as
``pinowave forecast`` propagates a reconstruction (``pinowave.prediction.propagate``), and the
SSP inside the predictable zone against ``eta_future`` is reported at several horizons, for
variants of the settings side by side (taper, padding, HOSM order, wavenumber cutoff, step).
This isolates the propagation error from the reconstruction error.

    python benchmarks/forecast_propagation.py --data data/paper.h5 --t_stride 2

The last line printed is ``SUMMARY {json}``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

VARIANTS = {
    "default (taper 0.1, pad 2, M 3)": {},
    "M 4": {"order": 4},
    "no taper": {"taper_alpha": 0.0},
    "no padding": {"pad_factor": 1.0},
    "M 2": {"order": 2},
    "linear (M 1)": {"order": 1},
    "step 0.4 s": {"time_step": 0.4},
    "k <= 0.4 rad/m": {"max_wavenumber": 0.4},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="data/paper.h5")
    parser.add_argument("--t_stride", type=int, default=2)
    parser.add_argument("--peak_wavelengths", type=float, nargs="+", default=[100.0, 150.0, 200.0])
    parser.add_argument("--steepnesses", type=float, nargs="+", default=[0.05, 0.10, 0.12])
    parser.add_argument("--horizon", type=float, default=100.0)
    parser.add_argument("--variants", nargs="+", choices=sorted(VARIANTS), help="only these rows (default: all)")
    args = parser.parse_args()

    from pinowave.data.reader import WaveStore
    from pinowave.prediction import forecast_fields, masked_ssp

    store = WaveStore(args.data)
    metadata = store.metadata
    test = store.indices("test")
    picked = []
    for wavelength in args.peak_wavelengths:
        for steepness in args.steepnesses:
            match = [i for i in test if abs(metadata.peak_wavelength[i] - wavelength) < 1e-6 and abs(metadata.steepness[i] - steepness) < 1e-6]
            if match:
                picked.append(int(match[0]))
    fields = store.read_many(picked, ["eta", "phis", "eta_future"])
    grid = store.grid
    t = grid.t[:: args.t_stride]
    eta = torch.tensor(fields["eta"][:, :, :: args.t_stride], dtype=torch.float64)
    phis = torch.tensor(fields["phis"][:, :, :: args.t_stride], dtype=torch.float64)
    t_future = store.t_future
    results = {}
    for name, options in VARIANTS.items():
        if args.variants and name not in args.variants:
            continue
        started = time.perf_counter()
        forecast = forecast_fields(
            eta, phis, x=grid.x, t=t, sensor_x=(store.buoy_x.min(), store.buoy_x.max()), depth=grid.depth,
            horizon=args.horizon, **options,
        )
        elapsed = (time.perf_counter() - started) / len(picked)
        index = np.rint((forecast.t - t_future[0]) / (t_future[1] - t_future[0])).astype(int)
        kept = index < t_future.size
        score = masked_ssp(forecast.eta[..., kept], fields["eta_future"][..., index[kept]], forecast.zone[..., kept])
        horizon = forecast.t[kept] - t[-1]
        bins = {f"{a}-{b} s": (a, b) for a, b in ((0, 10), (25, 35), (55, 65), (90, 100))}
        per_bin = {label: np.nanmean(score[:, (horizon > a) & (horizon <= b)], axis=1) for label, (a, b) in bins.items()}
        results[name] = {"s_per_sample": elapsed, **{k: [round(float(v), 4) for v in values] for k, values in per_bin.items()}}
        print(f"{name:34s} {elapsed:5.2f} s/sample | " + " | ".join(
            f"{label}: median {np.median(values):.4f}, max {values.max():.4f}" for label, values in per_bin.items()
        ), flush=True)
    samples = [(float(metadata.peak_wavelength[i]), float(metadata.steepness[i])) for i in picked]
    print("samples (Lp, eps):", samples)
    print("SUMMARY " + json.dumps({"samples": samples, "results": results}))


if __name__ == "__main__":
    main()
