"""Time one training step and inference of the PINO, side by side with neuraloperator's FNO.

Both models get the same width, layers, padded grid and set of Fourier frequencies: ours keeps
x-wavenumbers ``[:m]`` and ``[-m:]`` and t-frequencies ``[:m]``; neuraloperator keeps
``n_modes // 2`` frequencies on each side of an FFT axis and ``n_modes // 2 + 1`` of an rfft
axis, so it is built with ``n_modes = (2 m, 2 m - 2)``. Its configuration is the closest one
to the paper's layer (linear lifting, linear 1x1 skip, no channel MLP, no norm, no positional
embedding, projection width 128, zero padding split over both ends to the same padded grid);
its projection is ``w -> 128 -> 1`` with a GELU between, ours is ``w -> 128 -> 32 -> 1`` linear.
It receives a random field ``(batch, 1, nx, nt)``; ours the sparse measurements of its case.
Both outputs get the same loss: ``pinowave.training.loss.PINOLoss`` (``--loss pino``) or the
MSE against a random field (``--loss mse``).

A step is ``zero_grad, forward, loss, backward, AdamW step``; inference is a forward pass in
``torch.inference_mode`` divided by the batch size. The runs of the two models alternate, and
the median and the minimum of ``--repeats`` timed runs (after one warm-up) are reported; on a
shared machine the minimum is the steadier estimate. The last line printed is
``SUMMARY {json}``.

Example (the paper's case A, heavy on a small CPU)::

    python benchmarks/pino_step.py --case buoy --layers 3 --modes 128 --width 32 --batch 8 \
        --nx 500 --nt 500 --repeats 2

Needs ``neuraloperator`` for the comparison (``--peer none`` times ours alone; ``--peer
compiled`` times ours against itself under ``torch.compile``, network and loss, whose
compilation is the warm-up run).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import statistics
import sys
import time
from collections.abc import Callable

import torch
from torch import nn

from pinowave.models import PINO, count_weights
from pinowave.sensors import buoy_indices

# the paper's grid: a 2000 m periodic HOSM domain of 512 points saved on 500, 0.2 s steps
DX = 2000.0 / 512
DT = 0.2
DEPTH = 500.0
PROJECTION_WIDTH = 128
# default sizes of the network, the batch and the grid (--name): the paper's case A
SIZES = {"layers": 3, "modes": 128, "width": 32, "padding": 12, "batch": 8, "nx": 500, "nt": 500}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--case", choices=["buoy", "radar"], default="buoy")
    parser.add_argument(
        "--n-sensors", type=int, default=None, help="default: 5 buoys or 50 snapshots"
    )
    for name, default in SIZES.items():
        parser.add_argument(f"--{name}", type=int, default=default)
    parser.add_argument("--time-modes", type=int, default=None, help="t frequencies kept (default: --modes)")
    parser.add_argument("--time-padding", type=int, default=None, help="t padding (default: --padding)")
    parser.add_argument(
        "--repeats", type=int, default=3, help="timed runs after one warm-up"
    )
    parser.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, ...")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument(
        "--loss",
        choices=["auto", "pino", "mse"],
        default="auto",
        help="auto: PINOLoss when importable, else MSE",
    )
    parser.add_argument(
        "--peer",
        choices=["neuralop", "compiled", "none"],
        default="neuralop",
        help="compiled: ours under torch.compile (network and loss), same weights",
    )
    parser.add_argument(
        "--skip-training", action="store_true", help="time inference only"
    )
    parser.add_argument(
        "--fused-adamw",
        action="store_true",
        help="AdamW(fused=True) for pinowave (neuraloperator's complex weights cannot)",
    )
    args = parser.parse_args(argv)
    if args.n_sensors is None:
        args.n_sensors = 5 if args.case == "buoy" else 50
    if args.repeats < 1 or args.batch < 1:
        parser.error("--repeats and --batch must be >= 1")
    if args.dtype != "float32" and args.peer == "neuralop":
        parser.error(
            "neuraloperator's spectral layers compute in complex64: use --dtype float32 or --peer none"
        )
    if (args.time_modes is not None or args.time_padding is not None) and args.peer == "neuralop":
        parser.error("--time-modes and --time-padding have no neuraloperator twin: use --peer compiled or none")
    if args.padding % 2 and args.peer == "neuralop":
        parser.error(
            "--padding must be even to split it over both ends for neuraloperator"
        )
    return args


def build_neuralop_fno(args: argparse.Namespace, device: torch.device) -> nn.Module:
    """neuraloperator's FNO with the frequency set, width and padded grid of our PINO."""
    try:
        from neuralop.models import FNO
    except ImportError:
        sys.exit(
            "neuraloperator is not installed: pip install 'neuraloperator==2.0.0' or pass --peer none"
        )
    half_padding = args.padding // 2
    model = FNO(
        n_modes=(2 * args.modes, 2 * args.modes - 2),
        in_channels=1,
        out_channels=1,
        hidden_channels=args.width,
        n_layers=args.layers,
        lifting_channel_ratio=0,  # a single linear lifting 1 -> width, like P
        projection_channel_ratio=PROJECTION_WIDTH / args.width,
        positional_embedding=None,
        use_channel_mlp=False,
        fno_skip="linear",
        norm=None,
        domain_padding=[half_padding / args.nx, half_padding / args.nt],
    )
    # device only: Module.to(dtype) would turn its complex weights real
    return model.to(device=device)


