"""HOSM throughput on the paper grid: simulated sample-seconds per wall-clock second.

Compares, side by side in one run, a batch of samples against one sample at a time (the
ratio is what matters on a shared machine), for float64 and float32, on the CPU and on CUDA
when available, and extrapolates the wall time of the full paper dataset: 11 peak
wavelengths x 96 samples, 512 points over 2000 m, M = 4, 20 peak periods of relaxation plus
100 s recorded every 0.2 s. Each timing is the best of ``--repeats``.

    python benchmarks/hosm_throughput.py                     # CPU, both dtypes, cutoff 8 k_p
    python benchmarks/hosm_throughput.py --cutoff 0          # all 256 modes (no filter)
    python benchmarks/hosm_throughput.py --measure-dataset   # run the whole dataset (minutes)
"""

import argparse
import math
import time

import torch

from pinowave.physics.hosm import SimulationDiverged, default_time_step, simulate
from pinowave.physics.spectrum import linear_sea_state, peak_angular_frequency

NX, LENGTH, DEPTH, ORDER = 512, 2000.0, 500.0, 4
PEAK_WAVELENGTHS = [100.0 + 10.0 * i for i in range(11)]
STEEPNESSES = [0.02 + 0.01 * i for i in range(12)]
SEEDS_PER_CELL = 8
RECORD_STEP, RECORD_STEPS, RELAXATION_PERIODS = 0.2, 500, 20


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _kept_wavenumber(wavelength: float, cutoff: float) -> float:
    """Largest wavenumber simulate keeps [rad/m] for a cutoff of ``cutoff`` k_p (0: none)."""
    highest_mode = (NX + 1) // 2 - 1
    if cutoff > 0:
        highest_mode = min(highest_mode, math.floor(cutoff * LENGTH / wavelength + 1e-9))
    return 2 * math.pi * highest_mode / LENGTH


def _step_time(batch: int, wavelength: float, cutoff: float, dtype: torch.dtype, device: torch.device, steps: int, repeats: int) -> tuple[float, float]:
    """Best wall time of one time step [s] of ``simulate`` for ``batch`` samples, and the step [s]."""
    max_wavenumber = cutoff * 2 * math.pi / wavelength if cutoff > 0 else None
    step = _record_compatible_step(default_time_step(_kept_wavenumber(wavelength, cutoff), DEPTH))
    eta, phis = linear_sea_state([wavelength] * batch, 0.13, nx=NX, dx=LENGTH / NX, depth=DEPTH, seed=list(range(batch)), dtype=dtype, device=device)

    def run(n_steps: int) -> None:
        simulate(eta, phis, dx=LENGTH / NX, depth=DEPTH, order=ORDER, t_out=[n_steps * step], dt=step, max_wavenumber=max_wavenumber)

    run(1)  # warm-up (FFT plans, allocator)
    best = math.inf
    for _ in range(repeats):
        _synchronize(device)
        start = time.perf_counter()
        run(steps)
        _synchronize(device)
        best = min(best, (time.perf_counter() - start) / steps)
    return best, step


def _record_compatible_step(max_step: float) -> float:
    """The step simulate takes while recording: the largest divisor of 0.2 s below max_step."""
    return RECORD_STEP / math.ceil(RECORD_STEP / max_step - 1e-9)


def _dataset_seconds(step_time_per_sample: dict[float, tuple[float, float]]) -> float:
    """Extrapolated wall time of the full dataset from per-sample step times per wavelength."""
    total = 0.0
    for wavelength, (seconds_per_sample_step, step) in step_time_per_sample.items():
        peak_period = 2 * math.pi / peak_angular_frequency(wavelength, DEPTH)
        steps = math.ceil(RELAXATION_PERIODS * peak_period / step - 1e-9) + RECORD_STEPS * round(RECORD_STEP / step)
        total += steps * seconds_per_sample_step * len(STEEPNESSES) * SEEDS_PER_CELL
    return total


