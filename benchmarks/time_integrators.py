"""Would a multistep integrator make the generator cheaper? Lawson RK4 against IF-AB4 and IF-ABM4.

The generator's HOSM step is the integrating-factor ("Lawson") RK4: four right-hand sides per
step, and the right-hand side is what the generator's time goes to (docs/physics.md,
"Performance"). Integrating-factor Adams-Bashforth 4 needs one right-hand side per step and
Adams-Bashforth-Moulton 4 (predict, evaluate, correct, evaluate) two, both on v = L(-t) u
like the Lawson step, started with three Lawson RK4 steps. This script runs one sea of the
paper grid (random seeds, the generator's initial sea, relaxation of 20 Tp with the ramp,
then record and future every 0.2 s, all modes) with each method and step in float32, and
prints the SSP of eta below 5 k_p against a float64 Lawson RK4 run at 0.05 s, over the 100 s
record and the 100 s future, with the number of right-hand sides and the wall time, side by
side in this process.

    python benchmarks/time_integrators.py --lp 150 --eps 0.05 --order 4 --samples 4 \\
        --runs rk4:0.2 ab4:0.2 abm4:0.2 ab4:0.05 abm4:0.1

Equal cost means equal right-hand sides: RK4 at 0.2 s, ABM4 at 0.1 s and AB4 at 0.05 s.
"""

from __future__ import annotations

import argparse
import math
import time

import torch
from hosm_step_fidelity import band_limited  # benchmarks/ is on the path of a script run from it

from pinowave.data.generate import peak_period
from pinowave.metrics import ssp
from pinowave.physics.hosm import _lawson_rk4_step, _ramp, _ZakharovSpectralOperator
from pinowave.physics.spectrum import linear_sea_state

ADAMS_BASHFORTH = (55 / 24, -59 / 24, 37 / 24, -9 / 24)  # f_n, f_(n-1), f_(n-2), f_(n-3)
ADAMS_MOULTON = (9 / 24, 19 / 24, -5 / 24, 1 / 24)  # f_(n+1), f_n, f_(n-1), f_(n-2)
NX, LENGTH, DEPTH, DT_OUT, N_OUT = 512, 2000.0, 500.0, 0.2, 1000


def integrate(method: str, step: float, dtype: torch.dtype, eta0, phis0, lp: float, order: int):
    """Eta ``(b, nx, N_OUT)`` at the record's and future's output times, the right-hand sides used, seconds."""
    operator = _ZakharovSpectralOperator(NX, LENGTH / NX, DEPTH, order, "consistent", dtype, torch.device("cpu"))
    tp = peak_period(lp, DEPTH)
    ramp_time, relaxation = 5 * tp, 20 * tp
    state = operator.to_state(eta0.to(dtype), phis0.to(dtype))
    eta = torch.empty(eta0.shape[0], NX, N_OUT, dtype=dtype)
    evaluations = 0

    def nonlinear(u: torch.Tensor, t: float) -> torch.Tensor:
        nonlocal evaluations
        evaluations += 1
        return operator.nonlinear_rhs(u, _ramp(t, ramp_time))

    def segment(state: torch.Tensor, t: float, h: float, n_steps: int, save_every: int | None, first: int):
        nonlocal evaluations
        half, full = operator.propagator(0.5 * h), operator.propagator(h)
        shifts = [operator.propagator(j * h) for j in range(1, 5)]
        history: list[torch.Tensor] = []  # N(u_n), N(u_(n-1)), ... newest first
        for index in range(n_steps):
            if method == "rk4" or len(history) < 3:
                if method != "rk4":  # the start of a multistep run: keep N(u_n) for later steps
                    history.insert(0, nonlinear(state, t))
                evaluations += 4
                state = _lawson_rk4_step(operator, state, t, h, half, full, ramp_time)
            else:
                history = [nonlinear(state, t)] + history[:3]
                predicted = operator.propagate(state, full)
                for weight, value, shift in zip(ADAMS_BASHFORTH, history, shifts):
                    predicted.add_(operator.propagate(value, shift), alpha=h * weight)
                if method == "abm4":
                    corrected = operator.propagate(state, full)
                    corrected.add_(nonlinear(predicted, t + h), alpha=h * ADAMS_MOULTON[0])
                    for weight, value, shift in zip(ADAMS_MOULTON[1:], history, shifts):
                        corrected.add_(operator.propagate(value, shift), alpha=h * weight)
                    predicted = corrected
                state = predicted
            t += h
            if save_every and (index + 1) % save_every == 0:
                eta[..., first + (index + 1) // save_every] = operator.to_fields(state)[..., 0, :]
        return state, t

    started = time.perf_counter()
    n_relax = math.ceil(relaxation / step - 1e-9)
    state, t = segment(state, 0.0, relaxation / n_relax, n_relax, None, 0)
    eta[..., 0] = operator.to_fields(state)[..., 0, :]
    per_output = round(DT_OUT / step)
    segment(state, t, DT_OUT / per_output, per_output * (N_OUT - 1), per_output, 0)
    return eta, evaluations, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lp", type=float, default=150.0, help="peak wavelength [m]")
    parser.add_argument("--eps", type=float, default=0.05, help="steepness k_p Hs / 2")
    parser.add_argument("--order", type=int, default=4, help="HOSM order M")
    parser.add_argument("--samples", type=int, default=4, help="random seeds, one batch")
    parser.add_argument("--runs", nargs="+", default=["rk4:0.2", "ab4:0.2", "abm4:0.2", "ab4:0.05", "abm4:0.1"])
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    seas = [
        linear_sea_state(args.lp, args.eps, nx=NX, dx=LENGTH / NX, depth=DEPTH, seed=1000 + seed)
        for seed in range(args.samples)
    ]
    eta0 = torch.stack([eta for eta, _ in seas]).double()
    phis0 = torch.stack([phis for _, phis in seas]).double()
    cutoff = 5 * 2 * math.pi / args.lp
    reference, _, seconds = integrate("rk4", 0.05, torch.float64, eta0, phis0, args.lp, args.order)
    reference = band_limited(reference.double(), LENGTH / NX, [cutoff])[0]
    print(
        f"Lp {args.lp:g} m, eps {args.eps:g}, M = {args.order}, {args.samples} samples; "
        f"reference: RK4 at 0.05 s, float64 ({seconds:.0f} s)"
    )
    print("method  step [s]  right-hand sides  wall [s]  SSP below 5 k_p: record max (median) / future max")
    half = N_OUT // 2
    for run in args.runs:
        method, step = run.split(":")
        eta, evaluations, seconds = integrate(method, float(step), torch.float32, eta0, phis0, args.lp, args.order)
        eta = band_limited(eta.double(), LENGTH / NX, [cutoff])[0]
        record = ssp(eta[..., :half], reference[..., :half])
        future = ssp(eta[..., half:], reference[..., half:])
        print(
            f"{method:6s}  {float(step):8.3f}  {evaluations:16d}  {seconds:8.1f}  "
            f"{record.max():.2e} ({record.median():.2e}) / {future.max():.2e}"
        )


if __name__ == "__main__":
    main()
