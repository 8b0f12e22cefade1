"""How much of the true field a PINO's Fourier modes can hold: the SSP of the truth against
its own projection onto the kept modes, per peak wavelength.

A Fourier layer keeps the x-modes ``[-modes:]`` and ``[:modes]`` (``[:counter_modes]``) and
the t-modes ``[:modes]`` (``[:time_modes]``) of the padded grid (``models/spectral.py``); the
first block holds the waves that travel towards +x, the second those towards -x. What lies outside is left to the pointwise paths,
so the projection's SSP is no hard bound, but where it is large the spectral paths cannot
carry the short waves: with 64 modes on the paper grid (dx = 3.9 m, 512 padded points) the
x cutoff is 0.20 rad/m, 3.2 k_p at Lp = 100 m and 6.4 k_p at 200 m. Sizes ``model.modes``
for a dataset before any training::

    python benchmarks/mode_floor.py data/paper.h5 --modes 64 96 128 --t_stride 2 --padding 12 --time_padding 6
    python benchmarks/mode_floor.py data/paper.h5 --modes 128 192 --counter_modes 32 --time_modes 40 \
        --t_stride 4 --padding 12 --time_padding 3 --max_steepness 1

It also prints the share of the energy in the ``[:counter_modes]`` block's half of the plane
(kx > 0: waves travelling towards -x).

Prints, per peak wavelength, the mean SSP(eta) of the projection (central region, as the test
metrics) over the test samples below ``--max_steepness`` (nearly linear seas, where the
spectrum alone sets it).
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import h5py
import numpy as np

from pinowave.physics.regions import central_slices


def padded_spectrum(eta: np.ndarray, padding: int, time_padding: int) -> tuple[np.ndarray, tuple[int, int]]:
    """``eta`` (nx, nt) zero-padded as the layers pad it and transformed as they transform it (a
    full FFT along x, a real one along t), with the padded shape."""
    padded = np.pad(eta, ((0, padding), (0, time_padding)))
    return np.fft.rfft2(padded), padded.shape


def projection_ssp(
    eta: np.ndarray,
    spectrum: np.ndarray,
    padded_shape: tuple[int, int],
    modes_x: int,
    modes_t: int,
    counter_modes: int | None = None,
) -> float:
    """SSP of ``eta`` (nx, nt) against its projection onto the kept modes of its
    ``padded_spectrum``, over the central region where the test metrics are taken
    (``physics.regions``)."""
    kept = np.zeros_like(spectrum)
    counter = modes_x if counter_modes is None else counter_modes
    kept[:counter, :modes_t] = spectrum[:counter, :modes_t]
    kept[-modes_x:, :modes_t] = spectrum[-modes_x:, :modes_t]
    projected = np.fft.irfft2(kept, s=padded_shape)[: eta.shape[0], : eta.shape[1]]
    region = central_slices(*eta.shape)
    projected, eta = projected[region], eta[region]
    return float(np.linalg.norm(projected - eta) / (np.linalg.norm(projected) + np.linalg.norm(eta)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("path", help="a dataset written by pinowave generate")
    parser.add_argument("--modes", type=int, nargs="+", default=[64, 96, 128])
    parser.add_argument("--time_modes", type=int, default=None, help="t-modes (default: as --modes)")
    parser.add_argument("--counter_modes", type=int, default=None, help="x-modes towards -x (default: as --modes)")
    parser.add_argument("--t_stride", type=int, default=2, help="the training config's data.t_stride")
    parser.add_argument("--padding", type=int, default=12)
    parser.add_argument("--time_padding", type=int, default=6)
    parser.add_argument("--max_steepness", type=float, default=0.065)
    parser.add_argument("--split", type=int, default=2, help="0 train, 1 val, 2 test")
    args = parser.parse_args()

    with h5py.File(args.path, "r") as file:
        chosen = np.flatnonzero((file["split"][()] == args.split) & (file["steepness"][()] < args.max_steepness))
        wavelengths = file["peak_wavelength"][()]
        floors: dict[int, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
        towards_minus_x = []
        for index in chosen:
            eta = file["eta"][index][:, :: args.t_stride].astype(np.float64)
            spectrum, padded_shape = padded_spectrum(eta, args.padding, args.time_padding)
            power = np.abs(spectrum) ** 2
            half = power.shape[0] // 2
            towards_minus_x.append(power[1:half].sum() / (power[1:half].sum() + power[-half + 1 :].sum()))
            for modes in args.modes:
                ssp = projection_ssp(eta, spectrum, padded_shape, modes, args.time_modes or modes, args.counter_modes)
                floors[modes][float(wavelengths[index])].append(ssp)
    print(f"{len(chosen)} samples (split {args.split}, eps < {args.max_steepness}); mean SSP(eta) of the projection")
    print(f"energy of the waves travelling towards -x (kx > 0): {np.mean(towards_minus_x):.2%} of the kx != 0 energy")
    columns = sorted(floors[args.modes[0]])
    print("modes  " + " ".join(f"{wavelength:>6.0f}" for wavelength in columns) + "   all")
    for modes in args.modes:
        row = [np.mean(floors[modes][wavelength]) for wavelength in columns]
        every = np.mean([ssp for values in floors[modes].values() for ssp in values])
        print(f"{modes:>5}  " + " ".join(f"{value:6.3f}" for value in row) + f" {every:6.3f}")


if __name__ == "__main__":
    main()
