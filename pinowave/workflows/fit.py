"""``pinowave fit|validate|test|predict``: the LightningCLI of pinowave.

One entry point for the shell and the tests (``main(["fit", "--config", ...])``) and, with
``run=False``, for :func:`pinowave.workflows.runner.fit_from_config`, so every way of training
runs the same code.

On top of Lightning's CLI the config has:

- ``early_stopping:`` EarlyStopping on ``val/loss`` (patience 50, paper) and ``checkpoint:``
  ModelCheckpoint keeping the best epoch (``best-<epoch>.ckpt``) and ``last.ckpt`` (for
  ``--ckpt_path`` resumes), written to ``<trainer.default_root_dir>/checkpoints/<run id>/``
  unless ``checkpoint.dirpath`` is set;
- ``mlflow:`` tracking (:class:`pinowave.tracking.MlflowSettings`); the run gets the whole
  resolved config as params, per-epoch metrics, the best model and, after testing, the
  per-sample table, heat maps and panels;
- ``test_after_fit:`` run ``test`` on the best checkpoint right after ``fit``.

The model's sizes (``case``, ``n_sensors``, ``nx``, ``nt``, ``dx``, ``dt``, ``depth``) are
linked from the data module and cannot be set by hand.
"""

from __future__ import annotations

import logging
import os
import sys
from argparse import ArgumentError
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import jsonargparse
import torch
import yaml
from lightning.pytorch import Callback, LightningDataModule, LightningModule
from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI
from lightning.pytorch.loggers import MLFlowLogger
from lightning.pytorch.utilities.rank_zero import rank_zero_only

from pinowave.configs import ConfigNotFound, resolve_config, resolve_relative
from pinowave.data.datamodule import WaveDataModule
from pinowave.errors import one_line
from pinowave.tracking.callback import DatasetInput, TestArtifacts
from pinowave.tracking.models import link_metrics_to_model, log_model
from pinowave.tracking.run import existing_run, start_run
from pinowave.tracking.settings import MlflowSettings, resolve_tracking_uri
from pinowave.tracking.summary import print_summary
from pinowave.training.callbacks import BEST_EPOCH_KEY, BEST_PREFIX, EPOCHS_RUN_KEY, FitHistory, RandomStates
from pinowave.training.errors import TrainingConfigError
from pinowave.training.module import DATA_LAYOUT_KEY, INFERENCE_SETTINGS, PINOModule, load_checkpoint, read_checkpoint

__all__ = ["FitResult", "PinowaveCLI", "main"]

MONITOR = "val/loss"
LINKED_MODEL_ARGUMENTS = ("n_sensors", "nx", "nt", "dx", "dt", "depth")
"""Model arguments computed from the instantiated data module (``case`` is linked at parse time)."""

TRACKED_SUBCOMMANDS = ("fit", "validate", "test")

_JSONARGPARSE_VERSION = tuple(int(part) for part in jsonargparse.__version__.split(".")[:2])


