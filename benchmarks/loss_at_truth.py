"""How hard a trained model's loss pulls away from the truth: the loss terms along the straight
line from the model's reconstruction to the true field, on test samples.

The paper's loss derives Phi^s from eta by linear theory. A nonlinear sea does not satisfy its
free-surface conditions that way, so the truth need not be a minimiser of the loss. This script
evaluates the terms of the checkpoint's own loss at

    eta(s) = eta_model + s (eta_true - eta_model),   s = 0 (the model) ... 1 (the truth),

with the checkpoint's choice of Phi^s (for ``surface_potential: linear`` the linear potential of
eta(s); otherwise the network's Phi^s moved along the same line to the true Phi^s). It prints
the unweighted terms at each s, the weighted loss of the model and of the truth, and for each
term the weight below which the truth would have the lower loss (the other weights as
configured; ``-`` where no weight of that term makes it so)::

    python benchmarks/loss_at_truth.py checkpoints/RUN/best-026.ckpt --batches 6

The terms are those of training (central region, per-sample normalisation by the sensor
variance); the data module is built with the strides and case the model was trained on (its
checkpoint's layout).
"""

from __future__ import annotations

import argparse

import torch

from pinowave.data.datamodule import WaveDataModule
from pinowave.training.module import load_checkpoint

TERMS = ("sensor", "kinematic", "dynamic", "regularization")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", help="a Lightning checkpoint written by pinowave fit")
    parser.add_argument("--path", default="data/paper.h5", help="the dataset (default: %(default)s)")
    parser.add_argument("--batch_size", type=int, default=8)
    parser.add_argument("--batches", type=int, default=6, help="test batches to average over")
    parser.add_argument("--steps", type=int, default=4, help="intervals of s between the model and the truth")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    module, layout = load_checkpoint(args.checkpoint)
    reconstructor = module.reconstructor
    data = WaveDataModule(
        args.path,
        case=layout["case"],
        batch_size=args.batch_size,
        x_stride=int(layout.get("x_stride", 1)),
        t_stride=int(layout.get("t_stride", 1)),
    )
    data.check_layout(layout, what=f"the model {args.checkpoint}")
    data.setup("test")
    positions = [step / args.steps for step in range(args.steps + 1)]
    sums = {s: dict.fromkeys(TERMS, 0.0) for s in positions}
    n_batches = 0
    with torch.no_grad():
        for batch in data.test_dataloader():
            if n_batches == args.batches:
                break
            if "eta" not in batch:
                raise SystemExit(f"{args.path}: no ground truth (eta, phis) to compare with")
            eta_model, phis_model = reconstructor.fields(batch["input"])
            for s in positions:
                eta = eta_model + s * (batch["eta"] - eta_model)
                if reconstructor.surface_potential == "linear":
                    phis = reconstructor.linear_potential(eta)
                else:
                    phis = phis_model + s * (batch["phis"] - phis_model)
                terms = module._loss_terms(eta, phis, batch)
                for name in TERMS:
                    sums[s][name] += float(terms[name])
            n_batches += 1
    means = {s: {name: total / n_batches for name, total in row.items()} for s, row in sums.items()}
    weights = module.loss_fn.weights

    print(f"{args.checkpoint}: {n_batches} test batches of {args.batch_size}, Phi^s {reconstructor.surface_potential}")
    print("s      " + "  ".join(f"{name:>14}" for name in TERMS) + "  weighted loss")
    for s, row in means.items():
        weighted = sum(weights[name] * row[name] for name in TERMS)
        print(f"{s:<6.2f} " + "  ".join(f"{row[name]:14.5f}" for name in TERMS) + f"  {weighted:13.5f}")
    model, truth = means[positions[0]], means[positions[-1]]
    print("weight below which the truth has the lower loss (configured weight):")
    for name in TERMS:
        others = sum(weights[other] * (model[other] - truth[other]) for other in TERMS if other != name)
        rise = truth[name] - model[name]
        if rise > 0:
            threshold = f"{max(others, 0.0) / rise:.4f}" if others > 0 else "-"
            print(f"  {name:<15} < {threshold}  ({weights[name]:g})")
        else:
            print(f"  {name:<15} any: the term is lower at the truth ({weights[name]:g})")


if __name__ == "__main__":
    main()
