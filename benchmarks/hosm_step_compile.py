"""Does ``torch.compile`` speed up one HOSM time step? (the forecast's latency, docs/forecast.md)

Times one Lawson RK4 step of the M = 4 solver on the quickstart forecast grid (244 points
padded to 488, modes up to twice the network's largest wavenumber, float64, batch 1), eager
against ``torch.compile``, in the same process. It reaches into ``pinowave.physics.hosm``'s
private step function, because that is the unit the compiler would have to fuse.

    python benchmarks/hosm_step_compile.py --threads 1

The last line printed is ``SUMMARY {json}``.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from pinowave.physics import hosm, linear_sea_state

    nx, dx, depth, step = 488, 2000.0 / 256, 500.0, 0.4
    eta, phis = linear_sea_state(150.0, 0.07, nx=nx, dx=dx, depth=depth, seed=0)
    max_wavenumber = 2 * 2 * math.pi * 64 / ((244 + 12) * dx)
    operator = hosm._ZakharovSpectralOperator(
        nx, dx, depth, 4, "consistent", torch.float64, torch.device("cpu"), max_wavenumber=max_wavenumber
    )
    state = operator.to_state(eta[None], phis[None])
    half, full = operator.propagator(0.5 * step), operator.propagator(step)

    def per_step_ms(step_function) -> tuple[float, torch.Tensor]:
        evolved = state.clone()
        for _ in range(5):
            evolved = step_function(operator, evolved, 0.0, step, half, full, 0.0)
        started = time.perf_counter()
        for _ in range(args.steps):
            evolved = step_function(operator, evolved, 0.0, step, half, full, 0.0)
        return (time.perf_counter() - started) / args.steps * 1e3, evolved

    eager_ms, eager_state = per_step_ms(hosm._lawson_rk4_step)
    started = time.perf_counter()
    compiled = torch.compile(hosm._lawson_rk4_step, dynamic=False)
    per_step_ms(compiled)  # compiles
    compile_s = time.perf_counter() - started
    compiled_ms, compiled_state = per_step_ms(compiled)
    summary = {
        "eager_ms_per_step": eager_ms,
        "compiled_ms_per_step": compiled_ms,
        "compiled_over_eager": compiled_ms / eager_ms,
        "compile_s": compile_s,
        "max_state_difference": float((compiled_state - eager_state).abs().max()),
        "threads": args.threads,
    }
    print(f"eager {eager_ms:.2f} ms/step, compiled {compiled_ms:.2f} ms/step, compile {compile_s:.0f} s")
    print("SUMMARY " + json.dumps(summary))


if __name__ == "__main__":
    main()
