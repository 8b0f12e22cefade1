"""Latency of one real-time forecast update: reconstruct a window, then forecast it.

One update is what ``pinowave forecast`` (and a stream of windows) does per sample: the PINO
reconstructs eta over the window (and Phi^s by linear theory), and the snapshot at the newest
trusted time is propagated by HOSM over the horizon; the predictable zone follows from the
reconstruction's spectrum. The script times the three parts for one sample (batch 1), the
linear propagation beside the HOSM one (the peer in the same process, so the ratio is robust
on a noisy machine), and reports the real-time factor (horizon / update time).

Weights do not change the cost, so the network is freshly initialised; the propagated state
is a linear JONSWAP sea on the model's grid, propagated with the defaults of ``pinowave
forecast`` (modes up to twice the network's largest wavenumber, the record's time step;
``--all_modes`` for all modes at the solver's default step), (the solver's cost does not depend on the values
either, as long as it does not diverge).

    python benchmarks/forecast_latency.py                     # quickstart-size model and grid
    python benchmarks/forecast_latency.py --preset paper      # paper grid, CPU-preset model
    python benchmarks/forecast_latency.py --preset paper --layers 3 --modes 128 --width 64  # paper model, 805 M weights

The last line printed is ``SUMMARY {json}``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import torch

PRESETS = {
    # grid of the model (after subsampling), sensors, CPU-preset model sizes
    "quickstart": dict(nx=244, nt=244, dx=2000.0 / 256, dt=0.4, layers=2, modes=64, width=12, padding=12),
    "paper": dict(nx=500, nt=250, dx=2000.0 / 512, dt=0.4, layers=2, modes=64, width=12, padding=12),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="quickstart")
    parser.add_argument("--layers", type=int)
    parser.add_argument("--modes", type=int)
    parser.add_argument("--width", type=int)
    parser.add_argument("--horizon", type=float, default=60.0, help="forecast length after the window [s]")
    parser.add_argument("--order", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--all_modes", action="store_true", help="propagate all modes at the solver's default step")
    args = parser.parse_args()
    setting = dict(PRESETS[args.preset])
    for name in ("layers", "modes", "width"):
        if getattr(args, name) is not None:
            setting[name] = getattr(args, name)

    from pinowave.models import PINO, count_weights
    from pinowave.physics import linear_sea_state, simulate
    from pinowave.prediction import forecast_fields, propagate, state_index
    from pinowave.sensors import buoy_indices
    from pinowave.training.reconstructor import WaveReconstructor

    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    nx, nt, dx, dt, depth = setting["nx"], setting["nt"], setting["dx"], setting["dt"], 500.0
    network = PINO(
        "buoy", 5, nx, nt, layers=setting["layers"], modes=setting["modes"], width=setting["width"], padding=setting["padding"]
    )
    reconstructor = WaveReconstructor(network, dx=dx, depth=depth, window_alpha=0.05).to(device).eval()
    # a linear sea over the window on the model's grid (the first nx points of a periodic one)
    n_periodic = 2 * nx
    eta0, phis0 = linear_sea_state(150.0, 0.06, nx=n_periodic, dx=dx, depth=depth, seed=0, dtype=torch.float64)
    times = torch.arange(nt, dtype=torch.float64) * dt
    eta, phis = simulate(eta0[None], phis0[None], dx=dx, depth=depth, order=1, t_out=times)
    eta, phis = eta[:, :nx], phis[:, :nx]
    measurements = eta[:, buoy_indices(nx, 5), :].float().to(device)
    x = (torch.arange(nx, dtype=torch.float64) * dx).numpy()
    t = times.numpy()
    state = state_index(nt)
    # the defaults of pinowave forecast: modes up to twice the network's, the record's step
    propagation = {"max_wavenumber": None, "time_step": None} if args.all_modes else {
        "max_wavenumber": min(2.0 * 2.0 * math.pi * setting["modes"] / ((nx + setting["padding"]) * dx), math.pi / dx),
        "time_step": dt,
    }
    lead = torch.as_tensor(t[-1] + dt * torch.arange(1, int(round(args.horizon / dt)) + 1).numpy() - t[state])

    def reconstruct() -> None:
        reconstructor.fields(measurements)
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    def hosm() -> None:
        propagate(eta[..., state], phis[..., state], dx=dx, depth=depth, t_out=lead, order=args.order, **propagation)

    def linear() -> None:
        propagate(eta[..., state], phis[..., state], dx=dx, depth=depth, t_out=lead, order=1)

    def whole_update() -> None:
        fields_eta, fields_phis = reconstructor.fields(measurements)
        forecast_fields(
            fields_eta.double().cpu(), fields_phis.double().cpu(), x=x, t=t, sensor_x=(x[nx // 4], x[-nx // 4]),
            depth=depth, horizon=args.horizon, order=args.order, **propagation,
        )

    parts = {"network": reconstruct, "hosm": hosm, "linear": linear, "update": whole_update}
    timings: dict[str, list[float]] = {name: [] for name in parts}
    for function in parts.values():
        function()  # warm-up: allocations, FFT plans
    for _ in range(args.repeats):
        for name, function in parts.items():  # alternate, so drifts of the machine hit all alike
            started = time.perf_counter()
            function()
            timings[name].append(time.perf_counter() - started)
    best = {name: min(values) for name, values in timings.items()}
    median = {name: statistics.median(values) for name, values in timings.items()}
    summary = {
        "preset": args.preset,
        "model": {k: setting[k] for k in ("layers", "modes", "width")},
        "weights": count_weights(network),
        "grid": [nx, nt],
        "horizon_s": args.horizon,
        "order": args.order,
        "propagation": propagation,
        "threads": torch.get_num_threads(),
        "best_s": best,
        "median_s": median,
        "hosm_over_linear": best["hosm"] / best["linear"],
        "real_time_factor": args.horizon / best["update"],
    }
    print(
        f"{args.preset}: {summary['weights'] / 1e6:.2f} M weights, grid {nx} x {nt}, horizon {args.horizon:g} s, M = {args.order}: "
        f"update {best['update']:.3f} s (network {best['network']:.3f} s, HOSM {best['hosm']:.3f} s; "
        f"linear propagation {best['linear']:.3f} s), {summary['real_time_factor']:.0f}x faster than real time"
    )
    print("SUMMARY " + json.dumps(summary))


if __name__ == "__main__":
    main()
