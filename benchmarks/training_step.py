"""Time one PINOModule training step (forward, loss, backward, AdamW) per sample.

Sizes a training config for a machine before spending hours on it, e.g. ``conf/cpu_buoy.yaml``
(the paper grid with its time axis subsampled to dt = 0.4 s)::

    python benchmarks/training_step.py --nx 500 --nt 250 --layers 2 --modes 24 --width 12 --batch 4
    python benchmarks/training_step.py --nx 244 --nt 244 --layers 2 --modes 16 --width 8     # quickstart

Prints seconds per sample (the fastest of ``--repeats`` calls, as timeit does, since on a shared
machine slower calls measure the neighbours) for the network alone, the loss alone, the whole
step and a validation step, and the resulting epoch time for a number of train and val samples. Inputs are random
(the cost does not depend on the values).
"""

from __future__ import annotations

import argparse
import time

import torch

from pinowave.sensors import buoy_indices
from pinowave.training.module import PINOModule


def per_sample(function, batch: int, repeats: int) -> float:
    """Fastest of ``repeats`` calls, per sample: on a shared machine the others measure the neighbours."""
    function()  # warm-up: allocations, FFT plans
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return min(times) / batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--nx", type=int, default=500)
    parser.add_argument("--nt", type=int, default=250)
    parser.add_argument("--dx", type=float, default=2000.0 / 512)
    parser.add_argument("--dt", type=float, default=0.4)
    parser.add_argument("--layers", type=int, default=2)
    parser.add_argument("--modes", type=int, default=24)
    parser.add_argument("--width", type=int, default=12)
    parser.add_argument("--padding", type=int, default=12)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--train_samples", type=int, default=634)
    parser.add_argument("--val_samples", type=int, default=211)
    args = parser.parse_args()

    torch.manual_seed(0)
    module = PINOModule(
        nx=args.nx, nt=args.nt, dx=args.dx, dt=args.dt,
        layers=args.layers, modes=args.modes, width=args.width, padding=args.padding,
    )
    optimizer = torch.optim.AdamW(module.parameters(), lr=1e-3)
    measurements = torch.randn(args.batch, 5, args.nt)
    calibration = 0.5 * torch.randn(args.batch, 5, args.nt)
    sensors = buoy_indices(args.nx, 5)

    def network() -> None:
        module(measurements).sum().backward()

    def loss() -> None:
        eta = torch.randn(args.batch, args.nx, args.nt, requires_grad=True)
        module.loss_fn(eta, calibration, sensors)["loss"].backward()

    def step() -> None:
        optimizer.zero_grad()
        module.loss_fn(module(measurements), calibration, sensors)["loss"].backward()
        optimizer.step()

    def evaluate() -> None:
        with torch.no_grad():
            module.loss_fn(module(measurements), calibration, sensors)

    t_network, t_loss = per_sample(network, args.batch, args.repeats), per_sample(loss, args.batch, args.repeats)
    t_step, t_eval = per_sample(step, args.batch, args.repeats), per_sample(evaluate, args.batch, args.repeats)
    epoch = t_step * args.train_samples + t_eval * args.val_samples
    print(
        f"grid {args.nx} x {args.nt}, layers {args.layers}, modes {args.modes}, width {args.width}, "
        f"{module.n_weights:,} weights, batch {args.batch}, {torch.get_num_threads()} threads"
    )
    print(f"  network fwd+bwd {t_network:.3f} s/sample, loss fwd+bwd {t_loss:.3f} s/sample")
    print(f"  training step {t_step:.3f} s/sample, validation {t_eval:.3f} s/sample")
    print(f"  epoch of {args.train_samples} train + {args.val_samples} val samples: {epoch / 60:.1f} min")


if __name__ == "__main__":
    main()
