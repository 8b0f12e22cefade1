"""The trained artefact: measurements in, wave fields (eta, Phi^s) out.

:class:`WaveReconstructor` is what a checkpoint's LightningModule holds and what is logged
as the MLflow model, so ``pinowave reconstruct``, the test step and
``mlflow.pyfunc.load_model(...).predict(measurements)`` all compute the same fields.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from pinowave.physics.residuals import linear_potential

__all__ = ["WaveReconstructor"]


class WaveReconstructor(nn.Module):
    """A PINO network plus the linear-theory surface potential of its output.

    The network reconstructs the surface elevation only; the surface potential follows from
    it by linear theory along x, time slice by time slice (FACTS.md, "Physics loss"), with the
    same window as the physics loss.

    Args:
        network: Maps measurements ``(batch, a, b)`` to eta ``(batch, nx, nt)`` [m]
            (a :class:`pinowave.models.PINO`).
        dx: Grid spacing along x [m].
        depth: Water depth [m].
        window_alpha: Tukey window parameter used before the x transform of eta.
    """

    def __init__(self, network: nn.Module, *, dx: float, depth: float, window_alpha: float) -> None:
        super().__init__()
        self.network = network
        self.dx = float(dx)
        self.depth = float(depth)
        self.window_alpha = float(window_alpha)

    def forward(self, measurements: Tensor) -> Tensor:
        """Surface elevation eta [m], ``(batch, nx, nt)``, from ``(batch, a, b)`` measurements."""
        return self.network(measurements)

    def surface_potential(self, eta: Tensor) -> Tensor:
        """Linear-theory Phi^s [m^2/s] of an elevation field ``(batch, nx, nt)``."""
        return linear_potential(eta, dx=self.dx, depth=self.depth, dim=-2, window_alpha=self.window_alpha)

    @torch.no_grad()
    def fields(self, measurements: Tensor) -> tuple[Tensor, Tensor]:
        """``(eta, phis)``, each ``(batch, nx, nt)``, in m and m^2/s, without gradients."""
        eta = self(measurements)
        return eta, self.surface_potential(eta)
