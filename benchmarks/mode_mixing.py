"""Channel mixing of the kept Fourier modes: complex ``einsum`` against real block ``bmm``.

``SpectralConv2d`` multiplies each kept mode ``(kx, kt)`` by its own complex
``(width, width)`` matrix. On CPU, PyTorch's complex batched matrix product (what
``torch.einsum("bixt,xtio->boxt", ...)`` lowers to) is several times slower than a real one
of twice the size, most of all in the backward pass, so ``pinowave.models.spectral`` writes
the product as the real block product ``[a, b] @ [[c, d], [-d, c]]``. This script times both
side by side in one process (forward, and forward + backward), checks that they agree, and
prints the ratio; the last line is ``SUMMARY {json}``.

Example (the CPU radar preset: batch 4, width 12, 64 x 64 modes per x side)::

    python benchmarks/mode_mixing.py --batch 4 --width 12 --modes 64 --repeats 5
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from pinowave.models import spectral


def _complex_einsum(spectrum: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    return torch.einsum("bixt,xtio->boxt", spectrum, torch.view_as_complex(weight))


def _real_blocks(spectrum: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    # the real-block path of pinowave's mixing, whatever the width
    limit = spectral.REAL_BLOCK_MAX_WIDTH
    spectral.REAL_BLOCK_MAX_WIDTH = spectrum.shape[1]
    try:
        return spectral._mix_modes(spectrum, weight)
    finally:
        spectral.REAL_BLOCK_MAX_WIDTH = limit


def _best_time(function, repeats: int) -> float:
    function()  # warm-up
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--width", type=int, default=12)
    parser.add_argument("--modes", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    shape = (args.batch, args.width, args.modes, args.modes)
    spectrum = torch.randn(shape, dtype=torch.complex64, requires_grad=True)
    weight = torch.randn(args.modes, args.modes, args.width, args.width, 2, requires_grad=True)
    reference = _complex_einsum(spectrum, weight)
    difference = (reference - _real_blocks(spectrum, weight)).abs().max() / reference.abs().max()

    results = {}
    for name, mix in (("complex_einsum", _complex_einsum), ("real_block_bmm", _real_blocks)):
        def forward(mix=mix):
            with torch.no_grad():
                mix(spectrum, weight)

        def forward_backward(mix=mix):
            spectrum.grad = weight.grad = None
            mix(spectrum, weight).real.sum().backward()

        results[name] = {
            "forward_s": _best_time(forward, args.repeats),
            "forward_backward_s": _best_time(forward_backward, args.repeats),
        }
        print(f"{name:>15}: forward {results[name]['forward_s'] * 1e3:8.2f} ms, "
              f"forward + backward {results[name]['forward_backward_s'] * 1e3:8.2f} ms")
    speedup = {
        key: results["complex_einsum"][key] / results["real_block_bmm"][key]
        for key in ("forward_s", "forward_backward_s")
    }
    print(f"speed-up of the real block product: forward {speedup['forward_s']:.2f}x, "
          f"forward + backward {speedup['forward_backward_s']:.2f}x (max relative difference {difference:.1e})")
    print("SUMMARY " + json.dumps({"args": vars(args), "results": results, "speedup": speedup,
                                    "max_relative_difference": float(difference.detach())}))


if __name__ == "__main__":
    main()
