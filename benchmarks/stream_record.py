"""A long buoy record through ``pinowave stream``: latency per update and forecast skill.

Makes a 30-minute record of five buoys from a nonlinear HOSM sea (order 4, all modes) on a
16 km periodic domain with the model's grid spacing. It is sampled at 1.28 Hz like a Datawell
Waverider, with dropouts: three 1 s losses on buoy 2 and a 15 s outage of all buoys at 900 s.
It is written as CF netCDF (time in "seconds since", _FillValue), then streamed through a
buoy model: one update every ``--every`` s, each a reconstruction plus a ``--horizon`` s HOSM
forecast. Reported: the latency per update (network and solver), the number of updates the
outage skipped, and the SSP of forecast against the buoys inside the predictable zone by lead.
It is logged to MLflow with a figure.

    python benchmarks/stream_record.py --model checkpoints/<run>/best-XXX.ckpt --out results/stream

The last line printed is ``SUMMARY {json}``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

WAVERIDER_STEP = 1.0 / 1.28  # s


def make_record(path: Path, *, model_layout: dict, minutes: float, peak_wavelength: float, steepness: float,
                seed: int, domain_points: int) -> np.ndarray:
    """Write the record and return the buoy positions [m]."""
    import xarray as xr

    from pinowave.physics import angular_frequency, linear_sea_state, simulate

    dx = float(model_layout["dx"]) / int(model_layout.get("x_stride", 1))
    depth = float(model_layout["depth"])
    buoy_index = np.asarray(model_layout["sensor_index"]) * int(model_layout.get("x_stride", 1))
    eta0, phis0 = linear_sea_state(peak_wavelength, steepness, nx=domain_points, dx=dx, depth=depth, seed=seed)
    peak_period = 2 * math.pi / float(angular_frequency(torch.tensor(2 * math.pi / peak_wavelength), depth))
    started = time.perf_counter()
    relaxation = 20 * peak_period  # as pinowave generate: ramp over 5 Tp, relax 20 Tp
    eta, phis = simulate(eta0, phis0, dx=dx, depth=depth, order=4, t_out=[relaxation], ramp_time=5 * peak_period)
    t_out = np.arange(0.0, minutes * 60.0, WAVERIDER_STEP)
    last_print = [0.0]

    def report(t: float) -> None:
        if t - last_print[0] >= 300:
            last_print[0] = t
            print(f"  record: {t:.0f} of {t_out[-1]:.0f} s simulated ({time.perf_counter() - started:.0f} s)", flush=True)

    eta, _ = simulate(eta[..., 0], phis[..., 0], dx=dx, depth=depth, order=4, t_out=t_out.tolist(), on_step=report)
    series = eta[buoy_index].numpy().T.astype(np.float32)  # (time, buoy)
    print(f"record simulated in {time.perf_counter() - started:.0f} s; Hs = {4 * series.std():.2f} m", flush=True)
    rng = np.random.default_rng(seed)
    for start in rng.uniform(100, t_out[-1] - 100, size=3):  # short dropouts on buoy 2
        series[(t_out >= start) & (t_out < start + 1.0), 2] = np.nan
    series[(t_out >= 900) & (t_out < 915), :] = np.nan  # an outage of the whole array
    stamps = np.datetime64("2026-12-16T00:00:00", "ns") + (t_out * 1e9).astype("timedelta64[ns]")
    dataset = xr.Dataset(
        {"displacement": (("time", "buoy"), series, {"units": "m", "standard_name": "sea_surface_height_above_mean_sea_level",
                                                     "long_name": "heave displacement"})},
        coords={"time": ("time", stamps, {"standard_name": "time", "axis": "T"}),
                "buoy": ("buoy", buoy_index * dx, {"units": "m", "long_name": "buoy position along the wave direction"})},
        attrs={"Conventions": "CF-1.10", "source": f"pinowave HOSM M=4, Lp={peak_wavelength} m, eps={steepness}, seed={seed}"},
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    dataset.to_netcdf(path, engine="h5netcdf", encoding={
        "time": {"units": "seconds since 2026-12-16 00:00:00", "dtype": "float64"},
        "displacement": {"_FillValue": np.float32(-999.0)},
    })
    return buoy_index * dx


def figure(result: dict, skill: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4), constrained_layout=True)
    left.plot(skill["lead_s"], skill["ssp"], "o-")
    left.set(xlabel="lead after the window [s]", ylabel="SSP at the buoys, inside the zone", title="stream forecast skill")
    left.grid(alpha=0.3)
    done = np.flatnonzero(result["status"] == 1)
    update = done[len(done) // 2]
    lead = result["lead"]
    measured = result["buoy_measured"][update, -1]
    zone = result["point_zone"][update, 4].astype(bool)
    right.plot(lead, measured, "k", label="buoy 5 measured")
    right.plot(lead, result["point_eta"][update, 4], "C0", label="forecast")
    right.fill_between(lead, np.nanmin(measured), np.nanmax(measured), where=zone, color="C2", alpha=0.15, label="predictable zone")
    right.set(xlabel="lead [s]", ylabel="eta [m]", title=f"update {update} (window ending at {result['window_end'][update]:.0f} s)")
    right.legend(loc="upper right")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True)
    parser.add_argument("--out", default="results/stream")
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--peak_wavelength", type=float, default=150.0)
    parser.add_argument("--steepness", type=float, default=0.07)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--domain_points", type=int, default=4096)
    parser.add_argument("--every", type=float, default=10.0)
    parser.add_argument("--horizon", type=float, default=60.0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--tracking_uri", default=None)
    parser.add_argument("--experiment", default="stream-skill")
    parser.add_argument("--figure", default="docs/images/stream_skill.png")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from pinowave.prediction.stream import read_stream, stream
    from pinowave.workflows.reconstruct import load_reconstructor

    _, layout, _ = load_reconstructor(args.model, args.tracking_uri)
    out = Path(args.out)
    record = out / f"record_Lp{args.peak_wavelength:g}_eps{args.steepness:g}_{args.minutes:g}min.nc"
    if not record.exists():
        make_record(record, model_layout=layout, minutes=args.minutes, peak_wavelength=args.peak_wavelength,
                    steepness=args.steepness, seed=args.seed, domain_points=args.domain_points)
    stream_file = out / "stream.h5"
    summary = stream(args.model, str(record), str(stream_file), horizon=args.horizon, every=args.every,
                     at=[1900.0], tracking_uri=args.tracking_uri, experiment=args.experiment, overwrite=True)
    result = read_stream(stream_file)
    done = result["status"] == 1
    latency = (result["reconstruction_s"] + result["propagation_s"])[done]
    figure_path = Path(args.figure)
    figure_path.parent.mkdir(parents=True, exist_ok=True)
    figure(result, summary.skill, figure_path)
    if summary.run_id:
        from mlflow import MlflowClient

        from pinowave.tracking.settings import resolve_tracking_uri

        MlflowClient(resolve_tracking_uri(args.tracking_uri)).log_artifact(summary.run_id, str(figure_path))
    line = {
        "updates": summary.updates,
        "skipped": summary.skipped,
        "diverged": summary.diverged,
        "latency_mean_s": float(latency.mean()),
        "latency_p95_s": float(np.percentile(latency, 95)),
        "network_s": summary.reconstruction_s,
        "hosm_s": summary.propagation_s,
        "real_time_factor": args.every / float(latency.mean()),
        "ssp_by_lead": {f"{lead:g}": round(float(value), 4) for lead, value in zip(summary.skill["lead_s"], summary.skill["ssp"])},
        "ssp_per_update_median": float(np.nanmedian(result["ssp"][done])),
        "run_id": summary.run_id,
    }
    print("SUMMARY " + json.dumps(line))


if __name__ == "__main__":
    main()