def _measure_dataset(cutoff: float, dtype: torch.dtype, device: torch.device) -> tuple[float, int]:
    """Run the full dataset (96 samples per wavelength in one batch); wall time and failures."""
    start = time.perf_counter()
    diverged = 0
    for wavelength in PEAK_WAVELENGTHS:
        peak_period = 2 * math.pi / peak_angular_frequency(wavelength, DEPTH)
        cells = [(eps, seed) for eps in STEEPNESSES for seed in range(SEEDS_PER_CELL)]
        t_out = [RELAXATION_PERIODS * peak_period + RECORD_STEP * i for i in range(RECORD_STEPS)]
        while cells:
            eta, phis = linear_sea_state(wavelength, [c[0] for c in cells], nx=NX, dx=LENGTH / NX, depth=DEPTH,
                                         seed=[1000 * round(100 * c[0]) + c[1] for c in cells], dtype=dtype, device=device)
            try:
                simulate(eta, phis, dx=LENGTH / NX, depth=DEPTH, order=ORDER, t_out=t_out, ramp_time=5 * peak_period,
                         max_wavenumber=cutoff * 2 * math.pi / wavelength if cutoff > 0 else None)
                break
            except SimulationDiverged as error:
                diverged += len(error.sample_indices)
                cells = [c for i, c in enumerate(cells) if i not in set(error.sample_indices)]
        print(f"  Lp = {wavelength:.0f} m done at {time.perf_counter() - start:.0f} s", flush=True)
    _synchronize(device)
    return time.perf_counter() - start, diverged


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cutoff", type=float, default=8.0, help="max_wavenumber in units of k_p (0: keep all modes)")
    parser.add_argument("--batch", type=int, default=96, help="samples per batch (96 = one Lp of the paper grid)")
    parser.add_argument("--steps", type=int, default=10, help="RK4 steps per timing")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch CPU thread counts to compare")
    parser.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    parser.add_argument("--devices", nargs="+", default=["cpu", "cuda"])
    parser.add_argument("--measure-dataset", action="store_true", help="also run the full 1056-sample dataset")
    args = parser.parse_args()

    devices = [torch.device(d) for d in args.devices if d != "cuda" or torch.cuda.is_available()]
    print(f"paper grid: {NX} points over {LENGTH:.0f} m, M = {ORDER}, cutoff = {args.cutoff or 'none'} k_p, "
          f"batch {args.batch}, best of {args.repeats}")
    for device in devices:
        for threads in args.threads if device.type == "cpu" else [torch.get_num_threads()]:
            torch.set_num_threads(threads)
            for dtype_name in args.dtypes:
                dtype = getattr(torch, dtype_name)
                label = f"{device.type}{f' {threads} thread(s)' if device.type == 'cpu' else ''} {dtype_name}"
                batched, single = {}, {}
                for wavelength in PEAK_WAVELENGTHS:
                    seconds, step = _step_time(args.batch, wavelength, args.cutoff, dtype, device, args.steps, args.repeats)
                    batched[wavelength] = (seconds / args.batch, step)
                mid = PEAK_WAVELENGTHS[len(PEAK_WAVELENGTHS) // 2]
                seconds, step = _step_time(1, mid, args.cutoff, dtype, device, args.steps, args.repeats)
                single[mid] = (seconds, step)
                throughput_batched = batched[mid][1] / batched[mid][0]
                throughput_single = single[mid][1] / single[mid][0]
                ratio = throughput_batched / throughput_single
                dataset = _dataset_seconds(batched)
                print(f"{label}: Lp = {mid:.0f} m, dt = {step:.3f} s: batched {throughput_batched:7.1f} sample-s/s, "
                      f"one at a time {throughput_single:6.1f} sample-s/s, ratio {ratio:5.1f}; full dataset "
                      f"(extrapolated from all 11 Lp) {dataset:6.0f} s batched, ~{dataset * ratio:6.0f} s one at a time",
                      flush=True)
                if args.measure_dataset:
                    wall, diverged = _measure_dataset(args.cutoff, dtype, device)
                    print(f"{label}: full dataset measured {wall:.0f} s, {diverged} samples diverged", flush=True)


if __name__ == "__main__":
    main()
