"""Weights of the loss terms: the paper's fixed ones, or balanced as training goes.

The PINO loss adds four terms of very different size and unit (``docs/loss.md``). The paper
weighs them 1 / 1 / 1 / 0.25 throughout. :class:`ReLoBraLo` instead rescales each term by how
fast it falls compared with the others, so that a term that stalls gains weight:

    Bischof, R. & Kraus, M. (2021), "Multi-objective loss balancing for physics-informed deep
    learning", arXiv:2110.09813 (Relative Loss Balancing with Random Lookback, Eqs. 10-12).

It needs only the loss values of each step, no extra gradients, so it costs nothing next to a
PINO step (the gradient-norm schemes, e.g. Wang, Teng & Perdikaris 2021 or GradNorm, need one
backward pass per term).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor, nn

from pinowave.configs import POSITIVE, at_least, require, within
from pinowave.errors import PinowaveError

__all__ = ["BALANCING_SCHEMES", "BalancingError", "ReLoBraLo", "check_balancing"]

BALANCING_SCHEMES = ("fixed", "relobralo")
"""``"fixed"``: the configured weights throughout (the paper). ``"relobralo"``: :class:`ReLoBraLo`."""


class BalancingError(PinowaveError):
    """An unknown balancing scheme or a balancing parameter out of range (names the key)."""


def check_balancing(scheme: object, *, alpha: object, lookback: object, temperature: object, warmup: object = 0) -> None:
    """Raise :class:`BalancingError` naming the first invalid key.

    Args:
        scheme: One of :data:`BALANCING_SCHEMES` (key ``loss_balancing``).
        alpha: ``balancing_alpha`` in [0, 1].
        lookback: ``balancing_lookback`` in [0, 1].
        temperature: ``balancing_temperature`` > 0.
        warmup: ``balancing_warmup``, an int >= 0.
    """
    if scheme not in BALANCING_SCHEMES:
        raise BalancingError(f"loss_balancing must be one of {BALANCING_SCHEMES}, got {scheme!r}")
    for key, value in (("balancing_alpha", alpha), ("balancing_lookback", lookback)):
        require(value, within(0.0, 1.0), key, BalancingError)
    require(temperature, POSITIVE, "balancing_temperature", BalancingError)
    require(warmup, at_least(0), "balancing_warmup", BalancingError)


class ReLoBraLo(nn.Module):
    """Relative Loss Balancing with Random Lookback (Bischof & Kraus 2021).

    With ``m`` terms ``L_i`` at step ``t``, temperature ``T``::

        bal_i(t, t') = m softmax_i( L_i(t) / (T L_i(t')) )
        lambda_i(t)  = alpha [rho lambda_i(t-1) + (1 - rho) bal_i(t, 0)] + (1 - alpha) bal_i(t, t-1)

    ``rho`` is a Bernoulli draw with mean ``lookback``: now and then the weights look back to
    the start of training instead of the last step. The multipliers ``lambda_i`` sum to ``m``
    and start at 1; the loss multiplies them into its configured weights, so the paper's
    1 / 1 / 1 / 0.25 stays the baseline that balancing reshapes.

    The balancing starts after ``warmup`` steps, and ``L_i(0)`` are the losses of that step.
    A PINO starts from an almost zero field, which satisfies the surface conditions: its
    physics terms start near zero and then grow, so a lookback to the very first step would
    see them grow by orders of magnitude and hand them all the weight (measured: the sensor
    weight fell to 0.002 within 15 quickstart epochs; docs/ablation.md).

    The state (multipliers, first and last losses, step count) lives in buffers, so a resumed
    fit continues exactly; the draw of ``rho`` at step ``t`` comes from a generator seeded with
    ``t``, so it needs no saved random state either.

    Args:
        terms: Names of the balanced terms (their order is that of :attr:`multipliers`).
        alpha: Memory of the multipliers, in [0, 1] (paper: 0.999 over tens of thousands of
            steps; 0.99 here because a CPU budget runs ~10^3 steps).
        lookback: Mean of ``rho``, in [0, 1] (paper: 0.999).
        temperature: ``T`` > 0 (paper: 0.1; 1 here, measured in docs/ablation.md: 0.1 starves the
            sensor term of a PINO): smaller values balance harder.
        warmup: Training steps with multipliers 1 before the balancing starts (paper: 0).
    """

    def __init__(
        self,
        terms: Sequence[str],
        *,
        alpha: float = 0.99,
        lookback: float = 0.99,
        temperature: float = 1.0,
        warmup: int = 0,
    ) -> None:
        super().__init__()
        check_balancing("relobralo", alpha=alpha, lookback=lookback, temperature=temperature, warmup=warmup)
        self.terms = tuple(terms)
        self.warmup = warmup
        self.alpha, self.lookback, self.temperature = float(alpha), float(lookback), float(temperature)
        n_terms = len(self.terms)
        self.register_buffer("multipliers", torch.ones(n_terms, dtype=torch.float64))
        self.register_buffer("initial_losses", torch.ones(n_terms, dtype=torch.float64))
        self.register_buffer("previous_losses", torch.ones(n_terms, dtype=torch.float64))
        self.register_buffer("steps", torch.zeros((), dtype=torch.long))

    def extra_repr(self) -> str:
        return (
            f"terms={self.terms}, alpha={self.alpha:g}, lookback={self.lookback:g}, "
            f"temperature={self.temperature:g}, warmup={self.warmup}"
        )

    def weights(self) -> dict[str, float]:
        """The current multiplier of each term."""
        return dict(zip(self.terms, self.multipliers.tolist(), strict=True))

    @torch.no_grad()
    def update(self, losses: Mapping[str, Tensor]) -> None:
        """Advance one training step with this step's (unweighted) loss terms.

        A term that is not finite or not positive (e.g. an exact zero) leaves the state as
        it is for this step: the ratios would be undefined.
        """
        device = self.multipliers.device
        values = torch.stack([losses[name].detach().to(device=device, dtype=torch.float64) for name in self.terms])
        if not bool(torch.isfinite(values).all()) or not bool((values > 0).all()):
            return
        if int(self.steps) < self.warmup:
            self.steps += 1
            return
        if int(self.steps) == self.warmup:
            self.initial_losses.copy_(values)
            self.previous_losses.copy_(values)
        n_terms = len(self.terms)

        def balance(reference: Tensor) -> Tensor:
            return n_terms * torch.softmax(values / (self.temperature * reference), dim=0)

        generator = torch.Generator().manual_seed(int(self.steps))
        rho = float(torch.rand((), generator=generator, dtype=torch.float64) < self.lookback)
        remembered = rho * self.multipliers + (1 - rho) * balance(self.initial_losses)
        self.multipliers.copy_(self.alpha * remembered + (1 - self.alpha) * balance(self.previous_losses))
        self.previous_losses.copy_(values)
        self.steps += 1
