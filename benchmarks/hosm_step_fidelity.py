"""How the HOSM time step (or order) changes the generator's synthetic truth, and what it costs.

For chosen seas of a generation config (default: the paper's), runs the generator's own
simulation (``pinowave.data.generate.simulate_periodic``: initial sea, relaxation with the
ramp, record and future, all modes, no stabilisation) once as a reference (float64, a small
step) and once per step to compare (in the config's dtype), and prints, per sea, the SSP of
each run against the reference over the saved window, for the fields low-passed to
``k <= B k_p`` (issue 9's measure: the energetic waves) and unfiltered, over the record and
over the future separately; and each run's wall time, side by side in this process.

    python benchmarks/hosm_step_fidelity.py --steps 0.1 0.2 \\
        --seas 100:0.05 100:0.10 100:0.13 150:0.05 150:0.10 150:0.11 200:0.05 200:0.10 200:0.12 \\
        --untouched-in data/paper.h5 --replicates 2

With ``--orders 4 6 8`` the runs differ in the HOSM order M instead, each at the step the
config gives the sea, against the highest order in ``--reference-dtype``: whether the
truncated series has converged, which no time step can tell.

``--untouched-in FILE`` keeps only samples that ``FILE`` (generated from the same config)
records at stabilisation level 0: the seas the all-mode run survives, where issue 9's
fidelity target applies. A sample whose run diverges is reported as such.

    python benchmarks/hosm_step_fidelity.py --compare-files NEW.h5 OLD.h5

compares two generated files of the same design sample by sample instead: per (Lp, eps),
the largest SSP of eta over the record and over the future (saved window, all
wavenumbers) among the samples both left untouched, and the samples whose stabilisation
level differs. With OLD generated at a step whose own error is known to be small, this
is the fidelity of NEW's step on every sample of the design.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np
import torch

from pinowave.data.generate import load_config, plan_samples, simulate_periodic
from pinowave.metrics import ssp
from pinowave.physics.spectral import wavenumbers


def band_limited(field: torch.Tensor, dx: float, cutoffs: list[float | None]) -> list[torch.Tensor]:
    """Field ``(..., nx, nt)`` on the periodic domain without its modes above each cutoff
    [rad/m] (None: unfiltered), from one transform."""
    nx = field.shape[-2]
    spectrum = torch.fft.rfft(field, dim=-2)
    k = wavenumbers(nx, dx, dtype=torch.float64)
    return [
        field if cutoff is None else torch.fft.irfft(spectrum * (k <= cutoff)[:, None], n=nx, dim=-2)
        for cutoff in cutoffs
    ]


def untouched_indices(path: str) -> set[int]:
    from pinowave.data.reader import WaveStore

    store = WaveStore(path)
    if store.stabilization_level is None:
        raise SystemExit(f"{path}: no stabilisation record (a schema-1 file)")
    return {int(index) for index in np.flatnonzero(store.stabilization_level == 0)}


def variant_config(config, *, dtype: str, step: float | None = None, order: int | None = None):
    """``config`` with one HOSM step (or order) for every sea, no ``steep_*`` split, and ``dtype``."""
    physics = config.physics
    if step is not None:
        physics = dataclasses.replace(physics, dt=step, steep_dt=None)
    if order is not None:
        physics = dataclasses.replace(physics, order=order, steep_order=None, steep_order_from=None)
    if physics.steep_dt is None and (physics.steep_order is None or physics.steep_order_from is not None):
        physics = dataclasses.replace(physics, steep_from=None)  # no longer used
    return dataclasses.replace(config, dtype=dtype, physics=physics)


def compare_files(new_path: str, old_path: str) -> None:
    """Print the per-(Lp, eps) table of ``--compare-files``."""
    from pinowave.data.reader import WaveStore

    new, old = WaveStore(new_path), WaveStore(old_path)
    meta = new.metadata
    if len(new) != len(old) or not np.array_equal(meta.seed, old.metadata.seed):
        raise SystemExit(f"{new_path} and {old_path} do not hold the same samples")
    fields = ["eta", "eta_future"] if new.has_future and old.has_future else ["eta"]
    both_untouched = (new.stabilization_level == 0) & (old.stabilization_level == 0)
    changed = np.flatnonzero(new.stabilization_level != old.stabilization_level)
    worst: dict[tuple[float, float], list[float]] = {}
    all_values = {name: [] for name in fields}
    for index in np.flatnonzero(both_untouched):
        key = (float(meta.peak_wavelength[index]), float(meta.steepness[index]))
        a, b = new.read(int(index), fields), old.read(int(index), fields)
        values = [float(ssp(torch.from_numpy(a[n]).double(), torch.from_numpy(b[n]).double())) for n in fields]
        for name, value in zip(fields, values):
            all_values[name].append(value)
        worst[key] = [max(pair) for pair in zip(worst.get(key, values), values)]
    print(f"{int(both_untouched.sum())} samples untouched in both files; largest SSP per sea ({' / '.join(fields)}):")
    lps = sorted({lp for lp, _ in worst})
    steepnesses = sorted({eps for _, eps in worst})
    print("Lp [m] | " + " | ".join(f"eps {eps:.2f}" for eps in steepnesses))
    for lp in lps:
        cells = [" / ".join(f"{v:.1e}" for v in worst[(lp, eps)]) if (lp, eps) in worst else "-" for eps in steepnesses]
        print(f"{lp:.0f} | " + " | ".join(cells))
    for name, values in all_values.items():
        print(f"{name}: median {np.median(values):.1e}, max {np.max(values):.1e}, above 5e-3: {int((np.array(values) > 5e-3).sum())}")
    print(f"stabilisation level differs on {changed.size} samples")
    for index in changed:
        print(
            f"  sample {index}: Lp {meta.peak_wavelength[index]:.0f} m, eps {meta.steepness[index]:.2f}: "
            f"level {old.stabilization_level[index]} -> {new.stabilization_level[index]}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="paper", help="generation config (packaged name or YAML)")
    parser.add_argument("--seas", nargs="+", help="LP:EPS pairs of the config's design")
    parser.add_argument("--compare-files", nargs=2, metavar=("NEW", "OLD"), help="compare two generated files")
    parser.add_argument("--replicates", type=int, default=2, help="samples per sea (the first ones that qualify)")
    parser.add_argument("--steps", type=float, nargs="+", default=[0.1, 0.2], help="HOSM steps to compare [s]")
    parser.add_argument("--reference-step", type=float, default=0.05)
    parser.add_argument("--orders", type=int, nargs="+", help="compare HOSM orders (at the config's steps) instead")
    parser.add_argument("--reference-dtype", default="float64")
    parser.add_argument("--bands", type=float, nargs="+", default=[5.0, 2.0], help="low-pass cutoffs in k_p")
    parser.add_argument("--untouched-in", default=None, help="a file of the same config: keep its level-0 samples")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.compare_files:
        compare_files(*args.compare_files)
        return
    if not args.seas:
        parser.error("--seas is required (or --compare-files)")

    config = load_config(args.config)
    plan = plan_samples(config)
    keep = untouched_indices(args.untouched_in) if args.untouched_in else None
    grid = config.grid
    record = slice(0, grid.n_steps_out)
    future = slice(grid.n_steps_out, None)

    seas = [tuple(float(v) for v in sea.split(":")) for sea in args.seas]
    by_lp: dict[tuple[float, float | None], list] = {}
    for lp, eps in seas:
        chosen = [
            s
            for s in plan
            if math.isclose(s.peak_wavelength, lp) and math.isclose(s.steepness, eps) and (keep is None or s.index in keep)
        ][: args.replicates]
        if not chosen:
            print(f"Lp = {lp:g} m, eps = {eps:g}: no qualifying sample")
        # one batch per Lp and step, as the generator forms them (physics.steep_dt)
        by_lp.setdefault((lp, config.physics.time_step(eps)), []).extend(chosen)

    if args.orders:
        orders = sorted(args.orders)
        variants = [("reference", variant_config(config, dtype=args.reference_dtype, order=orders[-1]))] + [
            (f"M {order}", variant_config(config, dtype=config.dtype, order=order)) for order in orders[:-1]
        ]
    else:
        variants = [("reference", variant_config(config, dtype=args.reference_dtype, step=args.reference_step))] + [
            (f"dt {step:g}", variant_config(config, dtype=config.dtype, step=step)) for step in args.steps
        ]
    header = "Lp     eps   sample  variant      " + "  ".join(
        f"rec<{b:g}kp  fut<{b:g}kp" for b in args.bands
    ) + "  rec full  fut full"
    print(header)
    totals = {name: 0.0 for name, _ in variants}
    for (lp, _), samples in by_lp.items():
        if not samples:
            continue
        k_p = 2 * math.pi / lp
        runs = {}
        for name, variant in variants:
            started = time.perf_counter()
            report = simulate_periodic(variant, samples)
            totals[name] += time.perf_counter() - started
            runs[name] = report
        reference = runs["reference"]
        for name, _ in variants[1:]:
            report = runs[name]
            for row, sample in enumerate(samples):
                if bool(report.diverged[row]) or bool(reference.diverged[row]):
                    which = "run" if bool(report.diverged[row]) else "reference"
                    print(f"{lp:5.0f} {sample.steepness:5.2f} {sample.index:6d}  {name:<11}  {which} diverged")
                    continue
                cells = []
                cutoffs = [band * k_p for band in args.bands] + [None]
                run_bands, reference_bands = (
                    band_limited(r.eta[row].double(), grid.dx, cutoffs) for r in (report, reference)
                )
                for ours, theirs in zip(run_bands, reference_bands):
                    ours, theirs = ours[: grid.saved_points], theirs[: grid.saved_points]
                    cells.append(float(ssp(ours[:, record], theirs[:, record])))
                    cells.append(float(ssp(ours[:, future], theirs[:, future])))
                print(
                    f"{lp:5.0f} {sample.steepness:5.2f} {sample.index:6d}  {name:<11}  "
                    + "  ".join(f"{value:9.2e}" for value in cells)
                )
    print("wall time per variant [s]: " + ", ".join(f"{name}: {seconds:.1f}" for name, seconds in totals.items()))
    base = variants[1][0]
    for name, _ in variants[2:]:
        print(f"{name} / {base}: {totals[name] / totals[base]:.2f}")


if __name__ == "__main__":
    main()