class _NoAdvert(logging.Filter):
    """Drops Lightning's "Tip: try installing litlogger" line, printed by every Trainer
    that has no LitLogger: pinowave tracks in MLflow, and the line is noise on stderr."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "litlogger" not in record.getMessage()


logging.getLogger("lightning.pytorch.utilities.rank_zero").addFilter(_NoAdvert())


@dataclass
class FitResult:
    """What a training run produced (returned by ``fit_from_config`` and ``PinowaveCLI.fit``).

    Attributes:
        best_val_loss: Lowest validation loss (NaN if validation never ran).
        best_epoch: Epoch (0-based) of ``best_val_loss`` (-1 if unknown).
        epochs_run: Training epochs completed, including those before a resume.
        metrics: Floats from the end of fit: the last epoch's ``train/...`` and ``val/...``
            (loss terms, ``ssp_eta``, ``ssp_eta_var``, ...), and the same names prefixed
            ``best/`` for the best epoch.
        n_weights: Real weights of the network (complex weights count twice).
        best_checkpoint: Path of the best checkpoint, None when checkpointing was off.
        mlflow_run_id: The MLflow run, None when tracking was off.
        model_uri: The logged MLflow model (``runs:/<id>/model``), None if not logged.
        test_metrics: ``test/...`` metrics when the run was tested after fit, else empty.
    """

    best_val_loss: float
    best_epoch: int
    epochs_run: int
    metrics: dict[str, float]
    n_weights: int
    best_checkpoint: str | None
    mlflow_run_id: str | None
    model_uri: str | None = None
    test_metrics: dict[str, float] = field(default_factory=dict)


class PinowaveCLI(LightningCLI):
    """LightningCLI over :class:`PINOModule` and :class:`WaveDataModule` (see the module docs).

    Args:
        args: Command-line style arguments (``["fit", "--config", "conf/quickstart.yaml"]``,
            without the subcommand when ``run=False``); ``None`` reads ``sys.argv``.
        run: Run the subcommand; ``False`` only builds model, data and trainer.
        extra_callbacks: Added to the trainer's callbacks (e.g. an Optuna pruning callback).
        run_name: MLflow run name, overriding ``mlflow.run_name``.
        run_tags: MLflow run tags, added to ``mlflow.tags``.

    Raises:
        argparse.ArgumentError: For an invalid config or override (``exit_on_error`` is off;
            :func:`main` prints it as one line).
    """

    def __init__(
        self,
        args: Sequence[str] | None = None,
        *,
        run: bool = True,
        extra_callbacks: Sequence[Callback] = (),
        run_name: str | None = None,
        run_tags: dict[str, str] | None = None,
    ) -> None:
        self._extra_callbacks = list(extra_callbacks)
        self._run_name = run_name
        self._run_tags = dict(run_tags or {})
        self.mlflow_logger: MLFlowLogger | None = None
        self.tracking_uri: str | None = None
        self.fit_result: FitResult | None = None
        self._checkpoint_layout: tuple[str, dict] | None = None  # (path, data layout) of --ckpt_path
        no_exit = {"exit_on_error": False}
        if args is not None:
            args = resolve_config_arguments(args)
        super().__init__(
            model_class=PINOModule,
            datamodule_class=WaveDataModule,
            save_config_callback=None,  # the config goes to MLflow (params + config.yaml)
            seed_everything_default=0,
            parser_kwargs={**no_exit, **{name: dict(no_exit) for name in self.subcommands()}},
            args=list(args) if args is not None else None,
            run=run,
            auto_configure_optimizers=False,  # PINOModule.configure_optimizers: AdamW + StepLR
        )

    # ------------------------------------------------------------------ parser
    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_lightning_class_args(EarlyStopping, "early_stopping")
        parser.set_defaults({"early_stopping.monitor": MONITOR, "early_stopping.mode": "min", "early_stopping.patience": 50})
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        parser.set_defaults(
            {
                "checkpoint.monitor": MONITOR,
                "checkpoint.mode": "min",
                "checkpoint.save_top_k": 1,
                "checkpoint.save_last": True,
                "checkpoint.filename": "best-{epoch:03d}",
                "checkpoint.auto_insert_metric_name": False,
            }
        )
        parser.add_class_arguments(MlflowSettings, "mlflow")
        parser.add_argument(
            "--test_after_fit",
            type=bool,
            default=False,
            help="After fit, test the best checkpoint on the test split (and log it to the same run).",
        )
        parser.link_arguments("data.case", "model.case")
        for name in LINKED_MODEL_ARGUMENTS:
            parser.link_arguments(f"data.{name}", f"model.{name}", apply_on="instantiate")

    def _set_seed(self) -> None:
        # Lightning's own version prints "Seed set to 0" on stderr, a line before every error
        # message and every run; the seed is in the logged config.
        from lightning.fabric.utilities.seed import seed_everything

        config = self.config[self.subcommand] if self.subcommand else self.config
        seed = config.get("seed_everything")
        if seed is False:
            return
        config["seed_everything"] = seed_everything(None if seed is True else seed, workers=True, verbose=False)

    def before_instantiate_classes(self) -> None:
        config = self.config.get(str(self.subcommand), self.config) if self.subcommand else self.config
        root = (config.get("trainer") or {}).get("default_root_dir")
        if root:
            from pinowave.data.output_files import check_output_folder

            check_output_folder(Path(str(root)), f"trainer.default_root_dir {root}")
        # A generation config named inside a training config is found beside that config
        # first (so a config folder can be moved or installed as a whole), then from the
        # working directory, then among the packaged ones (pinowave.configs).
        config = self.config.get(str(self.subcommand), self.config) if self.subcommand else self.config
        data = config.get("data")
        value = data.get("generate_config") if data is not None else None
        if value:
            files = [item for item in (config.get("config") or []) if item is not None]
            source = _config_file_path(files[-1]) if files else None
            try:
                data["generate_config"] = resolve_relative(str(value), source, "generation", "data.generate_config")
            except ConfigNotFound:
                if not Path(str(data.get("path"))).exists():
                    raise  # the dataset must be generated, from a config that is not there

    def parse_arguments(self, parser: LightningArgumentParser, args: Any) -> None:
        # Lightning warns whenever args and sys.argv are both given, which is always the case
        # for the pinowave executable (it passes sys.argv on); parse exactly what we are given.
        self.config = parser.parse_object(args) if isinstance(args, dict) else parser.parse_args(args)

    def _parse_ckpt_path(self) -> None:
        # A checkpoint's model hyperparameters include the linked sizes, which are link
        # targets and cannot be parsed; they are recomputed from the data module anyway. The
        # inference settings (refinement) are the config's: they say how to answer, not what
        # network answers.
        subcommand = self.config.get("subcommand")
        if not subcommand:
            return
        ckpt_path = self.config[subcommand].get("ckpt_path")
        if not ckpt_path:
            return
        # checked here, before any MLflow run exists: a bad file leaves nothing behind
        checkpoint = read_checkpoint(str(ckpt_path))
        self._checkpoint_layout = (str(ckpt_path), dict(checkpoint[DATA_LAYOUT_KEY]))
        hparams = dict(checkpoint.get("hyper_parameters", {}))
        for name in ("_instantiator", "_class_path", "case", *LINKED_MODEL_ARGUMENTS, *INFERENCE_SETTINGS):
            hparams.pop(name, None)
        if not hparams:
            return
        # The network must be the checkpoint's; a setting given on the command line or in a
        # config that says otherwise is overridden, and the user is told so.
        given = self.config[subcommand].get("model") or {}
        defaults = self._subcommand_parsers[subcommand].get_defaults().get("model") or {}
        for name, stored in sorted(hparams.items()):
            value, default = given.get(name), defaults.get(name)
            if value is not None and value != default and value != stored:
                print(
                    f"pinowave: warning: model.{name} = {value!r} differs from the checkpoint's {stored!r} "
                    f"({ckpt_path}); using the checkpoint's",
                    file=sys.stderr,
                )
        self.config = self.parser.parse_object({subcommand: {"model": hparams}}, self.config)

    # ------------------------------------------------------------------ trainer
    def instantiate_trainer(self, **kwargs: Any) -> Any:
        if self._checkpoint_layout is not None and getattr(self, "datamodule", None) is not None:
            # before the MLflow run starts: data of another grid than the checkpoint's would
            # otherwise fail deep inside load_state_dict with a size mismatch
            path, layout = self._checkpoint_layout
            self.datamodule.check_layout(layout, f"the checkpoint {path}")
        config = self.config.get(str(self.subcommand), self.config)
        trainer_config = config.get("trainer", {})
        callbacks = list(self._get(self.config_init, "trainer", {}).get("callbacks") or [])
        callbacks += [FitHistory(monitor=MONITOR), RandomStates(), *self._extra_callbacks]
        settings = self.mlflow_settings
        if trainer_config.get("logger") is None:
            kwargs["logger"] = self._start_tracking(settings, trainer_config) or False
        if self.mlflow_logger is not None:
            callbacks.append(TestArtifacts(panel_samples=settings.panel_samples))
            callbacks.append(DatasetInput())
        checkpoint = self._get(self.config_init, "checkpoint")
        if checkpoint is not None and checkpoint.dirpath is None:
            checkpoint.dirpath = os.path.realpath(self._checkpoint_dir(trainer_config))
        if self.mlflow_logger is not None and checkpoint is not None:
            self.mlflow_logger.experiment.set_tag(self.mlflow_logger.run_id, "pinowave.checkpoint_dir", checkpoint.dirpath)
        kwargs["callbacks"] = callbacks
        if trainer_config.get("enable_checkpointing") is False:
            # Lightning refuses a ModelCheckpoint next to enable_checkpointing=False; the
            # `checkpoint:` section is ours, so leave it out (fit then tests its last weights).
            keys = self._parser(self.subcommand).callback_keys
            extra = [c for c in (self._get(self.config_init, key) for key in keys) if not isinstance(c, ModelCheckpoint)]
            return self._instantiate_trainer({**self._get(self.config_init, "trainer", default={}), **kwargs}, extra)
        return super().instantiate_trainer(**kwargs)

    @property
    def mlflow_settings(self) -> MlflowSettings:
        config = self.config.get(str(self.subcommand), self.config)
        settings = MlflowSettings(**config.get("mlflow", {}).as_dict()) if config.get("mlflow") else MlflowSettings()
        if self._run_name:
            settings.run_name = self._run_name
        settings.tags = {**(settings.tags or {}), **self._run_tags}
        return settings

    def _start_tracking(self, settings: MlflowSettings, trainer_config: Any) -> MLFlowLogger | None:
        """The MLflow logger of this command, its run created and the config logged (rank 0)."""
        tracked = self.subcommand in TRACKED_SUBCOMMANDS or (self.subcommand is None)
        if not settings.enabled or not tracked or trainer_config.get("fast_dev_run"):
            return None
        self.tracking_uri = resolve_tracking_uri(settings.tracking_uri)
        if rank_zero_only.rank != 0:
            # Other DDP ranks never log. They get no logger at all: an MLFlowLogger would open
            # a client, and two processes migrating a new SQLite store at once crash.
            return None
        tags = {"pinowave.command": self.subcommand or "fit"}
        resumed = self._resumed_checkpoint()
        resume_run_id = resumed.parent.name if resumed is not None else None
        if resume_run_id is not None and not existing_run(self.tracking_uri, resume_run_id):
            resume_run_id = None
        self.mlflow_logger = start_run(settings, self.resolved_config(), tags=tags, resume_run_id=resume_run_id)
        return self.mlflow_logger

    def _resumed_checkpoint(self) -> Path | None:
        """The checkpoint a ``fit`` resumes from, if any."""
        if self.subcommand != "fit":
            return None
        ckpt_path = self.config["fit"].get("ckpt_path")
        return Path(ckpt_path).resolve() if ckpt_path and Path(ckpt_path).is_file() else None

    def _checkpoint_dir(self, trainer_config: Any) -> Path:
        """Where checkpoints go: the resumed run's folder, else ``<root>/checkpoints/<run id>``.

        Resuming in the same folder lets ModelCheckpoint restore its best-k bookkeeping, so
        the best epoch stays the best over the whole fit, before and after the resume.
        """
        resumed = self._resumed_checkpoint()
        if resumed is not None:
            return resumed.parent
        root = Path(trainer_config.get("default_root_dir") or os.getcwd())
        run = self.mlflow_logger.run_id if self.mlflow_logger is not None else None
        return root / "checkpoints" / (run or datetime.now().strftime("%Y%m%d-%H%M%S-%f"))

    def resolved_config(self) -> dict[str, Any]:
        """The whole config of this command as a plain nested dict (what ``--print_config`` shows)."""
        # Keep None entries (jsonargparse >= 4.49 calls the option skip_unset, older skip_none).
        keep_none = "skip_unset" if _JSONARGPARSE_VERSION >= (4, 49) else "skip_none"
        dumped = yaml.safe_load(self.parser.dump(self.config, skip_link_targets=False, **{keep_none: False}))
        if self.subcommand is not None:
            dumped = dumped[self.subcommand]
        model = getattr(self, "model", None)
        if model is not None:
            # Sizes linked at instantiation are not part of the parsed config; add their values.
            dumped.setdefault("model", {}).update({name: model.hparams[name] for name in LINKED_MODEL_ARGUMENTS})
        return dumped

    @property
    def test_after_fit(self) -> bool:
        config = self.config.get(str(self.subcommand), self.config)
        return bool(config.get("test_after_fit", False))

    # ------------------------------------------------------------------ subcommands
    def fit(
        self,
        model: LightningModule,
        datamodule: LightningDataModule,
        ckpt_path: str | None = None,
        weights_only: bool | None = None,
        *,
        run_test: bool | None = None,
        **kwargs: Any,
    ) -> FitResult:
        """Train, log the best model, optionally test it, print the summary.

        Args:
            model: The instantiated :class:`PINOModule`.
            datamodule: The instantiated :class:`WaveDataModule`.
            ckpt_path: Checkpoint to resume from (epoch, optimiser, scheduler, callbacks).
            weights_only: Passed to ``Trainer.fit`` for loading ``ckpt_path``.
            run_test: Test after fit; ``None`` follows the config's ``test_after_fit``.

        Returns:
            The :class:`FitResult` (also kept as ``self.fit_result``).
        """
        if ckpt_path is not None and weights_only is None:
            weights_only = True  # pinowave checkpoints hold tensors and plain values only
        self.trainer.fit(model, datamodule=datamodule, ckpt_path=ckpt_path, weights_only=weights_only, **kwargs)
        result = self._fit_result(model)
        if self._tracking() and self.mlflow_settings.log_model:
            try:
                result.model_uri = self._log_best_model(result.best_checkpoint, model, datamodule)
            except Exception as error:  # noqa: BLE001 - the server went away; keep the result
                self.mlflow_logger.mark_tracking_lost(error, "logging the best model")
        if self.test_after_fit if run_test is None else run_test:
            # "best" needs a checkpoint; without one (e.g. fast_dev_run) test the last weights.
            best = "best" if result.best_checkpoint else None
            results = self.trainer.test(model, datamodule=datamodule, ckpt_path=best, weights_only=True)
            result.test_metrics = _floats(results[0] if results else {})
            if result.model_uri and self._tracking() and self.trainer.is_global_zero:
                try:  # the model page shows the test results of the weights it holds
                    link_metrics_to_model(self.tracking_uri, self.mlflow_logger.run_id, result.test_metrics)
                except Exception as error:  # noqa: BLE001 - the server went away; keep the result
                    self.mlflow_logger.mark_tracking_lost(error, "linking the test metrics to the model")
        self.fit_result = result
        if self.trainer.is_global_zero and not self.trainer.fast_dev_run:
            self._print_summary("pinowave fit", result)
        return result

    def test(
        self,
        model: LightningModule,
        datamodule: LightningDataModule,
        ckpt_path: str | None = None,
        verbose: bool = True,
        weights_only: bool | None = None,
        **kwargs: Any,
    ) -> list[dict[str, float]]:
        """Test ``ckpt_path`` (or the current weights) and print the summary."""
        if ckpt_path is not None and weights_only is None:
            weights_only = True
        results = self.trainer.test(
            model, datamodule=datamodule, ckpt_path=ckpt_path, verbose=verbose, weights_only=weights_only, **kwargs
        )
        if self.trainer.is_global_zero:
            metrics = _floats(results[0] if results else {})
            print_summary(
                "pinowave test",
                metrics=metrics,
                facts={} if ckpt_path else {"weights": "as initialised (no --ckpt_path)"},
                paths={"checkpoint": ckpt_path},
                tracking_uri=self.tracking_uri if self.mlflow_logger else None,
                run_id=self.mlflow_logger.run_id if self.mlflow_logger else None,
            )
        return results

    # ------------------------------------------------------------------ helpers
    def _tracking(self) -> bool:
        """Whether this command still tracks to MLflow (a logger whose server has not failed)."""
        return self.mlflow_logger is not None and not getattr(self.mlflow_logger, "tracking_lost", False)

    def _fit_result(self, model: PINOModule) -> FitResult:
        metrics = _floats(self.trainer.callback_metrics)
        checkpoint = self.trainer.checkpoint_callback
        best_checkpoint = getattr(checkpoint, "best_model_path", "") or None
        best_val_loss = metrics.get(BEST_PREFIX + MONITOR, float("nan"))
        return FitResult(
            best_val_loss=best_val_loss,
            best_epoch=int(metrics.get(BEST_EPOCH_KEY, -1)),
            epochs_run=int(metrics.get(EPOCHS_RUN_KEY, self.trainer.current_epoch)),
            # "<stage>/<name>" and "best/<stage>/<name>"; not the progress bar's step loss.
            metrics={k: v for k, v in metrics.items() if "/" in k and not k.startswith("fit/")},
            n_weights=model.n_weights,
            best_checkpoint=best_checkpoint,
            mlflow_run_id=self.mlflow_logger.run_id if self.mlflow_logger else None,
        )

    def _log_best_model(self, best_checkpoint: str | None, model: PINOModule, datamodule: WaveDataModule) -> str:
        """Log the best weights (or the current ones without a checkpoint) as the run's model."""
        layout = datamodule.layout()
        if best_checkpoint:
            model, layout = load_checkpoint(best_checkpoint)
        hparams = {k: v for k, v in model.hparams.items() if not k.startswith("_")}
        metadata = {"model": hparams, "data": layout}
        settings = self.mlflow_settings
        example = datamodule.dataset("train")[0]["input"]
        return log_model(
            model.reconstructor,
            tracking_uri=self.tracking_uri,
            run_id=self.mlflow_logger.run_id,
            metadata=metadata,
            input_shape=tuple(example.shape),
            output_shape=(datamodule.nx, datamodule.nt),
            registered_model_name=settings.register_as,
            input_example=example.numpy()[None].astype("float32"),
        )

    def _print_summary(self, title: str, result: FitResult) -> None:
        facts = {
            "best epoch": f"{result.best_epoch} ({result.epochs_run} epochs run)" if result.best_epoch >= 0 else None,
            "weights": f"{result.n_weights:,}",
        }
        print_summary(
            title,
            metrics={**result.metrics, **result.test_metrics},
            facts=facts,
            paths={"best checkpoint": result.best_checkpoint, "MLflow model": result.model_uri},
            tracking_uri=self.tracking_uri if result.mlflow_run_id else None,
            run_id=result.mlflow_run_id,
        )


