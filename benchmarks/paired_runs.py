"""Two training runs compared sample by sample on the test set (their ``test/per_sample.csv``).

A difference of a few thousandths in the mean test SSP is only a finding when it holds
sample by sample; this prints the paired mean difference (B - A) with its standard error,
how many samples B improves, the difference per steepness, and each run's amplitude factor
(median, 10th-90th percentile) where the table has one::

    python benchmarks/paired_runs.py 91d4cb37178d445085c489a055292133 ba580aa2985645d5bf817344c5780a2c

Runs are MLflow run ids; their tables are read from ``mlruns/*/<run id>/artifacts/test/``
(``--root`` for another artifact root), or give the CSV paths themselves.
"""

from __future__ import annotations

import argparse
import csv
import glob
from pathlib import Path

import numpy as np


def per_sample_table(run: str, root: str) -> dict[str, np.ndarray]:
    path = Path(run)
    if not path.is_file():
        matches = glob.glob(f"{root}/*/{run}/artifacts/test/per_sample.csv")
        if not matches:
            raise SystemExit(f"{run}: no {root}/*/{run}/artifacts/test/per_sample.csv")
        path = Path(matches[0])
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    return {name: np.array([float(row[name]) for row in rows]) for name in rows[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_a", help="MLflow run id or per_sample.csv of the reference run")
    parser.add_argument("run_b", help="MLflow run id or per_sample.csv of the run compared with it")
    parser.add_argument("--metric", default="ssp_eta", help="per-sample column to compare (ssp_eta, ssp_phis)")
    parser.add_argument("--root", default="mlruns", help="MLflow artifact root")
    args = parser.parse_args()

    a, b = per_sample_table(args.run_a, args.root), per_sample_table(args.run_b, args.root)
    order_a, order_b = np.argsort(a["sample"]), np.argsort(b["sample"])
    if not np.array_equal(a["sample"][order_a], b["sample"][order_b]):
        raise SystemExit("the two runs were tested on different samples")
    a = {name: values[order_a] for name, values in a.items()}
    b = {name: values[order_b] for name, values in b.items()}
    difference = b[args.metric] - a[args.metric]
    n = difference.size
    print(
        f"{args.metric}: A {a[args.metric].mean():.4f}, B {b[args.metric].mean():.4f}; B - A paired over {n} samples: "
        f"{difference.mean():+.4f} +- {difference.std(ddof=1) / np.sqrt(n):.4f} (standard error), "
        f"B better on {int((difference < 0).sum())} of {n}"
    )
    print("by steepness: " + ", ".join(
        f"{eps:.2f}: {difference[np.isclose(a['steepness'], eps)].mean():+.4f}" for eps in np.unique(a["steepness"])
    ))
    for label, table in (("A", a), ("B", b)):
        if "amplitude_factor" in table:
            factor = table["amplitude_factor"]
            p10, p50, p90 = np.nanpercentile(factor, [10, 50, 90])
            print(f"amplitude factor {label}: mean {np.nanmean(factor):.3f}, median {p50:.3f}, 10th-90th percentile {p10:.3f}-{p90:.3f}")


if __name__ == "__main__":
    main()
