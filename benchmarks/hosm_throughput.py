"""HOSM throughput on the paper grid: simulated sample-seconds per wall-clock second.

Compares, side by side in one run, a batch of samples against one sample at a time (the
ratio is what matters on a shared machine), for float64 and float32, on the CPU and on CUDA
when available, and extrapolates the wall time of the full paper dataset: 11 peak
wavelengths x 96 samples, 512 points over 2000 m, M = 4, 20 peak periods of relaxation plus
100 s recorded every 0.2 s, plus ``--future`` seconds of future record. Each timing is the
best of ``--repeats``.

    python benchmarks/hosm_throughput.py                     # CPU, both dtypes, all 256 modes
    python benchmarks/hosm_throughput.py --cutoff 8          # low-pass k <= 8 k_p
    python benchmarks/hosm_throughput.py --measure-dataset   # `pinowave generate` of the paper
        # config (stabilisation, sensors, HDF5 included) on every core, with and without the
        # future record (tens of minutes), then the stabilisation table of the file
    python benchmarks/hosm_throughput.py --summarize FILE.h5 # that table for a generated file
"""

import argparse
import collections
import dataclasses
import json
import math
import os
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
import torch

from pinowave.physics.hosm import default_time_step, simulate
from pinowave.physics.spectrum import linear_sea_state, peak_angular_frequency

NX, LENGTH, DEPTH, ORDER = 512, 2000.0, 500.0, 4
PEAK_WAVELENGTHS = [100.0 + 10.0 * i for i in range(11)]
STEEPNESSES = [0.02 + 0.01 * i for i in range(12)]
SEEDS_PER_CELL = 8
RECORD_STEP, RECORD_STEPS, RELAXATION_PERIODS = 0.2, 500, 20
FUTURE_STEPS = 500  # the paper config's 100 s future record


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _kept_wavenumber(wavelength: float, cutoff: float) -> float:
    """Largest wavenumber simulate keeps [rad/m] for a cutoff of ``cutoff`` k_p (0: none)."""
    highest_mode = (NX + 1) // 2 - 1
    if cutoff > 0:
        highest_mode = min(highest_mode, math.floor(cutoff * LENGTH / wavelength + 1e-9))
    return 2 * math.pi * highest_mode / LENGTH


def _step_time(
    batch: int, wavelength: float, cutoff: float, dtype: torch.dtype, device: torch.device, steps: int, repeats: int
) -> float:
    """Best wall time [s] of one time step of ``simulate`` for ``batch`` samples."""
    max_wavenumber = cutoff * 2 * math.pi / wavelength if cutoff > 0 else None
    step = _record_compatible_step(default_time_step(_kept_wavenumber(wavelength, cutoff), DEPTH))
    eta, phis = linear_sea_state(
        [wavelength] * batch,
        0.13,
        nx=NX,
        dx=LENGTH / NX,
        depth=DEPTH,
        seed=list(range(batch)),
        dtype=dtype,
        device=device,
    )

    def run(n_steps: int) -> None:
        simulate(
            eta,
            phis,
            dx=LENGTH / NX,
            depth=DEPTH,
            order=ORDER,
            t_out=[n_steps * step],
            dt=step,
            max_wavenumber=max_wavenumber,
        )

    run(1)  # warm-up (FFT plans, allocator)
    best = math.inf
    for _ in range(repeats):
        _synchronize(device)
        start = time.perf_counter()
        run(steps)
        _synchronize(device)
        best = min(best, (time.perf_counter() - start) / steps)
    return best


def _record_compatible_step(max_step: float) -> float:
    """The step simulate takes while recording: the largest divisor of 0.2 s below max_step."""
    return RECORD_STEP / math.ceil(RECORD_STEP / max_step - 1e-9)


def _steps_per_sample(wavelength: float, cutoff: float) -> int:
    """Time steps simulate takes for one dataset sample: relaxation at the default step, then
    the recording at the largest step that divides 0.2 s."""
    max_step = default_time_step(_kept_wavenumber(wavelength, cutoff), DEPTH)
    peak_period = 2 * math.pi / peak_angular_frequency(wavelength, DEPTH)
    relaxation = math.ceil(RELAXATION_PERIODS * peak_period / max_step - 1e-9)
    return relaxation + (RECORD_STEPS + FUTURE_STEPS) * math.ceil(RECORD_STEP / max_step - 1e-9)


def _dataset_seconds(seconds_per_sample_step: dict[float, float], cutoff: float) -> float:
    """Extrapolated wall time of the full dataset from per-sample step times per wavelength."""
    samples_per_wavelength = len(STEEPNESSES) * SEEDS_PER_CELL
    return sum(
        _steps_per_sample(wavelength, cutoff) * seconds * samples_per_wavelength
        for wavelength, seconds in seconds_per_sample_step.items()
    )


