"""The loss variants beyond the paper: a predicted surface potential and loss balancing."""

from __future__ import annotations

import math

import pytest
import torch
from _training_fixtures import write_store
from lightning.pytorch import Trainer

from pinowave.data.datamodule import WaveDataModule
from pinowave.models import PINO, count_weights
from pinowave.physics.constants import GRAVITY
from pinowave.physics.hosm import simulate
from pinowave.physics.spectrum import linear_sea_state
from pinowave.sensors import buoy_indices, buoy_series
from pinowave.training.balancing import ReLoBraLo
from pinowave.training.loss import LossInputError, PINOLoss
from pinowave.training.module import PINOModule
from pinowave.training.reconstructor import WaveReconstructor

NX, SAVED, DX, DT, DEPTH, STEPS = 256, 240, 3.90625, 0.2, 500.0, 160
PHYSICS = ("kinematic", "dynamic")


@pytest.fixture(scope="module")
def nonlinear_sea():
    """A steep HOSM sea (eps = 0.1, Lp = 100 m): the true (eta, Phi^s), (1, SAVED, STEPS)."""
    eta0, phis0 = linear_sea_state(100.0, 0.10, nx=NX, dx=DX, depth=DEPTH, seed=5)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # thousands of small FFTs: intra-op threads only spin
    try:
        eta, phis = simulate(eta0, phis0, dx=DX, depth=DEPTH, order=4, t_out=DT * torch.arange(STEPS, dtype=torch.float64))
    finally:
        torch.set_num_threads(threads)
    eta, phis = eta[:SAVED][None], phis[:SAVED][None]  # a window of the periodic domain, as saved
    sensors = buoy_indices(SAVED)
    return eta, phis, buoy_series(eta, sensors), sensors


def physics_terms(eta, phis, cal, sensors, **options):
    terms = PINOLoss(DX, DT, DEPTH, potential_window_alpha=0.5, **options)(eta, cal, sensors, phis=phis)
    return {name: float(terms[name]) for name in PHYSICS}


def test_the_true_pair_satisfies_the_loss_far_better_than_the_linear_construction(nonlinear_sea):
    eta, phis, cal, sensors = nonlinear_sea
    true = physics_terms(eta, phis, cal, sensors)
    linear = physics_terms(eta, None, cal, sensors)
    print(f"\ntrue pair {true}, true eta with linear Phi^s {linear}")
    # the linear construction is the bias of the paper's loss: the truth does not minimise it
    assert linear["dynamic"] > 10 * true["dynamic"] and linear["kinematic"] > 5 * true["kinematic"]
    # small against the size of each condition's terms (divided by N_norm = mean eta^2 as the
    # loss is): eta_t ~ omega_p eta in the kinematic one, g eta in the dynamic one
    omega_p_squared = GRAVITY * 2 * math.pi / 100.0
    assert true["kinematic"] < 1e-2 * omega_p_squared and true["dynamic"] < 1e-3 * GRAVITY**2


@pytest.mark.parametrize(
    "perturbation",
    ["phis x1.3", "phis shifted 1 s in time", "phis shifted 5 m in x", "eta x1.3"],
)
def test_a_scaled_or_shifted_pair_violates_the_surface_conditions(nonlinear_sea, perturbation):
    eta, phis, cal, sensors = nonlinear_sea
    true = physics_terms(eta, phis, cal, sensors)
    if perturbation == "phis x1.3":
        phis = 1.3 * phis
    elif perturbation == "phis shifted 1 s in time":
        phis = torch.roll(phis, shifts=round(1.0 / DT), dims=-1)
    elif perturbation == "phis shifted 5 m in x":
        phis = torch.roll(phis, shifts=round(5.0 / DX), dims=-2)
    else:
        eta = 1.3 * eta
    perturbed = physics_terms(eta, phis, cal, sensors)
    assert max(perturbed[name] / true[name] for name in PHYSICS) > 50, (perturbed, true)


