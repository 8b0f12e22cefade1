"""Time one PINOModule training step (forward, loss, backward, AdamW) per sample.

Sizes a training config for a machine before spending hours on it, e.g. ``conf/cpu_buoy.yaml``
(the paper grid with its time axis subsampled to dt = 0.4 s)::

    python benchmarks/training_step.py --nx 500 --nt 250 --layers 2 --modes 24 --width 12 --batch 4
    python benchmarks/training_step.py --nx 244 --nt 244 --layers 2 --modes 16 --width 8     # quickstart
    python benchmarks/training_step.py --modes 64 --time_padding 12 6 --rounds 3   # FFT lengths 262 and 256 side by side
    python benchmarks/training_step.py --nx 500 --nt 125 --layers 5 --modes 128 --width 12 --time_padding 3 --rounds 3 \
        --variant time_modes=32 --variant modes=192,counter_modes=32,time_modes=40   # two mode layouts side by side

Prints seconds per sample (the fastest of ``--repeats`` calls, as timeit does, since on a shared
machine slower calls measure the neighbours) for the network alone, the loss alone, the whole
step and a validation step, and the resulting epoch time for a number of train and val samples. Inputs are random
(the cost does not depend on the values).
"""

from __future__ import annotations

import argparse
import time

import torch
import yaml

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
    parser.add_argument(
        "--time_padding", type=int, nargs="+", default=[None],
        help="t-axis paddings to time side by side (default: --padding), e.g. 12 6",
    )
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--variant", action="append", default=None, metavar="KEY=VALUE[,KEY=VALUE]",
        help="PINOModule settings over the others, timed side by side (repeat it; replaces the --time_padding list, "
        "whose first value then applies to all)",
    )
    parser.add_argument("--rounds", type=int, default=1, help="interleaved rounds over the variants")
    parser.add_argument("--train_samples", type=int, default=634)
    parser.add_argument("--val_samples", type=int, default=211)
    args = parser.parse_args()

    measurements = torch.randn(args.batch, 5, args.nt)
    calibration = 0.5 * torch.randn(args.batch, 5, args.nt)
    sensors = buoy_indices(args.nx, 5)
    base = dict(
        nx=args.nx, nt=args.nt, dx=args.dx, dt=args.dt, layers=args.layers, modes=args.modes,
        width=args.width, padding=args.padding,
    )
    if args.variant:
        variants = {text: {**base, "time_padding": args.time_padding[0], **parse_settings(text)} for text in args.variant}
    else:
        variants = {f"time_padding={p}": {**base, "time_padding": p} for p in args.time_padding}
    results: dict[str, list[tuple[float, float, float, float]]] = {name: [] for name in variants}
    modules = {}
    for name, settings in variants.items():
        torch.manual_seed(0)
        modules[name] = PINOModule(**settings)
    # Rounds interleave the variants, so that a noisy neighbour slows all of them alike.
    for _ in range(args.rounds):
        for name, module in modules.items():
            results[name].append(time_module(module, measurements, calibration, sensors, args))

    first = None
    for name, rounds in results.items():
        module = modules[name]
        t_network, t_loss, t_step, t_eval = (min(values) for values in zip(*rounds, strict=True))
        first = t_step if first is None else first
        epoch = t_step * args.train_samples + t_eval * args.val_samples
        network = module.reconstructor.network
        print(
            f"{name}: grid {args.nx} x {args.nt} padded to {args.nx + network.padding} x {args.nt + network.time_padding}, "
            f"layers {network.layers}, modes {network.modes} (towards -x {network.counter_modes or network.modes}, "
            f"t {network.time_modes or network.modes}), width {network.width}, "
            f"{module.n_weights:,} weights, batch {args.batch}, {torch.get_num_threads()} threads"
        )
        print(f"  network fwd+bwd {t_network:.3f} s/sample, loss fwd+bwd {t_loss:.3f} s/sample")
        print(
            f"  training step {t_step:.3f} s/sample ({t_step / first:.2f} x the first), "
            f"validation {t_eval:.3f} s/sample"
        )
        print(f"  epoch of {args.train_samples} train + {args.val_samples} val samples: {epoch / 60:.1f} min")


def parse_settings(text: str) -> dict[str, object]:
    """``"modes=192,counter_modes=32"`` -> ``{"modes": 192, "counter_modes": 32}``: values are read
    as YAML reads them (numbers, ``null``, words)."""
    settings = {}
    for item in text.split(","):
        key, _, value = item.partition("=")
        if not key.strip() or not value.strip():
            raise SystemExit(f"--variant {text!r}: expected KEY=VALUE[,KEY=VALUE], got {item!r}")
        settings[key.strip()] = yaml.safe_load(value)
    return settings


def time_module(module, measurements, calibration, sensors, args) -> tuple[float, float, float, float]:
    """Seconds per sample of the network, the loss, a training step and a validation step."""
    optimizer = torch.optim.AdamW(module.parameters(), lr=1e-3)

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

    return tuple(per_sample(function, args.batch, args.repeats) for function in (network, loss, step, evaluate))

if __name__ == "__main__":
    main()
