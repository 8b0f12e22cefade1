"""The trained artefact: measurements in, wave fields (eta, Phi^s) out.

:class:`WaveReconstructor` is what a checkpoint's LightningModule holds and what is logged
as the MLflow model, so ``pinowave reconstruct``, the test step and
``mlflow.pyfunc.load_model(...).predict(measurements)`` all compute the same fields.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from pinowave.physics.residuals import linear_potential
from pinowave.training.loss import LossInputError

__all__ = ["SURFACE_POTENTIALS", "WaveReconstructor"]

SURFACE_POTENTIALS = ("linear", "network", "linear_plus_network")
"""Where Phi^s comes from (``WaveReconstructor``): linear theory of eta (the paper), the
network's second output, or the network's second output added to linear theory."""


class WaveReconstructor(nn.Module):
    """A PINO network and the surface potential that goes with its elevation.

    ``surface_potential`` says where Phi^s comes from:

    - ``"linear"`` (the paper): linear theory along x applied to the predicted eta, time slice
      by time slice (FACTS.md, "Physics loss"). The network has one output. Even the true
      eta does not satisfy the surface conditions with this Phi^s (docs/loss.md), so the
      loss pulls eta away from the truth.
    - ``"network"``: the network's second output channel is Phi^s itself.
    - ``"linear_plus_network"``: Phi^s is the linear potential of eta plus the second output
      channel, which thus only has to learn the nonlinear and window corrections; training
      starts from the paper's construction.

    The surface conditions involve Phi^s only through its derivatives, and Phi^s_t only
    through the dynamic condition, so one constant per sample is free. The network channel
    is therefore taken with its space-time mean removed, which pins that constant as the
    linear construction does (its mean mode is zero) instead of leaving it to drift.

    Args:
        network: Maps measurements ``(batch, a, b)`` to eta ``(batch, nx, nt)`` [m] (one
            output) or to eta and the potential channel ``(batch, 2, nx, nt)`` (a
            :class:`pinowave.models.PINO`, ``outputs`` 1 or 2 to match ``surface_potential``).
        dx: Grid spacing along x [m].
        depth: Water depth [m].
        window_alpha: Tukey window parameter used before the x transform of eta.
        surface_potential: One of :data:`SURFACE_POTENTIALS`.
    """

    def __init__(
        self,
        network: nn.Module,
        *,
        dx: float,
        depth: float,
        window_alpha: float,
        surface_potential: str = "linear",
    ) -> None:
        super().__init__()
        if surface_potential not in SURFACE_POTENTIALS:
            raise LossInputError(f"surface_potential must be one of {SURFACE_POTENTIALS}, got {surface_potential!r}")
        outputs = getattr(network, "outputs", 1)
        expected = 1 if surface_potential == "linear" else 2
        if outputs != expected:
            raise LossInputError(
                f"surface_potential={surface_potential!r} needs a network with {expected} output(s), got {outputs}"
            )
        self.network = network
        self.dx = float(dx)
        self.depth = float(depth)
        self.window_alpha = float(window_alpha)
        self.surface_potential = surface_potential

    def forward(self, measurements: Tensor) -> Tensor:
        """Surface elevation eta [m], ``(batch, nx, nt)``, from ``(batch, a, b)`` measurements."""
        output = self.network(measurements)
        return output if self.surface_potential == "linear" else output[:, 0]

    def reconstruct(self, measurements: Tensor) -> tuple[Tensor, Tensor]:
        """``(eta, phis)``, each ``(batch, nx, nt)``, in m and m^2/s, differentiable."""
        output = self.network(measurements)
        if self.surface_potential == "linear":
            return output, self.linear_potential(output)
        eta, channel = output.unbind(dim=1)
        channel = channel - channel.mean(dim=(-2, -1), keepdim=True)
        if self.surface_potential == "network":
            return eta, channel
        return eta, self.linear_potential(eta) + channel

    def linear_potential(self, eta: Tensor) -> Tensor:
        """Linear-theory Phi^s [m^2/s] of an elevation field ``(batch, nx, nt)``."""
        return linear_potential(eta, dx=self.dx, depth=self.depth, dim=-2, window_alpha=self.window_alpha)

    @torch.no_grad()
    def fields(self, measurements: Tensor) -> tuple[Tensor, Tensor]:
        """``(eta, phis)``, each ``(batch, nx, nt)``, in m and m^2/s, without gradients."""
        return self.reconstruct(measurements)