def build_loss(
    args, device, dtype
) -> tuple[str, Callable[[torch.Tensor, dict], torch.Tensor]]:
    """The loss applied to both outputs ``(batch, nx, nt)``, and its name."""
    choice = args.loss
    if choice in ("auto", "pino"):
        try:
            from pinowave.training.loss import PINOLoss
        except ImportError as error:
            if choice == "pino":
                sys.exit(
                    f"--loss pino: cannot import pinowave.training.loss.PINOLoss ({error})"
                )
            choice = "mse"
        else:
            loss_fn = PINOLoss(dx=DX, dt=DT, depth=DEPTH).to(device)
            return "PINOLoss", lambda eta, batch: loss_fn(
                eta, batch["eta_cal"], batch["sensor_indices"]
            )["loss"]
    return "MSE", lambda eta, batch: torch.mean((eta - batch["target"]) ** 2)


def synthetic_batch(args, device, dtype) -> dict[str, torch.Tensor]:
    """Random inputs of the right shapes; timing does not depend on their values."""
    generator = torch.Generator().manual_seed(0)

    def randn(*shape):
        return torch.randn(*shape, generator=generator, dtype=dtype).to(device)

    if args.case == "buoy":
        measurements = randn(args.batch, args.n_sensors, args.nt)
        sensor_indices = buoy_indices(args.nx, args.n_sensors)
        eta_cal = (
            measurements  # the buoys are the input and the sensor data of the loss
        )
    else:
        measurements = randn(args.batch, args.nx, args.n_sensors)
        five_buoys = buoy_indices(args.nx, 5)
        sensor_indices = five_buoys[
            2:3
        ]  # the calibration buoy: the middle one (FACTS.md)
        eta_cal = randn(args.batch, 1, args.nt)
    return {
        "measurements": measurements,
        "field": randn(args.batch, 1, args.nx, args.nt),
        "eta_cal": eta_cal,
        "sensor_indices": sensor_indices.to(device),
        "target": randn(args.batch, args.nx, args.nt),
    }


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def make_contender(
    model: nn.Module,
    predict: Callable[[], torch.Tensor],
    loss,
    batch,
    device,
    fused=False,
):
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, fused=fused or None)

    def train_step() -> float:
        synchronize(device)
        start = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        loss(predict(), batch).backward()
        optimizer.step()
        synchronize(device)
        return time.perf_counter() - start

    def infer() -> float:
        with torch.inference_mode():
            synchronize(device)
            start = time.perf_counter()
            predict()
            synchronize(device)
            return time.perf_counter() - start

    return model, train_step, infer