def summarize(path: str | os.PathLike[str]) -> None:
    """Print, per (Lp, epsilon), how many samples each stabilisation level took and the energy
    removed, and the energy drift of the untouched (level 0) samples."""
    from pinowave.data.reader import WaveStore

    store = WaveStore(path)
    levels, removed, drift = store.stabilization_level, store.energy_removed, store.energy_drift
    if levels is None:
        print(f"{path}: no stabilisation record (a schema-1 file)")
        return
    lp, eps = store.metadata.peak_wavelength, store.metadata.steepness
    with h5py.File(path, "r") as file:
        dropped = json.loads(file.attrs["dropped_samples"])
    print(f"{path}: {len(store)} samples, {len(dropped)} dropped, future record: {store.has_future}")
    print("Lp [m]  eps   n  level counts (0/1/2/3)  energy removed (max, of stabilised)  max drift of level 0")
    for key in sorted(set(zip(lp.tolist(), eps.tolist()))):
        members = (lp == key[0]) & (eps == key[1])
        counts = collections.Counter(levels[members].tolist())
        acted = members & (levels > 0)
        untouched = members & (levels == 0)
        print(
            f"{key[0]:6.0f} {key[1]:5.2f} {members.sum():3d}  "
            f"{'/'.join(str(counts.get(level, 0)) for level in range(4)):>10}  "
            f"{removed[acted].max() if acted.any() else 0.0:10.2e}  "
            f"{drift[untouched].max() if untouched.any() else float('nan'):10.2e}"
        )
    untouched = levels == 0
    print(
        f"all: {int((levels > 0).sum())} of {len(levels)} stabilised "
        f"(levels {dict(collections.Counter(levels.tolist()))}); "
        f"energy removed max {removed.max():.2e}; level-0 drift: median {np.median(drift[untouched]):.1e}, "
        f"max {drift[untouched].max():.1e}, {int((drift[untouched] > 1e-3).sum())} above 1e-3"
    )
    for record in dropped:
        print(f"dropped: {record}")


def _measure_dataset(future_horizon: float, workers: int | None, out_dir: Path) -> Path:
    """Generate the paper config with ``future_horizon`` seconds of future, print the wall time."""
    from pinowave.data.generate import available_cores, generate_dataset, load_config

    config = load_config("paper")
    config = config.replace(grid=dataclasses.replace(config.grid, future_horizon=future_horizon))
    out = out_dir / f"paper_future{future_horizon:g}.h5"
    load = os.getloadavg()
    report = generate_dataset(config, out, overwrite=True, progress=False, workers=workers)
    cores = workers or available_cores()
    print(
        f"paper dataset, future {future_horizon:g} s, {config.dtype}, {cores} worker(s): {report.elapsed:.0f} s wall, "
        f"{report.n_written} written, {len(report.dropped)} dropped; load average before {load[0]:.1f}, "
        f"after {os.getloadavg()[0]:.1f}",
        flush=True,
    )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cutoff", type=float, default=0.0, help="max_wavenumber in units of k_p (0: keep all modes)")
    parser.add_argument("--batch", type=int, default=96, help="samples per batch (96 = one Lp of the paper grid)")
    parser.add_argument("--steps", type=int, default=10, help="RK4 steps per timing")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--threads", type=int, nargs="+", default=[1], help="torch CPU thread counts to compare (e.g. 1 2)"
    )
    parser.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    parser.add_argument("--devices", nargs="+", default=["cpu", "cuda"])
    parser.add_argument(
        "--measure-dataset", action="store_true", help="generate the paper dataset with and without its future record"
    )
    parser.add_argument("--futures", type=float, nargs="+", default=[100.0, 0.0], help="future horizons [s] to measure")
    parser.add_argument("--workers", type=int, default=None, help="generation workers (default: every core)")
    parser.add_argument("--out-dir", default=None, help="where the measured datasets go (default: a temporary folder)")
    parser.add_argument("--summarize", metavar="FILE", help="only print the stabilisation table of a generated file")
    parser.add_argument("--skip-steps", action="store_true", help="skip the per-step timings")
    args = parser.parse_args()
    global FUTURE_STEPS
    FUTURE_STEPS = round(args.futures[0] / RECORD_STEP)
    if args.summarize:
        summarize(args.summarize)
        return
    if args.measure_dataset:
        with tempfile.TemporaryDirectory() as scratch:
            out_dir = Path(args.out_dir or scratch)
            for horizon in args.futures:
                path = _measure_dataset(horizon, args.workers, out_dir)
                summarize(path)
        if args.skip_steps:
            return

    devices = [torch.device(d) for d in args.devices if d != "cuda" or torch.cuda.is_available()]
    print(
        f"paper grid: {NX} points over {LENGTH:.0f} m, M = {ORDER}, cutoff = {args.cutoff or 'none'} k_p, "
        f"batch {args.batch}, best of {args.repeats}, future {FUTURE_STEPS * RECORD_STEP:g} s, "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    for device in devices:
        for threads in args.threads if device.type == "cpu" else [torch.get_num_threads()]:
            torch.set_num_threads(threads)
            for dtype_name in args.dtypes:
                dtype = getattr(torch, dtype_name)
                label = f"{device.type}{f' {threads} thread(s)' if device.type == 'cpu' else ''} {dtype_name}"
                batched = {
                    wavelength: _step_time(args.batch, wavelength, args.cutoff, dtype, device, args.steps, args.repeats)
                    / args.batch
                    for wavelength in PEAK_WAVELENGTHS
                }
                mid = PEAK_WAVELENGTHS[len(PEAK_WAVELENGTHS) // 2]
                single = _step_time(1, mid, args.cutoff, dtype, device, args.steps, args.repeats)
                simulated_seconds = (
                    RELAXATION_PERIODS * 2 * math.pi / peak_angular_frequency(mid, DEPTH) + RECORD_STEPS * RECORD_STEP
                )
                per_step = simulated_seconds / _steps_per_sample(mid, args.cutoff)
                throughput_batched, throughput_single = per_step / batched[mid], per_step / single
                ratio = throughput_batched / throughput_single
                dataset = _dataset_seconds(batched, args.cutoff)
                print(
                    f"{label}: Lp = {mid:.0f} m: batched {throughput_batched:7.1f} sample-s/s, "
                    f"one at a time {throughput_single:6.1f} sample-s/s, ratio {ratio:5.1f}; full dataset "
                    f"(extrapolated from all 11 Lp) {dataset:6.0f} s batched, ~{dataset * ratio:6.0f} s one at a time",
                    flush=True,
                )


if __name__ == "__main__":
    main()
