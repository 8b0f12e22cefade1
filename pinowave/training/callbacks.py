"""Trainer callbacks of pinowave training runs."""

from __future__ import annotations

import math
from typing import Any

import torch
from lightning.pytorch import Callback, LightningModule, Trainer

__all__ = ["FitHistory", "RandomStates"]

# Keys FitHistory adds to trainer.callback_metrics at the end of fit. callback_metrics is
# what Lightning's ddp_spawn launcher sends back to the main process, so these reach the
# caller of trainer.fit whatever the strategy.
EPOCHS_RUN_KEY = "fit/epochs_run"
BEST_EPOCH_KEY = "fit/best_epoch"
BEST_PREFIX = "best/"


class FitHistory(Callback):
    """Per-epoch metrics of a fit and the epoch where the monitored metric was best.

    One row per finished training epoch: every scalar in ``trainer.callback_metrics`` at the
    end of that epoch (train metrics of the epoch and the validation metrics computed during
    it). The rows are saved in checkpoints, so a resumed fit keeps the history of the
    epochs before the resume.

    At the end of fit the callback adds to ``trainer.callback_metrics``: ``fit/epochs_run``,
    ``fit/best_epoch`` and, for every metric of the best row, ``best/<name>``.

    Args:
        monitor: Metric that decides the best epoch.
        mode: ``"min"`` or ``"max"``.
    """

    def __init__(self, monitor: str = "val/loss", mode: str = "min") -> None:
        if mode not in ("min", "max"):
            raise ValueError(f"FitHistory: mode must be 'min' or 'max', got {mode!r}")
        self.monitor = monitor
        self.mode = mode
        self.rows: list[dict[str, float]] = []

    @property
    def state_key(self) -> str:
        return f"FitHistory{{monitor={self.monitor}}}"

    def on_train_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if trainer.sanity_checking:
            return
        row = {"epoch": float(trainer.current_epoch)}
        for name, value in trainer.callback_metrics.items():
            if isinstance(value, torch.Tensor) and value.numel() == 1:
                row[name] = float(value)
            elif isinstance(value, (int, float)):
                row[name] = float(value)
        self.rows = [r for r in self.rows if r["epoch"] != row["epoch"]] + [row]

    def best_row(self) -> dict[str, float] | None:
        """The row with the best finite ``monitor`` value (the earliest on ties)."""
        candidates = [r for r in self.rows if math.isfinite(r.get(self.monitor, math.nan))]
        if not candidates:
            return None
        sign = 1.0 if self.mode == "min" else -1.0
        return min(candidates, key=lambda r: (sign * r[self.monitor], r["epoch"]))

    def on_fit_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        metrics = trainer.callback_metrics
        metrics[EPOCHS_RUN_KEY] = torch.tensor(float(trainer.current_epoch))
        best = self.best_row()
        if best is not None:
            metrics[BEST_EPOCH_KEY] = torch.tensor(best["epoch"])
            for name, value in best.items():
                if name != "epoch":
                    metrics[BEST_PREFIX + name] = torch.tensor(value)

    def state_dict(self) -> dict[str, Any]:
        return {"rows": [dict(r) for r in self.rows]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.rows = [dict(r) for r in state_dict.get("rows", [])]


class RandomStates(Callback):
    """Save the global random states (torch, CUDA, numpy, Python) in every checkpoint and
    restore them on resume, so a fit resumed from an epoch-end checkpoint draws the same
    shuffles (the DataLoader's sampler seeds itself from torch's global generator when an
    epoch starts) and equals the uninterrupted run from then on.

    Checkpoints are written at the end of an epoch's validation, after every draw of that
    epoch; nothing random happens between that point and the first draw of the next epoch,
    in the uninterrupted run or after a restore (the sanity check draws nothing: the model
    has no dropout and validation does not shuffle).
    """

    @property
    def state_key(self) -> str:
        return "RandomStates"

    def state_dict(self) -> dict[str, Any]:
        # plain tensors and Python numbers only, so checkpoints still load with weights_only
        import random

        import numpy as np

        kind, keys, position, has_gauss, cached_gauss = np.random.get_state()
        version, python_state, python_gauss = random.getstate()
        return {
            "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
            "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "position": int(position),
                      "has_gauss": int(has_gauss), "cached_gauss": float(cached_gauss)},
            "python": {"version": version, "state": list(python_state), "gauss": python_gauss},
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        import random

        import numpy as np

        if "torch" not in state_dict:
            return  # a checkpoint written before this callback existed
        torch.set_rng_state(state_dict["torch"])
        if state_dict["cuda"] and torch.cuda.is_available() and len(state_dict["cuda"]) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(state_dict["cuda"])
        saved = state_dict["numpy"]
        np.random.set_state(
            (saved["kind"], saved["keys"].numpy().astype(np.uint32), saved["position"], saved["has_gauss"], saved["cached_gauss"])
        )
        python = state_dict["python"]
        random.setstate((python["version"], tuple(python["state"]), python["gauss"]))
