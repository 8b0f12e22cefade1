"""The per-sample stabilisation of steep HOSM runs, tested against the physics.

The reference is the all-mode run: a sample the all-mode run survives must come out of the
stabilised pipeline unchanged (bit for bit) and conserve its energy; a sample that diverges
with all modes must survive with the Hou & Li (2007) filter, and the energy the filter
removes must be what the run lost.
"""

from __future__ import annotations

import math

import pytest
import torch

from pinowave.data.config import StabilizationConfig
from pinowave.data.generate import energy_drift, peak_period
from pinowave.physics.constants import GRAVITY, PhysicsInputError
from pinowave.physics.hosm import SimulationDiverged, SpectralFilter, simulate, vertical_velocity
from pinowave.physics.spectrum import linear_sea_state

# A cut-down steep sea (same dx = 3.9 m and k_max = 0.79 rad/m as the paper grid, 3 peak
# wavelengths in the domain): at epsilon = 0.15 seed 4 diverges at t = 87.5 s with all
# modes, seed 0 does not (measured).
NX, LENGTH, DEPTH = 128, 500.0, 500.0
PEAK_WAVELENGTH, STEEPNESS = 166.0, 0.15
GENTLE_SEED, DIVERGING_SEED = 0, 4
K_MAX = 2 * math.pi * (NX // 2 - 1) / LENGTH


def _steep_run(seeds, **kwargs):
    tp = peak_period(PEAK_WAVELENGTH, DEPTH)
    eta0, phis0 = linear_sea_state(PEAK_WAVELENGTH, STEEPNESS, nx=NX, dx=LENGTH / NX, depth=DEPTH, seed=seeds)
    t_out = [10 * tp + 10.0 * i for i in range(11)]  # after 10 Tp, every 10 s for 100 s
    run = simulate(eta0, phis0, dx=LENGTH / NX, depth=DEPTH, t_out=t_out, ramp_time=3 * tp, **kwargs)
    return eta0, phis0, run


@pytest.fixture(scope="module")
def steep_all_modes():
    return _steep_run([GENTLE_SEED, DIVERGING_SEED], report=True)


def test_diverged_sample_is_frozen_and_reported_and_the_other_is_untouched(steep_all_modes):
    _, _, run = steep_all_modes
    assert run.diverged.tolist() == [False, True]
    assert math.isnan(run.divergence_time[0]) and 0 < run.divergence_time[1] < 200
    assert torch.isnan(run.eta[1, :, -1]).all() and torch.isfinite(run.eta[0]).all()
    assert run.energy_removed.tolist() == [0.0, 0.0]
    # the survivor is exactly the run of its batch with a harmless partner in the diverged
    # sample's place: freezing a sample never leaks into the others
    _, _, alone = _steep_run([GENTLE_SEED, GENTLE_SEED])
    assert torch.equal(run.eta[0], alone[0][0]) and torch.equal(run.phis[0], alone[1][0])


def test_raising_behaviour_is_kept():
    with pytest.raises(SimulationDiverged) as error:
        _steep_run([GENTLE_SEED, DIVERGING_SEED])
    assert error.value.sample_indices == [1]


def test_energy_is_conserved_below_breaking_and_its_loss_flags_a_slow_blow_up(steep_all_modes):
    # After the ramp (3 Tp, complete by 5 Tp < 10 Tp) the Hamiltonian is an invariant,
    # measured without aliasing and to 8th order (generate.energy_drift).
    tp = peak_period(PEAK_WAVELENGTH, DEPTH)
    eta0, phis0 = linear_sea_state(PEAK_WAVELENGTH, 0.08, nx=NX, dx=LENGTH / NX, depth=DEPTH, seed=GENTLE_SEED)
    t_out = [10 * tp + 10.0 * i for i in range(11)]
    eta, phis = simulate(eta0, phis0, dx=LENGTH / NX, depth=DEPTH, t_out=t_out, ramp_time=3 * tp)
    gentle = energy_drift(eta[None], phis[None], dx=LENGTH / NX, depth=DEPTH, stride=1).item()
    # The steep survivor keeps finite fields, but its energy wanders by percents: the
    # generator's energy criterion (default tolerance 1e-3) hands it to the stabilisation.
    _, _, run = steep_all_modes
    steep = energy_drift(run.eta[:1], run.phis[:1], dx=LENGTH / NX, depth=DEPTH, stride=1).item()
    print(f"all modes, 100 s after 10 Tp: max |dE/E| = {gentle:.1e} at epsilon 0.08, {steep:.1e} at {STEEPNESS}")
    assert gentle < 1e-3
    assert steep > StabilizationConfig().energy_tolerance


def test_hou_li_filter_stabilises_the_diverging_sample_and_accounts_for_its_energy(steep_all_modes):
    eta0, phis0, _ = steep_all_modes
    tp = peak_period(PEAK_WAVELENGTH, DEPTH)
    t_out = [10 * tp + 10.0 * i for i in range(11)]
    run = simulate(
        eta0[1:],
        phis0[1:],
        dx=LENGTH / NX,
        depth=DEPTH,
        t_out=t_out,
        ramp_time=3 * tp,
        spectral_filter=SpectralFilter(cutoff=K_MAX),
        report=True,
    )
    assert not run.diverged.any() and torch.isfinite(run.eta).all()
    removed = run.energy_removed.item()
    print(f"Hou-Li filter on the diverging sample: energy removed {removed:.2e} of the initial energy")
    assert 0 < removed < 0.1
    # the energetic waves are still there: Hs within 10 % of the requested 2 eps / k_p
    hs = 4 * run.eta[0].std(dim=0).mean().item()
    assert hs == pytest.approx(2 * STEEPNESS * PEAK_WAVELENGTH / (2 * math.pi), rel=0.1)


def test_filter_energy_record_equals_the_energy_lost_by_linear_waves():
    # Linear waves conserve their quadratic energy exactly, so whatever they lose is the filter's.
    eta0, phis0 = linear_sea_state(40.0, 0.05, nx=64, dx=2.0, depth=math.inf, seed=[1, 2])
    k_max = 2 * math.pi * 31 / 128.0
    run = simulate(
        eta0,
        phis0,
        dx=2.0,
        depth=math.inf,
        order=1,
        t_out=[0.0, 20.0],
        spectral_filter=SpectralFilter(cutoff=0.6 * k_max, strength=2.0, order=4),
        report=True,
    )
    # quadratic energy 1/2 <Phi^s W^(1)> + 1/2 g <eta^2> (wave_energy would add cubic terms)
    w1 = vertical_velocity(run.eta, run.phis, dx=2.0, depth=math.inf, order=1, dim=-2)
    energy = 0.5 * (run.phis * w1).mean(-2) + 0.5 * GRAVITY * run.eta.square().mean(-2)
    lost = 1 - energy[:, -1] / energy[:, 0]
    assert (lost > 1e-3).all()
    torch.testing.assert_close(run.energy_removed, lost.double(), rtol=1e-6, atol=1e-12)


def test_gentle_sea_report_mode_is_the_plain_run():
    eta0, phis0 = linear_sea_state(100.0, 0.05, nx=64, dx=8.0, depth=60.0, seed=[3, 4])
    plain = simulate(eta0, phis0, dx=8.0, depth=60.0, t_out=[5.0, 20.0], ramp_time=5.0)
    reported = simulate(eta0, phis0, dx=8.0, depth=60.0, t_out=[5.0, 20.0], ramp_time=5.0, report=True)
    assert torch.equal(plain[0], reported.eta) and torch.equal(plain[1], reported.phis)
    assert not reported.diverged.any()


@pytest.mark.parametrize(
    "spectral_filter, message",
    [
        (SpectralFilter(cutoff=0.0), "spectral_filter.cutoff must be a finite number > 0"),
        (SpectralFilter(cutoff=1.0, strength=-1.0), "spectral_filter.strength must be a finite number > 0"),
        (SpectralFilter(cutoff=1.0, order=1.0), "spectral_filter.order must be a finite number >= 2"),
        ((1.0, 36.0, 36.0), "spectral_filter must be a SpectralFilter or None"),
    ],
)
def test_bad_filter_is_refused(spectral_filter, message):
    field = torch.zeros(16, dtype=torch.float64)
    with pytest.raises(PhysicsInputError, match=message):
        simulate(field, field, dx=1.0, depth=10.0, t_out=[1.0], spectral_filter=spectral_filter)
