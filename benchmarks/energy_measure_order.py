"""How much of a generated sample's measured energy drift is the measure's own error.

The generator flags a slow blow-up by the drift of the wave energy over the saved record
(``pinowave.data.generate.energy_drift``: the HOSM series of the energy, dealiased, of order
``ENERGY_SERIES_ORDER`` = 8). In steep seas that series converges slowly, so part of the
drift it reports is the truncation of the measure, not a change of the run's energy. This
script takes the untouched (level-0) samples of a generated file whose drift exceeds a
threshold, plus a few below it as controls, reruns each exactly as the generator did
(``simulate_periodic``: same seeds, batches of one Lp, HOSM step and order, the config's
dtype), and measures the drift again with series of several orders. A drift that keeps
falling with the order is the measure's; one that settles is the run's.

    python benchmarks/energy_measure_order.py --data data/paper.h5
    python benchmarks/energy_measure_order.py --data data/paper.h5 --orders 8 10 12 14 --controls 4
    python benchmarks/energy_measure_order.py --data data/paper.h5 --orders 14 --worst 8 --controls 0 --set physics.order=6

With ``--set`` the reruns change generator settings (HOSM order, dtype, time step), to tell
which one the drift of the samples that really drift comes from.

The last line printed is ``SUMMARY {json}``.
"""

from __future__ import annotations

import argparse
import collections
import json
import time

import numpy as np
import torch
import yaml


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, help="a file written by pinowave generate (schema 2)")
    parser.add_argument("--threshold", type=float, default=1e-3, help="drift above which a sample is rerun")
    parser.add_argument("--orders", type=int, nargs="+", default=[8, 10, 12, 14])
    parser.add_argument("--controls", type=int, default=4, help="level-0 samples below the threshold, for comparison")
    parser.add_argument("--limit", type=int, default=0, help="rerun at most this many flagged samples (0: all)")
    parser.add_argument("--worst", type=int, default=0, help="rerun only the flagged samples of largest stored drift")
    parser.add_argument(
        "--set", nargs="+", default=[], metavar="KEY=VALUE",
        help="rerun with generator settings changed, e.g. physics.order=6 dtype=float64 physics.dt=0.05",
    )
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()

    from pinowave.data import GenerationConfig, WaveStore
    from pinowave.data.generate import (
        ENERGY_CHECK_INTERVAL,
        ENERGY_SERIES_ORDER,
        energy_drift,
        plan_samples,
        simulate_periodic,
    )

    if args.threads:
        torch.set_num_threads(args.threads)
    store = WaveStore(args.data)
    if store.generator_config is None or store.stabilization_level is None:
        raise SystemExit(f"{args.data}: not a generated file with a stabilisation record")
    settings = json.loads(json.dumps(store.generator_config))
    for assignment in args.set:
        key, _, value = assignment.partition("=")
        *parents, leaf = key.split(".")
        section = settings
        for parent in parents:
            section = section.setdefault(parent, {})
        section[leaf] = yaml.safe_load(value)
    config = GenerationConfig.from_dict(settings)
    planned = {(s.peak_wavelength, s.steepness, s.seed): s for s in plan_samples(config)}
    meta = store.metadata
    level, drift = store.stabilization_level, store.energy_drift
    untouched = np.flatnonzero(level == 0)
    flagged = untouched[drift[untouched] > args.threshold]
    if args.worst:
        flagged = np.sort(flagged[np.argsort(drift[flagged])[::-1][: args.worst]])
    if args.limit:
        flagged = flagged[: args.limit]
    calm = untouched[drift[untouched] <= args.threshold]
    controls = np.random.default_rng(0).choice(calm, min(args.controls, calm.size), replace=False) if calm.size else []
    chosen = sorted(set(flagged.tolist()) | set(np.asarray(controls).tolist()))
    print(
        f"{args.data}: {untouched.size} untouched samples, {flagged.size} with drift > {args.threshold:g} "
        f"(order {ENERGY_SERIES_ORDER}), {len(chosen) - flagged.size} controls; orders {args.orders}"
        + (f"; rerun with {' '.join(args.set)}" if args.set else ""),
        flush=True,
    )
    # batches as the generator forms them: one Lp, HOSM step and order each (physics.batch_key)
    by_batch_key: dict[tuple, list[int]] = collections.defaultdict(list)
    for index in chosen:
        step, order = config.physics.batch_key(float(meta.steepness[index]))
        by_batch_key[(float(meta.peak_wavelength[index]), step or 0.0, order)].append(index)
    grid = config.grid
    stride = max(1, round(ENERGY_CHECK_INTERVAL / grid.dt_out))
    rows = []
    started = time.perf_counter()
    for (wavelength, _, _), indices in sorted(by_batch_key.items()):
        samples = [
            planned[(float(meta.peak_wavelength[i]), float(meta.steepness[i]), int(meta.seed[i]))] for i in indices
        ]
        for start in range(0, len(samples), config.batch_size):
            batch, batch_indices = samples[start : start + config.batch_size], indices[start : start + config.batch_size]
            run = simulate_periodic(config, batch)
            drifts = {
                order: energy_drift(run.eta, run.phis, dx=grid.dx, depth=config.depth, stride=stride, order=order).numpy()
                for order in args.orders
            }
            for row, index in enumerate(batch_indices):
                rows.append(
                    {
                        "index": int(index),
                        "peak_wavelength": float(meta.peak_wavelength[index]),
                        "steepness": float(meta.steepness[index]),
                        "stored_drift": float(drift[index]),
                        "diverged": bool(run.diverged[row]),
                        "drift": {str(order): float(values[row]) for order, values in drifts.items()},
                    }
                )
                cells = "  ".join(f"M={order}: {rows[-1]['drift'][str(order)]:.2e}" for order in args.orders)
                print(
                    f"sample {index:5d}  Lp {wavelength:5.0f}  eps {rows[-1]['steepness']:.2f}  "
                    f"file {rows[-1]['stored_drift']:.2e}  {cells}",
                    flush=True,
                )
    elapsed = time.perf_counter() - started
    highest = str(max(args.orders))
    rerun = [r for r in rows if r["stored_drift"] > args.threshold]
    still_above = [r for r in rerun if r["drift"][highest] > args.threshold]
    print(
        f"{len(rerun)} flagged samples: {len(still_above)} still above {args.threshold:g} with the order-{highest} "
        f"measure; median drift by order: "
        + ", ".join(
            f"M={order}: {np.median([r['drift'][str(order)] for r in rerun]):.2e}" for order in args.orders
        )
        + f" ({elapsed:.0f} s)"
        if rerun
        else f"no flagged samples ({elapsed:.0f} s)"
    )
    summary = {"data": args.data, "threshold": args.threshold, "orders": args.orders, "set": args.set, "rows": rows}
    print("SUMMARY " + json.dumps(summary))


if __name__ == "__main__":
    main()
