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
    return relaxation + RECORD_STEPS * math.ceil(RECORD_STEP / max_step - 1e-9)


def _dataset_seconds(seconds_per_sample_step: dict[float, float], cutoff: float) -> float:
    """Extrapolated wall time of the full dataset from per-sample step times per wavelength."""
    samples_per_wavelength = len(STEEPNESSES) * SEEDS_PER_CELL
    return sum(
        _steps_per_sample(wavelength, cutoff) * seconds * samples_per_wavelength
        for wavelength, seconds in seconds_per_sample_step.items()
    )


def _measure_dataset(cutoff: float, batch: int, dtype: torch.dtype, device: torch.device) -> tuple[float, int]:
    """Run the full dataset in batches of ``batch`` samples of one Lp; wall time and divergences."""
    start = time.perf_counter()
    diverged = 0
    for wavelength in PEAK_WAVELENGTHS:
        peak_period = 2 * math.pi / peak_angular_frequency(wavelength, DEPTH)
        t_out = [RELAXATION_PERIODS * peak_period + RECORD_STEP * i for i in range(RECORD_STEPS)]
        samples = [(eps, seed) for eps in STEEPNESSES for seed in range(SEEDS_PER_CELL)]
        for first in range(0, len(samples), batch):
            chunk = samples[first : first + batch]
            while chunk:
                eta, phis = linear_sea_state(
                    wavelength,
                    [eps for eps, _ in chunk],
                    nx=NX,
                    dx=LENGTH / NX,
                    depth=DEPTH,
                    seed=[1000 * round(100 * eps) + seed for eps, seed in chunk],
                    dtype=dtype,
                    device=device,
                )
                try:
                    simulate(
                        eta,
                        phis,
                        dx=LENGTH / NX,
                        depth=DEPTH,
                        order=ORDER,
                        t_out=t_out,
                        ramp_time=5 * peak_period,
                        max_wavenumber=cutoff * 2 * math.pi / wavelength if cutoff > 0 else None,
                    )
                    break
                except SimulationDiverged as error:
                    diverged += len(error.sample_indices)
                    chunk = [sample for i, sample in enumerate(chunk) if i not in set(error.sample_indices)]
        print(
            f"  Lp = {wavelength:.0f} m done at {time.perf_counter() - start:.0f} s, {diverged} diverged so far",
            flush=True,
        )
    _synchronize(device)
    return time.perf_counter() - start, diverged


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cutoff", type=float, default=8.0, help="max_wavenumber in units of k_p (0: keep all modes)")
    parser.add_argument("--batch", type=int, default=96, help="samples per batch (96 = one Lp of the paper grid)")
    parser.add_argument("--steps", type=int, default=10, help="RK4 steps per timing")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--threads", type=int, nargs="+", default=[1], help="torch CPU thread counts to compare (e.g. 1 2)"
    )
    parser.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    parser.add_argument("--devices", nargs="+", default=["cpu", "cuda"])
    parser.add_argument("--measure-dataset", action="store_true", help="also run the full 1056-sample dataset")
    args = parser.parse_args()

    devices = [torch.device(d) for d in args.devices if d != "cuda" or torch.cuda.is_available()]
    print(
        f"paper grid: {NX} points over {LENGTH:.0f} m, M = {ORDER}, cutoff = {args.cutoff or 'none'} k_p, "
        f"batch {args.batch}, best of {args.repeats}"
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
                if args.measure_dataset:
                    wall, diverged = _measure_dataset(args.cutoff, args.batch, dtype, device)
                    print(f"{label}: full dataset measured {wall:.0f} s, {diverged} samples diverged", flush=True)


if __name__ == "__main__":
    main()