def alternate(
    timers: dict[str, Callable[[], float]], repeats: int
) -> dict[str, list[float]]:
    """One warm-up run each, then ``repeats`` timed runs, interleaved so that load changes of a
    shared machine hit both contenders alike."""
    for timer in timers.values():
        timer()
    samples = {name: [] for name in timers}
    for _ in range(repeats):
        for name, timer in timers.items():
            samples[name].append(timer())
    return samples


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    device = torch.device(args.device)
    dtype = getattr(torch, args.dtype)
    torch.manual_seed(0)
    batch = synthetic_batch(args, device, dtype)
    loss_name, loss = build_loss(args, device, dtype)

    ours = PINO(
        args.case,
        args.n_sensors,
        args.nx,
        args.nt,
        args.layers,
        args.modes,
        args.width,
        args.padding,
        time_modes=args.time_modes,
        time_padding=args.time_padding,
        device=device,
        dtype=dtype,
    )
    # ours, eager, and with --peer compiled the same weights under torch.compile
    versions = {"pinowave": (ours, ours, loss)}
    if args.peer == "compiled":
        twin = copy.deepcopy(ours)
        versions["compiled"] = (twin, torch.compile(twin), torch.compile(loss))
    contenders = {
        name: make_contender(
            model, lambda network=network: network(batch["measurements"]), step_loss, batch, device,
            fused=args.fused_adamw,
        )
        for name, (model, network, step_loss) in versions.items()
    }
    if args.peer == "neuralop":
        fno = build_neuralop_fno(args, device)
        contenders["neuralop"] = make_contender(
            fno, lambda: fno(batch["field"]).squeeze(1), loss, batch, device
        )

    print(
        f"device={device} ({torch.cuda.get_device_name(device) if device.type == 'cuda' else 'cpu'}), "
        f"torch {torch.__version__}, threads={torch.get_num_threads()}, dtype={args.dtype}, loss={loss_name}"
    )
    print(
        f"case={args.case} n_sensors={args.n_sensors} layers={args.layers} modes={args.modes} "
        f"width={args.width} padding={args.padding} batch={args.batch} grid={args.nx}x{args.nt}"
    )
    for name, (model, _, _) in contenders.items():
        print(f"  {name:9s} weights={count_weights(model):,}")

    summary = {
        "device": str(device),
        "case": args.case,
        "layers": args.layers,
        "modes": args.modes,
        "width": args.width,
        "batch": args.batch,
        "nx": args.nx,
        "nt": args.nt,
        "dtype": args.dtype,
        "loss": loss_name,
        "time_modes": args.time_modes,
        "time_padding": args.time_padding,
        "repeats": args.repeats,
        "fused_adamw": args.fused_adamw,
    }
    if not args.skip_training:
        step = alternate({name: c[1] for name, c in contenders.items()}, args.repeats)
        for name, times in step.items():
            summary[f"{name}_step_s"] = statistics.median(times)
            summary[f"{name}_step_min_s"] = min(times)
            print(
                f"  {name:9s} train step  median {statistics.median(times):8.3f} s   runs [s] {_fmt(times)}"
            )
    for model, _, _ in contenders.values():
        model.eval()
    infer = alternate({name: c[2] for name, c in contenders.items()}, args.repeats)
    for name, times in infer.items():
        per_sample_ms = 1e3 * statistics.median(times) / args.batch
        summary[f"{name}_infer_ms_per_sample"] = per_sample_ms
        summary[f"{name}_infer_min_ms_per_sample"] = 1e3 * min(times) / args.batch
        print(
            f"  {name:9s} inference   median {per_sample_ms:8.3f} ms/sample   runs [s/batch] {_fmt(times)}"
        )
    peer = next((name for name in contenders if name != "pinowave"), None)
    if peer is not None:
        if not args.skip_training:
            summary["step_ratio"] = summary["pinowave_step_s"] / summary[f"{peer}_step_s"]
            summary["step_min_ratio"] = summary["pinowave_step_min_s"] / summary[f"{peer}_step_min_s"]
        summary["infer_ratio"] = summary["pinowave_infer_ms_per_sample"] / summary[f"{peer}_infer_ms_per_sample"]
        summary["infer_min_ratio"] = (
            summary["pinowave_infer_min_ms_per_sample"] / summary[f"{peer}_infer_min_ms_per_sample"]
        )
        ratios = ("step_ratio", "step_min_ratio", "infer_ratio", "infer_min_ratio")
        print(
            f"  ratio pinowave/{peer} (median, min): "
            + ", ".join(f"{key}={summary[key]:.3f}" for key in ratios if key in summary)
        )
    print(
        "SUMMARY "
        + json.dumps(
            {
                k: (round(v, 6) if isinstance(v, float) and math.isfinite(v) else v)
                for k, v in summary.items()
            }
        )
    )
    return summary


def _fmt(times: list[float]) -> str:
    return " ".join(f"{t:.3f}" for t in times)


if __name__ == "__main__":
    main()
