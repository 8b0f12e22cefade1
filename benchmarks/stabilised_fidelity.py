"""How far the stabilised samples of generated files are from their all-mode runs.

The generator filters a sample only when its all-mode run diverges or drifts in energy
(docs/physics.md, "Steep seas"). The all-mode run is still the reference for the energetic
waves (issue 9), so this script runs it again for the stabilised samples of chosen peak
wavelengths (``simulate_periodic`` at level 0: the generator's own run, in the config's
dtype, in batches of one Lp, step and order) and prints, per file, the SSP of the stored
eta against it on the saved window, over the record and over the future. The all-mode
run of a stabilised sample may diverge: its SSP is then taken over the outputs before it
diverged, and the sample is counted as such. It also prints for how long each stored sample
is its all-mode run bit for bit, from the record's start on (the generator keeps the all-mode
run up to its last passed energy check).

    python benchmarks/stabilised_fidelity.py data/paper.h5 [EARLIER.h5 ...] --lps 100 150 200

The files must be generated from the same config (the first file's); a sample counts when
the first file stabilised it.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch

from pinowave.data.config import GenerationConfig
from pinowave.data.generate import plan_samples, simulate_periodic
from pinowave.data.reader import WaveStore
from pinowave.metrics import ssp


def finite_ssp(stored: np.ndarray, reference: torch.Tensor) -> float:
    """SSP over the outputs ``(nx, nt)`` where ``reference`` is finite (NaN if none is)."""
    finite = torch.isfinite(reference).all(dim=0)
    if not bool(finite.any()):
        return math.nan
    return float(ssp(torch.from_numpy(stored).double()[:, finite], reference[:, finite].double()))


def exact_span(stored: np.ndarray, reference: torch.Tensor) -> int:
    """How many outputs ``(nx, nt)`` from the first on ``stored`` equals ``reference`` bit for bit."""
    same = (torch.from_numpy(stored) == reference.to(torch.float32)).all(dim=0)
    return int(same.numel() if bool(same.all()) else int(torch.argmin(same.int())))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", help="generated files of one config; the first picks the samples")
    parser.add_argument("--lps", type=float, nargs="+", default=[100.0, 150.0, 200.0], help="peak wavelengths [m]")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    stores = [WaveStore(path) for path in args.files]
    first = stores[0]
    if first.generator_config is None or first.stabilization_level is None:
        raise SystemExit(f"{args.files[0]}: not a generated file with stabilisation records")
    config = GenerationConfig.from_dict(dict(first.generator_config))
    samples = plan_samples(config)
    for path, store in zip(args.files, stores):
        if len(store) != len(samples) or not np.array_equal(store.metadata.seed, [s.seed for s in samples]):
            raise SystemExit(f"{path}: does not hold the whole design of {args.files[0]} in its order")
    n_record, saved = config.grid.n_steps_out, config.grid.saved_points
    rows = []
    for lp in args.lps:
        chosen = [s for s in samples if s.peak_wavelength == lp and first.stabilization_level[s.index] > 0]
        groups: dict[tuple, list] = {}
        for sample in chosen:
            groups.setdefault(config.physics.batch_key(sample.steepness), []).append(sample)
        for batch in groups.values():
            run = simulate_periodic(config, batch)
            for row, sample in enumerate(batch):
                reference = run.eta[row, :saved]
                values = []
                for store in stores:
                    record = store.read(sample.index, ["eta", "eta_future"])
                    both = np.concatenate([record["eta"], record["eta_future"]], axis=-1)
                    values.append(
                        (
                            finite_ssp(record["eta"], reference[:, :n_record]),
                            finite_ssp(record["eta_future"], reference[:, n_record:]),
                            exact_span(both, reference) * config.grid.dt_out,
                        )
                    )
                rows.append((sample, bool(run.diverged[row]), values))
    print(f"{len(rows)} stabilised samples of {args.files[0]} at Lp = {', '.join(f'{lp:g}' for lp in args.lps)} m")
    print("SSP of eta against the all-mode run, saved window, record / future (per file: median, max)")
    for column, path in enumerate(args.files):
        record = np.array([values[column][0] for _, _, values in rows])
        future = np.array([values[column][1] for _, _, values in rows])
        print(
            f"  {path}: record median {np.nanmedian(record):.3f} max {np.nanmax(record):.3f}; "
            f"future median {np.nanmedian(future):.3f} max {np.nanmax(future):.3f}"
        )
        span = np.array([values[column][2] for _, _, values in rows])
        exact = record == 0
        print(
            f"    the all-mode run bit for bit from the record's start on: median {np.median(span):.1f} s "
            f"(0 s on {int((span == 0).sum())}); the whole record on {int(exact.sum())}"
        )
        if exact.any() and not exact.all():
            print(
                f"    the other {int((~exact).sum())}: record median {np.nanmedian(record[~exact]):.3f} "
                f"max {np.nanmax(record[~exact]):.3f}, future median {np.nanmedian(future[~exact]):.3f}"
            )
    print(f"all-mode runs that diverged: {sum(diverged for _, diverged, _ in rows)} of {len(rows)}")
    for sample, diverged, values in rows:
        cells = "  ".join(f"{a:.3f} / {b:.3f} ({c:.0f} s)" for a, b, c in values)
        flag = " (all-mode run diverged)" if diverged else ""
        print(
            f"  sample {sample.index}: Lp {sample.peak_wavelength:g} m, eps {sample.steepness:.2f}, "
            f"level {first.stabilization_level[sample.index]}: {cells}{flag}"
        )


if __name__ == "__main__":
    main()