def resolve_config_arguments(args: Sequence[str]) -> list[str]:
    """``args`` with each ``--config NAME`` (or ``-c NAME``) that is not a file replaced by the packaged
    training config of that name (``pinowave.configs``); inline YAML is left as it is.

    Raises:
        ConfigNotFound: A value that is neither a file nor a packaged name.
    """
    resolved, args = [], list(args)
    index = 0
    while index < len(args):
        item = args[index]
        if item in ("--config", "-c") and index + 1 < len(args):
            resolved += [item, _resolved_config(args[index + 1])]
            index += 2
            continue
        if item.startswith("--config="):
            item = "--config=" + _resolved_config(item[len("--config="):])
        resolved.append(item)
        index += 1
    return resolved


def _resolved_config(value: str) -> str:
    if any(mark in value for mark in ("{", "\n", ": ", "/", os.sep)) or Path(value).exists():
        return value  # inline YAML, a path or a file (jsonargparse reports missing or unreadable ones)
    return str(resolve_config(value, "training"))


def _config_file_path(item: Any) -> str | None:
    """The absolute path of a config file as jsonargparse records it (a ``Path``)."""
    absolute = getattr(item, "absolute", None)
    if absolute is not None:
        return str(absolute)
    text = str(item)
    return text if Path(text).is_file() else None


def _floats(metrics: Any) -> dict[str, float]:
    """Scalar entries of a metrics mapping as Python floats."""
    floats = {}
    for name, value in dict(metrics).items():
        if isinstance(value, torch.Tensor) and value.numel() == 1:
            floats[name] = float(value)
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            floats[name] = float(value)
    return floats


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``pinowave fit|validate|test|predict ...``; ``argv[0]`` is the subcommand.

    Bad configs and inputs print ``pinowave: error: <one line>`` on stderr and return 2.
    """
    from pinowave.commands import command_status

    args = list(sys.argv[1:] if argv is None else argv)
    return command_status(lambda: PinowaveCLI(args))


def config_error(error: ArgumentError) -> TrainingConfigError:
    """The project exception for a config error of the parser."""
    return TrainingConfigError(one_line(error))

