"""Instance-wise refinement: a trained PINO fine-tuned on one sample's own loss before it answers.

The trained operator maps measurements to fields in one forward pass, and its loss (sensors
plus the surface conditions plus the variance term) needs no ground truth. So the loss of a
single new sample can be minimised further at inference, starting from the trained weights:
the "instance-wise fine-tuning" of Li et al. (2021, "Physics-informed neural operator for
learning partial differential equations", Sec. 3.3), between the paper's PINO (one forward
pass, no per-sample optimisation) and its PINN predecessor (Ehlers et al. 2025: a network
trained from scratch for every sample). The trained weights are the starting point and the
implicit prior; a few dozen Adam steps on the sample's loss move its fields towards the
measurements and the physics (docs/training.md, "Instance-wise refinement", has the
measured gain and cost).

Each sample gets its own copy of the network, so the samples of a batch do not share their
refinement, and the trained weights are never changed.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from torch import Tensor, nn

__all__ = ["refine_fields"]

LossOfFields = Callable[[Tensor, Tensor, dict[str, Tensor]], Tensor]
"""``loss(eta, phis, batch) -> scalar``: the training loss of one sample's fields ``(1, nx, nt)``."""


def refine_fields(
    reconstructor: nn.Module,
    loss: LossOfFields,
    batch: dict[str, Tensor],
    *,
    steps: int,
    lr: float,
) -> tuple[Tensor, Tensor, Tensor]:
    """Fields of every sample of ``batch`` after ``steps`` Adam steps on that sample's loss.

    Args:
        reconstructor: A :class:`~pinowave.training.reconstructor.WaveReconstructor`; left as it is.
        loss: The loss of one sample's fields (the training loss; it must not need the truth).
        batch: A collated batch of :mod:`pinowave.data.datamodule` (every tensor batch-first).
        steps: Adam steps per sample (>= 1).
        lr: Adam's learning rate.

    Returns:
        ``(eta, phis, final_loss)``: ``(batch, nx, nt)`` [m], ``(batch, nx, nt)`` [m^2/s]
        without gradients, and ``(batch,)`` the loss of each sample's last step.
    """
    n_samples = batch["input"].shape[0]
    eta_rows, phis_rows, losses = [], [], []
    # Lightning tests and predicts under inference mode, whose tensors autograd refuses.
    with torch.inference_mode(False), torch.enable_grad():
        for index in range(n_samples):
            sample = {key: value[index : index + 1].clone() for key, value in batch.items() if isinstance(value, Tensor)}
            refined = copy.deepcopy(reconstructor)
            for parameter in refined.parameters():
                parameter.requires_grad_(True)
            optimizer = torch.optim.Adam(refined.parameters(), lr=lr)
            for _ in range(steps):
                eta, phis = refined.reconstruct(sample["input"])
                value = loss(eta, phis, sample)
                optimizer.zero_grad(set_to_none=True)
                value.backward()
                optimizer.step()
            with torch.no_grad():
                eta, phis = refined.reconstruct(sample["input"])
            eta_rows.append(eta)
            phis_rows.append(phis)
            losses.append(value.detach().reshape(1))
    return torch.cat(eta_rows), torch.cat(phis_rows), torch.cat(losses)
