"""DDP on CPU: two gloo processes give the metrics of one process over the same global batch.

A single-process run (batch 4) and a two-process DDP run (``torchrun``, batch 2 per process,
``conf/trainer/ddp.yaml``) train the same tiny PINO on the same tiny store. The training split
is exactly one global batch, so every optimiser step sees the same four samples in both runs
whatever order the samplers draw them in; the validation split (four samples) divides evenly
between the ranks, so DistributedSampler pads nothing. The validation loss and SSP of every
epoch must then agree to floating-point tolerance, and the DDP run must have written one
MLflow run and one checkpoint folder (rank 0 only). That run is marked slow (about two
minutes on two cores); a fast test checks that the config builds a gloo DDP trainer.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import _training_fixtures as fixtures
import pytest

ROOT = Path(__file__).resolve().parents[1]
DDP_CONFIG = ROOT / "conf" / "trainer" / "ddp.yaml"
# train 4 = one global batch, val 4 (2 per rank), test 4
SPLITS = (0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2)
GLOBAL_BATCH = 4
WORLD_SIZE = 2
EPOCHS = 2
COMPARED = ("val/loss", "val/ssp_eta", "val/ssp_phis", "train/loss")


def test_ddp_config_builds_a_gloo_ddp_trainer_on_cpu(tmp_path):
    """conf/trainer/ddp.yaml is accepted by the training CLI and gives DDP over gloo on CPUs."""
    from lightning.pytorch.strategies import DDPStrategy

    from pinowave.workflows.fit import PinowaveCLI

    store = fixtures.write_store(tmp_path / "store.h5")
    config = fixtures.write_config(tmp_path / "config.yaml", fixtures.tiny_config(store, tmp_path))
    cli = PinowaveCLI(
        ["--config", str(config), "--trainer", str(DDP_CONFIG),
         "--trainer.accelerator=cpu", f"--trainer.devices={WORLD_SIZE}"],
        run=False,
    )
    strategy = cli.trainer.strategy
    assert isinstance(strategy, DDPStrategy)
    assert strategy._get_process_group_backend() == "gloo"
    assert cli.trainer.world_size == WORLD_SIZE and cli.trainer.num_nodes == 1
    assert cli.trainer._accelerator_connector.use_distributed_sampler




def _environment(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_", "RANK", "LOCAL_RANK", "WORLD_SIZE", "MASTER_"))}
    env.update(OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1", MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


def _fit(tmp_path: Path, name: str, store: Path, batch_size: int, launcher: list[str], extra: list[str]):
    """Run ``pinowave fit`` in fresh processes; return (MLflow runs, checkpoint root)."""
    from mlflow.tracking import MlflowClient

    root = tmp_path / name
    root.mkdir()
    tracking_uri = f"sqlite:///{root / 'mlflow.db'}"
    config = fixtures.tiny_config(
        store, root, tracking_uri=tracking_uri,
        data={"batch_size": batch_size},
        trainer={"max_epochs": EPOCHS, "num_sanity_val_steps": 0},
        mlflow={"log_model": False, "experiment_name": name},
        early_stopping={"patience": 100},
    )
    config_path = fixtures.write_config(root / "config.yaml", config)
    command = [*launcher, "-m", "pinowave.cli", "fit", "--config", str(config_path), *extra]
    result = subprocess.run(
        command, cwd=root, env=_environment(tmp_path), capture_output=True, text=True, timeout=540
    )
    assert result.returncode == 0, f"{name} run failed:\n{result.stdout[-3000:]}\n{result.stderr[-6000:]}"
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name(name)
    assert experiment is not None, f"{name}: no MLflow experiment was created"
    runs = client.search_runs([experiment.experiment_id])
    return client, runs, root / "checkpoints"


def _history(client, run_id: str, key: str) -> dict[int, float]:
    return {m.step: m.value for m in client.get_metric_history(run_id, key)}


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_ddp_matches_single_process(tmp_path, monkeypatch):
    monkeypatch.setattr(fixtures, "SPLITS", SPLITS)
    store = fixtures.write_store(tmp_path / "store.h5")

    single_client, single_runs, single_ckpt = _fit(
        tmp_path, "single", store, GLOBAL_BATCH, [sys.executable], []
    )
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone",
                f"--nproc-per-node={WORLD_SIZE}"]
    ddp_client, ddp_runs, ddp_ckpt = _fit(
        tmp_path, "ddp", store, GLOBAL_BATCH // WORLD_SIZE, torchrun,
        ["--trainer", str(DDP_CONFIG), "--trainer.accelerator=cpu", f"--trainer.devices={WORLD_SIZE}"],
    )

    # rank 0 alone tracks and checkpoints
    assert len(single_runs) == 1
    assert len(ddp_runs) == 1, f"DDP made {len(ddp_runs)} MLflow runs, expected one (rank 0)"
    ddp_run = ddp_runs[0]
    assert ddp_run.data.params.get("trainer.devices") == str(WORLD_SIZE)
    folders = [p for p in ddp_ckpt.iterdir() if p.is_dir()]
    assert [p.name for p in folders] == [ddp_run.info.run_id], f"checkpoint folders: {folders}"
    assert list(folders[0].glob("best-*.ckpt")), "no best checkpoint"

    single_run = single_runs[0]
    for key in COMPARED:
        single = _history(single_client, single_run.info.run_id, key)
        ddp = _history(ddp_client, ddp_run.info.run_id, key)
        assert sorted(single) == list(range(EPOCHS)), f"{key}: single-process steps {sorted(single)}"
        assert sorted(ddp) == sorted(single), f"{key}: DDP steps {sorted(ddp)}"
        for epoch in single:
            assert ddp[epoch] == pytest.approx(single[epoch], rel=1e-5, abs=1e-7), (
                f"{key} at epoch {epoch}: DDP {ddp[epoch]!r} vs single process {single[epoch]!r}"
            )
    # the runs trained: the second epoch's validation loss differs from the first
    first = _history(single_client, single_run.info.run_id, "val/loss")
    assert first[1] != first[0]