@pytest.mark.parametrize("surface_potential", ["network", "linear_plus_network"])
def test_gradients_reach_both_outputs(surface_potential):
    network = PINO("buoy", 5, 48, 40, layers=1, modes=6, width=4, padding=4, outputs=2).double()
    reconstructor = WaveReconstructor(network, dx=DX, depth=DEPTH, window_alpha=0.5, surface_potential=surface_potential)
    measurements = torch.randn(2, 5, 40, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    eta, phis = reconstructor.reconstruct(measurements)
    # each output channel is its own row of the last layer of Q: both must get gradients
    last = network.project[-1]
    for field in (eta, phis):
        last.weight.grad = None
        field.square().sum().backward(retain_graph=True)
        assert last.weight.grad is not None and bool(torch.isfinite(last.weight.grad).all())
    probe = torch.randn(eta.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    eta_only, phis_only = (
        torch.autograd.grad((probe * field).sum(), last.weight, retain_graph=True)[0] for field in (eta, phis)
    )
    assert eta_only[1].abs().max() == 0 and eta_only[0].abs().max() > 0  # eta is channel 0 alone
    assert phis_only[1].abs().max() > 0
    # the free constant of Phi^s is pinned: the network channel has no space-time mean
    channel = phis if surface_potential == "network" else phis - reconstructor.linear_potential(eta)
    assert channel.mean(dim=(-2, -1)).abs().max() < 1e-12
    assert count_weights(network) == count_weights(PINO("buoy", 5, 48, 40, 1, 6, 4, 4)) + 33


def test_relobralo_gives_a_stalling_term_more_weight_and_keeps_the_sum():
    balancer = ReLoBraLo(["falling", "stalling"], alpha=0.9, lookback=1.0, temperature=0.1)
    for step in range(30):
        balancer.update({"falling": torch.tensor(0.9**step), "stalling": torch.tensor(1.0)})
    weights = balancer.weights()
    # steady state of lambda = alpha lambda + (1 - alpha) bal: 2 sigmoid((1 - 0.9) / T) = 1.46
    steady = 2 / (1 + math.exp(-(1 - 0.9) / 0.1))
    assert weights["stalling"] == pytest.approx(steady, rel=0.03) and 0 < weights["falling"] < 1
    assert sum(weights.values()) == pytest.approx(2.0)
    # a non-finite step leaves the state alone instead of poisoning it
    balancer.update({"falling": torch.tensor(float("nan")), "stalling": torch.tensor(1.0)})
    assert balancer.weights() == weights


def test_relobralo_waits_for_its_warmup_and_takes_its_reference_there():
    balancer = ReLoBraLo(["a", "b"], alpha=0.5, lookback=0.0, temperature=1.0, warmup=3)
    for step in range(3):  # a term that starts near zero and grows, as a PINO's physics terms
        balancer.update({"a": torch.tensor(1e-6 * 10**step), "b": torch.tensor(1.0)})
        assert balancer.weights() == {"a": 1.0, "b": 1.0}
    balancer.update({"a": torch.tensor(0.1, dtype=torch.float64), "b": torch.tensor(1.0, dtype=torch.float64)})
    assert balancer.initial_losses.tolist() == [0.1, 1.0]
    assert balancer.weights() == pytest.approx({"a": 1.0, "b": 1.0})  # no growth seen since the reference


def test_relobralo_resumes_exactly_from_its_state_dict():
    def losses(step):
        return {"a": torch.tensor(1.0 / (1 + step)), "b": torch.tensor(2.0 + math.sin(step))}

    uninterrupted = ReLoBraLo(["a", "b"], alpha=0.5, lookback=0.5)
    for step in range(20):
        uninterrupted.update(losses(step))
    first = ReLoBraLo(["a", "b"], alpha=0.5, lookback=0.5)
    for step in range(10):
        first.update(losses(step))
    resumed = ReLoBraLo(["a", "b"], alpha=0.5, lookback=0.5)
    resumed.load_state_dict(first.state_dict())
    for step in range(10, 20):
        resumed.update(losses(step))
    assert resumed.weights() == uninterrupted.weights()


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return WaveDataModule(str(write_store(tmp_path_factory.mktemp("data") / "tiny.h5")), batch_size=3)


def tiny_module(data, **options):
    sizes = {name: getattr(data, name) for name in ("case", "n_sensors", "nx", "nt", "dx", "dt", "depth")}
    return PINOModule(**sizes, layers=1, modes=4, width=4, padding=4, **options)


@pytest.mark.filterwarnings("ignore:The '.*dataloader' does not have many workers")
@pytest.mark.parametrize("surface_potential", ["linear", "network", "linear_plus_network"])
def test_a_short_balanced_run_keeps_its_weights_finite_and_positive(data, tmp_path, surface_potential):
    module = tiny_module(data, loss_balancing="relobralo", surface_potential=surface_potential, lr=1e-2, balancing_warmup=2)
    trainer = Trainer(
        accelerator="cpu",
        max_epochs=3,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        enable_checkpointing=False,
        default_root_dir=str(tmp_path),
    )
    trainer.fit(module, datamodule=data)
    balancer = module.loss_fn.balancer
    assert int(balancer.steps) == 3 * len(data.train_dataloader())
    weights = module.loss_fn.effective_weights()
    assert all(math.isfinite(value) and value > 0 for value in weights.values()), weights
    assert weights != {"sensor": 1.0, "kinematic": 1.0, "dynamic": 1.0, "regularization": 0.25}  # it moved
    logged = {key: float(value) for key, value in trainer.callback_metrics.items() if key.startswith("train/weight_")}
    assert logged == pytest.approx({f"train/weight_{name}": value for name, value in weights.items()}, rel=1e-5)
    # validation leaves the weights alone, and its loss is the configured, unbalanced total
    steps = int(balancer.steps)
    [validated] = trainer.validate(module, datamodule=data, verbose=False)
    assert int(balancer.steps) == steps
    configured = {"sensor": 1.0, "kinematic": 1.0, "dynamic": 1.0, "regularization": 0.25}
    unbalanced = sum(weight * validated[f"val/{name}"] for name, weight in configured.items())
    assert validated["val/loss"] == pytest.approx(unbalanced, rel=1e-5)
    # the Phi^s of the metrics is the model's own
    data.setup("test")
    batch = next(iter(data.test_dataloader()))
    eta, phis = module.reconstructor.fields(batch["input"])
    linear = module.reconstructor.linear_potential(eta)
    assert torch.equal(phis, linear) == (surface_potential == "linear")


@pytest.mark.parametrize(
    ("options", "key"),
    [
        ({"loss_balancing": "softmax"}, "loss_balancing"),
        ({"loss_balancing": "relobralo", "balancing_alpha": 1.5}, "balancing_alpha"),
        ({"loss_balancing": "relobralo", "balancing_lookback": -0.1}, "balancing_lookback"),
        ({"loss_balancing": "relobralo", "balancing_temperature": 0.0}, "balancing_temperature"),
        ({"loss_balancing": "relobralo", "balancing_warmup": -1}, "balancing_warmup"),
        ({"surface_potential": "nonlinear"}, "surface_potential"),
    ],
)
def test_unknown_variants_and_out_of_range_balancing_name_the_key(data, options, key):
    with pytest.raises(LossInputError, match=key) as info:
        tiny_module(data, **options)
    assert "\n" not in str(info.value)
