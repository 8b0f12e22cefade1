"""``pinowave generate``: synthetic HOSM wave fields with buoy and radar measurements.

Per sample (paper Sec. II.C.1, FACTS.md):

1. a random-phase linear JONSWAP-TMA sea on the full periodic domain
   (``physics.spectrum.linear_sea_state``), Hs = 2 epsilon / k_p;
2. ``physics.hosm.simulate`` with all modes through a relaxation of ``relaxation_periods``
   peak periods, the nonlinear terms ramped in over ``ramp_periods`` Tp (Dommermuth 2000),
   then a record of ``n_steps_out`` steps of ``dt_out`` and ``future_horizon`` seconds of
   future record; a sample that diverges (or whose energy drifts, a slow blow-up) is
   integrated again with the Hou & Li (2007) filter, escalating (``physics.stabilization``,
   docs/physics.md "Steep seas"), and its level and the energy removed are recorded;
3. the first ``saved_points`` points are kept (so the saved window is not periodic, like real
   data), buoy series and the radar's calibration buoy (the middle buoy) are read off, and
   radar snapshots are taken every ``interval`` seconds, the slope from the periodic field;
4. everything goes into the HDF5 store through the resumable ``WaveStoreWriter``.

Samples sharing a peak wavelength share the relaxation time, so they are integrated together
in batches of ``batch_size`` (split further where ``physics.steep_dt`` and
``physics.steep_order`` give the steep seas a finer HOSM step or a higher order; the worker
pool starts the costliest batches first). Every sample's phase seed (and noise seed) derives
from the base seed and (Lp, epsilon, replicate) alone, so a sample is the same whatever else
the design holds. The split is assigned over the planned design before any simulation (stratified by
(Lp, epsilon), :func:`stratified_split`); a sample that fails at every stabilisation level
is dropped (listed in the file's ``dropped_samples`` and in the report) and the others keep
their split, so the split of a sample never depends on the fate of another.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import queue
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Optional, TextIO

import numpy as np
import torch
from jsonargparse.typing import PositiveInt

from pinowave.configs import CONFIG_FOLDERS, ConfigNotFound, resolve_config
from pinowave.data.config import ConfigError, GenerationConfig
from pinowave.data.layout import SPLIT_CODES, Grid, RadarSettings, SampleMetadata, StoreLayout
from pinowave.data.writer import WaveStoreWriter
from pinowave.physics.dispersion import angular_frequency
from pinowave.physics.hosm import SimulationReport, SpectralFilter, default_time_step, simulate, wave_energy
from pinowave.physics.spectral import spectral_derivative
from pinowave.physics.spectrum import linear_sea_state
from pinowave.sensors import buoy_series, radar_snapshots, snapshot_stride

CONFIG_DIR: Path = CONFIG_FOLDERS["generation"]
"""The shipped generation configs (``paper``, ``quickstart``, ...), found by name."""


@dataclass(frozen=True)
class PlannedSample:
    """One sample of the design.

    Attributes:
        index: Position in the planned design (and in the file if nothing is dropped).
        peak_wavelength: Lp [m].
        steepness: epsilon = k_p Hs / 2.
        replicate: Number of the random-phase sample within its (Lp, epsilon).
        seed: Phase seed given to ``linear_sea_state``.
        noise_seed: Seed of the radar noise generator.
        split: 0 train, 1 val, 2 test.
    """

    index: int
    peak_wavelength: float
    steepness: float
    replicate: int
    seed: int
    noise_seed: int
    split: int

    @property
    def hs(self) -> float:
        """Requested significant wave height 2 epsilon / k_p [m], k_p = 2 pi / Lp."""
        return self.steepness * self.peak_wavelength / math.pi


@dataclass
class GenerationReport:
    """What :func:`generate_dataset` did.

    Attributes:
        path: The complete file.
        n_planned: Samples in the design.
        n_written: Samples saved (resumed ones included).
        n_resumed: Samples already present in a partial file from an earlier run.
        dropped: Planned samples that were not saved (diverged simulations).
        elapsed: Wall time of this run [s].
    """

    path: Path
    n_planned: int
    n_written: int
    n_resumed: int
    dropped: list[tuple[PlannedSample, str]]
    elapsed: float


def sample_seeds(base_seed: int, peak_wavelength: float, steepness: float, replicate: int) -> tuple[int, int]:
    """Phase and noise seeds of one sample, from the base seed and its (Lp, epsilon, replicate).

    ``numpy.random.SeedSequence`` mixes the key (Lp in mm, epsilon in 1e-6, replicate) into
    the base entropy, so seeds do not collide between neighbouring sea states and adding
    values to the design leaves the existing samples unchanged.

    Returns:
        ``(phase_seed, noise_seed)``, each in ``[0, 2^32)``.
    """
    key = (round(peak_wavelength * 1000), round(steepness * 1_000_000), replicate)
    phase, noise = np.random.SeedSequence(entropy=base_seed, spawn_key=key).generate_state(2, dtype=np.uint32)
    return int(phase), int(noise)


def _largest_remainder(fractions: Sequence[float], total: int) -> np.ndarray:
    quotas = np.asarray(fractions, dtype=np.float64) * total
    counts = np.floor(quotas + 1e-9).astype(np.int64)
    order = np.argsort(-(quotas - counts), kind="stable")  # ties go to the earlier split
    counts[order[: total - counts.sum()]] += 1
    return counts


def stratified_split(strata: Sequence[Hashable], fractions: Sequence[float], seed: int) -> np.ndarray:
    """Assign samples to splits, proportionally within every stratum and exactly overall.

    The overall counts are the fractions of the sample count rounded by largest remainder
    (1056 samples at 0.6 / 0.2 / 0.2: 634 / 211 / 211). Each stratum of size m first gets
    ``floor(f m)`` samples of every split; its remaining samples go, one per split, to the
    splits with the most places left overall, strata taken in random order. So every stratum
    holds ``floor(f m)`` or ``ceil(f m)`` samples of each split (8 samples: 4-5 / 1-2 / 1-2).
    Which samples of a stratum go where is random too.

    Args:
        strata: Stratum label of each sample (e.g. ``(Lp, epsilon)``).
        fractions: One fraction per split, summing to 1.
        seed: Seed of the random choices.

    Returns:
        int8 split codes ``(n_samples,)``, 0..len(fractions)-1.
    """
    n = len(strata)
    rng = np.random.default_rng(seed)
    fractions = np.asarray(fractions, dtype=np.float64)
    remaining = _largest_remainder(fractions, n)
    groups: dict[Hashable, list[int]] = {}
    for index, label in enumerate(strata):
        groups.setdefault(label, []).append(index)
    split = np.full(n, -1, dtype=np.int8)
    base = {label: np.floor(fractions * len(members) + 1e-9).astype(np.int64) for label, members in groups.items()}
    for counts in base.values():
        remaining -= counts
    labels = list(groups)
    for position in rng.permutation(len(labels)):
        label = labels[position]
        members = groups[label]
        counts = base[label].copy()
        for _ in range(len(members) - int(counts.sum())):
            # most places left first, random among ties; each split at most once per stratum
            candidates = [s for s in range(len(fractions)) if counts[s] == base[label][s] and remaining[s] > 0]
            if not candidates:
                candidates = [s for s in range(len(fractions)) if remaining[s] > 0]
            most = max(remaining[s] for s in candidates)
            chosen = rng.choice([s for s in candidates if remaining[s] == most])
            counts[chosen] += 1
            remaining[chosen] -= 1
        shuffled = rng.permutation(members)
        split[shuffled] = np.repeat(np.arange(len(fractions), dtype=np.int8), counts)
    return split


def plan_samples(config: GenerationConfig) -> list[PlannedSample]:
    """The design in file order: Lp outermost, then epsilon, then replicate."""
    states = config.sea_states
    keys = [
        (lp, eps, k)
        for lp in states.peak_wavelengths
        for eps in states.steepnesses
        for k in range(states.samples_per_combination)
    ]
    splits = stratified_split(
        [(lp, eps) for lp, eps, _ in keys],
        (config.split.train, config.split.val, config.split.test),
        config.split.seed,
    )
    samples = []
    for index, ((lp, eps, k), split) in enumerate(zip(keys, splits)):
        seed, noise_seed = sample_seeds(states.base_seed, lp, eps, k)
        samples.append(PlannedSample(index, lp, eps, k, seed, noise_seed, int(split)))
    return samples


def plan_batches(config: GenerationConfig, samples: Sequence[PlannedSample]) -> list[list[PlannedSample]]:
    """Groups of at most ``batch_size`` samples sharing one Lp (one relaxation time), one
    HOSM step and one HOSM order (``physics.batch_key`` of their steepness), in file order
    within each group."""
    batches: list[list[PlannedSample]] = []
    for lp in config.sea_states.peak_wavelengths:
        groups: dict[tuple[float | None, int], list[PlannedSample]] = {}
        for sample in samples:
            if sample.peak_wavelength == lp:
                groups.setdefault(config.physics.batch_key(sample.steepness), []).append(sample)
        for same_step in groups.values():
            batches.extend(same_step[i : i + config.batch_size] for i in range(0, len(same_step), config.batch_size))
    return batches


BATCH_FIXED_COST = 18
"""Samples' worth of a HOSM step's cost that does not depend on the batch size: on the paper
grid a step of 16 samples costs about half as much as one of 48 (docs/physics.md, "Performance")."""


def estimated_batch_cost(config: GenerationConfig, batch: Sequence[PlannedSample]) -> float:
    """Relative CPU time of simulating a batch: steps x (batch size + fixed cost) x M^2.

    The right-hand side of order M takes about M^2 transforms and products (M = 6 costs
    1.9-2.4x M = 4), so the estimate orders batches well enough for the worker pool to start
    the longest first, without which the steepest batch of the last Lp may run alone at the
    end while the other cores wait.
    """
    sample = batch[0]
    grid, physics = config.grid, config.physics
    step, order = physics.batch_key(sample.steepness)
    if step is None:
        top = physics.simulated_wavenumber(grid, sample.peak_wavelength)
        step = min(grid.dt_out, default_time_step(top, config.depth))
    duration = physics.relaxation_periods * peak_period(sample.peak_wavelength, config.depth) + grid.dt_out * (
        grid.n_steps_out + grid.n_steps_future
    )
    return duration / step * (len(batch) + BATCH_FIXED_COST) * order**2


def store_layout(config: GenerationConfig, samples: Sequence[PlannedSample]) -> StoreLayout:
    """The file layout of a generated dataset."""
    grid_config = config.grid
    t = np.arange(grid_config.n_steps_out) * grid_config.dt_out
    radar_config = config.sensors.radar
    radar = None
    if radar_config.enabled:
        stride = snapshot_stride(grid_config.dt_out, radar_config.interval)
        radar = RadarSettings(t=t[::stride], **radar_config.instrument())
    return StoreLayout(
        grid=Grid(x=np.arange(grid_config.saved_points) * grid_config.dx, t=t, depth=config.depth),
        metadata=SampleMetadata(
            peak_wavelength=np.array([s.peak_wavelength for s in samples], dtype=np.float64),
            steepness=np.array([s.steepness for s in samples], dtype=np.float64),
            hs=np.array([s.hs for s in samples], dtype=np.float64),
            seed=np.array([s.seed for s in samples], dtype=np.int64),
            split=np.array([s.split for s in samples], dtype=np.int8),
        ),
        buoy_index=np.array(config.buoy_grid_indices(), dtype=np.int64),
        radar=radar,
        calibration_index=config.calibration_grid_index() if radar_config.enabled else None,
        ground_truth=True,
        source="pinowave HOSM",
        generator_config=config.to_json(),
        t_future=(grid_config.n_steps_out + np.arange(grid_config.n_steps_future)) * grid_config.dt_out
        if grid_config.n_steps_future
        else None,
        stabilization=True,
    )


def peak_period(peak_wavelength: float, depth: float) -> float:
    """Tp = 2 pi / omega(k_p) [s] with k_p = 2 pi / Lp (finite-depth dispersion)."""
    return 2 * math.pi / angular_frequency(2 * math.pi / peak_wavelength, depth)


def stabilization_filter(config: GenerationConfig, peak_wavelength: float, level: int) -> SpectralFilter | None:
    """The spectral filter of stabilisation ``level`` (0: none) for a sea of peak wavelength Lp.

    Level n >= 1 filters with exp(-alpha (k / k_n)^p), k_1 the largest simulated wavenumber
    and k_n = cutoff_ratio^(n - 1) k_1 (docs/physics.md, "Steep seas").
    """
    if level == 0:
        return None
    stabilization = config.physics.stabilization
    top = config.physics.simulated_wavenumber(config.grid, peak_wavelength)
    return SpectralFilter(
        cutoff=top * stabilization.cutoff_ratio ** (level - 1),
        strength=stabilization.filter_strength,
        order=stabilization.filter_order,
    )


ENERGY_SERIES_ORDER: int = 8
"""Order of the HOSM series with which the generator measures wave energy (dealiased): at
epsilon = 0.1 on the paper grid the measured drift of an all-mode run still falls from
order 6 to 8 to 10 (1.2e-3, 7.3e-4, 2.1e-4), so a low order would blame the run for the
measure's own error (docs/physics.md)."""

ENERGY_CONFIRM_ORDER: int = 14
"""Order of the series that re-measures a sample whose 8th-order drift exceeds the tolerance
before the sample is handed to the stabilisation: at eps >= 0.10 the 8th-order series
overstates the drift by its own truncation (of the 91 untouched samples of the paper design
it put above 1e-3, the 14th-order series kept 56 there; docs/physics.md). Only those samples
pay for it."""

ENERGY_CHECK_INTERVAL: float = 4.0
"""Seconds between the saved times at which the energy is measured: the 8th-order dealiased
series costs about 0.7 s per sample at 1 s intervals on the paper grid (30 % of the
simulation), 0.18 s at 4 s; a slow blow-up grows over tens of seconds."""


def energy_change(
    eta: torch.Tensor,
    phis: torch.Tensor,
    *,
    dx: float,
    depth: float,
    stride: int,
    order: int = ENERGY_SERIES_ORDER,
) -> torch.Tensor:
    """Relative change of the wave energy at every ``stride``-th saved time of a run.

    Args:
        eta: Periodic elevation [m], ``(b, nx, nt)``.
        phis: Surface potential [m^2/s], same shape.
        dx: Grid spacing [m].
        depth: Water depth [m].
        stride: Measure every ``stride``-th time (the first one included).
        order: Order of the HOSM series of the energy (``ENERGY_SERIES_ORDER`` by default).

    Returns:
        float64 ``(b, ceil(nt / stride))`` on the CPU: (E(t) - E(t_0)) / E(t_0) at the
        times ``0, stride, 2 stride, ...``, E from the dealiased series of order ``order``
        (``physics.hosm.wave_energy``), evaluated in float64.
    """
    times = torch.arange(0, eta.shape[-1], stride, device=eta.device)
    eta, phis = eta[..., times].double(), phis[..., times].double()
    # bounded memory: the padded series of order 8 makes ~30 temporaries of b x chunk x n_pad
    chunk = max(1, 2**20 // (eta.shape[0] * eta.shape[1] * (order + 4) // 2))
    energy = torch.cat(
        [
            wave_energy(
                eta[..., i : i + chunk],
                phis[..., i : i + chunk],
                dx=dx,
                depth=depth,
                order=order,
                dim=-2,
                dealias=True,
            )
            for i in range(0, eta.shape[-1], chunk)
        ],
        dim=-1,
    )
    return ((energy - energy[:, :1]) / energy[:, :1]).cpu()


def energy_drift(
    eta: torch.Tensor,
    phis: torch.Tensor,
    *,
    dx: float,
    depth: float,
    stride: int,
    growth_only: bool = False,
    order: int = ENERGY_SERIES_ORDER,
) -> torch.Tensor:
    """Largest relative change of the wave energy over a run's saved times.

    Args:
        eta, phis, dx, depth, stride, order: As :func:`energy_change`.
        growth_only: Count only increases (for filtered runs, which lose energy by design).

    Returns:
        float64 ``(b,)``: max_t (E(t) - E(t_0)) / E(t_0) of :func:`energy_change`, in absolute
        value unless ``growth_only``.
    """
    change = energy_change(eta, phis, dx=dx, depth=depth, stride=stride, order=order)
    return (change if growth_only else change.abs()).amax(dim=-1)


class Resume(NamedTuple):
    """Where the re-runs of a batch's diverged samples go on from (``_run_batch``).

    Attributes:
        eta: Their periodic elevation of the all-mode run [m], ``(b, n_points, n_outputs)``,
            from the record's start on (non-finite after a divergence).
        phis: Their surface potential [m^2/s], the same.
        last_sound: int64 ``(b,)``: each sample's last output that passed the generator's
            check (``BatchSimulation.sound_until``).
    """

    eta: torch.Tensor
    phis: torch.Tensor
    last_sound: torch.Tensor


def simulate_periodic(
    config: GenerationConfig,
    samples: Sequence[PlannedSample],
    on_progress: Callable[[float], None] | None = None,
    level: int = 0,
    resume: Resume | None = None,
) -> SimulationReport:
    """The HOSM run of a batch of samples of the same Lp on the whole periodic domain.

    The initial linear sea, the relaxation with the ramp, and the outputs every ``dt_out``
    over the record and the future, as :func:`simulate_samples` saves them (which adds the
    sensors and the energy check); a script that needs the periodic fields (e.g. to measure
    their energy) gets exactly the generator's run.

    Args:
        config: A validated config.
        samples: Samples sharing ``peak_wavelength`` and ``physics.batch_key`` (``plan_batches``).
        on_progress: Called with the fraction of the simulated time done, after each step.
        level: Stabilisation level (0: all modes, no filter).
        resume: These samples' outputs of an earlier run and the last output at which each
            was still sound (``_run_batch``): the run goes on from the earliest of those
            outputs, at its absolute time (the ramp included), and each sample's filter acts
            from its own last sound output on; outputs up to it are the earlier run's.

    Returns:
        ``simulate``'s report: fields ``(b, n_points, n_steps_out + n_steps_future)`` in the
        config's dtype, from the start of the record on.
    """
    grid = config.grid
    lp = samples[0].peak_wavelength
    keys = {config.physics.batch_key(s.steepness) for s in samples}
    if len(keys) > 1 or any(s.peak_wavelength != lp for s in samples):
        raise ValueError(
            f"simulate_periodic: a batch needs one Lp, one HOSM step and one order, got (step, order) "
            f"{sorted(map(str, keys))}"
        )
    (step, order), = keys
    tp = peak_period(lp, config.depth)
    relaxation = config.physics.relaxation_periods * tp
    t_out = relaxation + grid.dt_out * torch.arange(grid.n_steps_out + grid.n_steps_future, dtype=torch.float64)
    resumed_at = 0 if resume is None else int(resume.last_sound.min())
    filter_start = None
    if resume is not None:
        eta0, phis0 = resume.eta[..., resumed_at], resume.phis[..., resumed_at]
        start_time = float(t_out[resumed_at])
        filter_start = t_out[resume.last_sound]
    else:
        start_time = 0.0
        eta0, phis0 = linear_sea_state(
            [s.peak_wavelength for s in samples],
            [s.steepness for s in samples],
            nx=grid.n_points,
            dx=grid.dx,
            depth=config.depth,
            seed=[s.seed for s in samples],
            gamma=config.spectrum.gamma,
            sigma_a=config.spectrum.sigma_a,
            sigma_b=config.spectrum.sigma_b,
            dtype=getattr(torch, config.dtype),
            device=torch.device(config.device),
        )
    cutoff = config.physics.max_wavenumber_factor
    end_time = float(t_out[-1])
    run = simulate(
        eta0,
        phis0,
        dx=grid.dx,
        depth=config.depth,
        order=order,
        t_out=t_out[resumed_at:],
        ramp_time=config.physics.ramp_periods * tp,
        truncation=config.physics.truncation,
        dt=step,
        on_step=None if on_progress is None else lambda t: on_progress(t / end_time),
        max_wavenumber=None if cutoff is None else cutoff * 2 * math.pi / lp,
        spectral_filter=stabilization_filter(config, lp, level),
        report=True,
        start_time=start_time,
        filter_start=filter_start,
    )
    if resume is None:
        return run
    # Up to its last sound output a sample is the earlier run: the re-run computed it again,
    # but only to round-off (it starts from saved fields, whose rfft is not the exact state).
    earlier = torch.arange(len(t_out), device=run.eta.device)[None, :] <= resume.last_sound.to(run.eta.device)[:, None]
    eta, phis = (
        torch.where(earlier[:, None, :], before.to(new.dtype), torch.cat([before[..., :resumed_at], new], dim=-1))
        for before, new in ((resume.eta, run.eta), (resume.phis, run.phis))
    )
    return run._replace(eta=eta, phis=phis)



@dataclass
class BatchSimulation:
    """One batch simulated at one stabilisation level and measured (:func:`simulate_samples`).

    Attributes:
        fields: The store fields of the batch, float32 numpy arrays with a leading batch axis
            (zeros for diverged samples, whose rows the caller discards), plus
            ``energy_drift`` (float64 ``(b,)``, see :func:`energy_drift`).
        diverged: bool ``(b,)``: the sample diverged, or its energy drifted beyond the tolerance.
        divergence_time: ``(b,)``: when ``simulate`` saw it diverge [s of simulated time,
            relaxation included]; NaN for the others.
        energy_removed: ``(b,)``: energy the filter removed, relative to each sample's
            quadratic energy when its filter started (``simulate(filter_start=...)``).
        periodic: The periodic ``(eta, phis)`` outputs from the start of the record on, each
            ``(b, n_points, n_steps_out + n_steps_future)``, non-finite after a divergence:
            where a re-run goes on from.
        sound_until: int ``(b,)``: for a diverged sample at level 0, the last output (counted
            from the record's start) at which its run still passed the generator's check: an
            energy check (every ``ENERGY_CHECK_INTERVAL`` s) within the tolerance, with every
            output up to it finite. -1 where none did (and for the other samples).
    """

    fields: dict[str, np.ndarray]
    diverged: np.ndarray
    divergence_time: np.ndarray
    energy_removed: np.ndarray
    periodic: tuple[torch.Tensor, torch.Tensor]
    sound_until: np.ndarray


def simulate_samples(
    config: GenerationConfig,
    samples: Sequence[PlannedSample],
    on_progress: Callable[[float], None] | None = None,
    level: int = 0,
    resume: Resume | None = None,
) -> BatchSimulation:
    """Simulate one batch of samples of the same Lp at one stabilisation level and measure them.

    A diverged sample is frozen by ``simulate``, so the others are exactly what they would be
    without it.

    Args:
        config: A validated config.
        samples: Samples sharing ``peak_wavelength``.
        on_progress: Called with the fraction of the simulated time done, after each step.
        level: Stabilisation level (0: all modes, no filter; see :func:`stabilization_filter`).
        resume: As :func:`simulate_periodic`: go on from an earlier run's outputs.
    """
    grid = config.grid
    device = torch.device(config.device)
    dtype = getattr(torch, config.dtype)
    n_record, n_future = grid.n_steps_out, grid.n_steps_future
    run = simulate_periodic(config, samples, on_progress, level, resume)
    eta, phis = run.eta, run.phis
    diverged = run.diverged.numpy().copy()
    divergence_time = run.divergence_time.numpy().copy()
    # a sample that stayed below the energy threshold but still produced non-finite values
    finite_outputs = (torch.isfinite(eta).all(dim=1) & torch.isfinite(phis).all(dim=1)).cpu().numpy()
    diverged |= ~finite_outputs.all(axis=1)
    blew_up = diverged.copy()
    # Zero the non-finite outputs of blown-up samples so that the measurements below stay finite.
    eta = torch.nan_to_num(eta, nan=0.0, posinf=0.0, neginf=0.0)
    phis = torch.nan_to_num(phis, nan=0.0, posinf=0.0, neginf=0.0)
    stride = max(1, round(ENERGY_CHECK_INTERVAL / grid.dt_out))
    measure = {"dx": grid.dx, "depth": config.depth, "stride": stride}
    change = energy_change(eta, phis, **measure).numpy()
    # filtered runs lose energy by design: only a growth counts there
    size = change if level > 0 else np.abs(change)
    stabilization = config.physics.stabilization
    tolerance = stabilization.growth_tolerance if level > 0 else stabilization.energy_tolerance
    n_outputs = eta.shape[-1]
    checks = np.arange(0, n_outputs, stride)
    # a check is a measurement of the sea only while every output up to it is finite
    before_blow_up = np.logical_and.accumulate(finite_outputs, axis=1)[:, checks]
    if level > 0:
        # a filtered run that blew up goes to the next level whatever its checks say
        before_blow_up[blew_up] = False
    if tolerance is not None:
        # the converged series decides, also where a blown-up run's last passed check lies
        suspects = np.flatnonzero(np.where(before_blow_up, size, 0.0).max(axis=1) > tolerance)
        if suspects.size:
            rows = torch.as_tensor(suspects, device=eta.device)
            change[suspects] = energy_change(eta[rows], phis[rows], **measure, order=ENERGY_CONFIRM_ORDER).numpy()
            size = change if level > 0 else np.abs(change)
    drift = size.max(axis=1)
    drift[blew_up] = math.nan
    if tolerance is not None:
        # the run has not diverged, but its invariant is gone
        diverged |= drift > tolerance
    sound_until = np.full(len(samples), -1)
    if level == 0:
        limit = math.inf if tolerance is None else tolerance
        # a check passes while it and every check before it measure the sea within the tolerance
        passed = np.logical_and.accumulate(before_blow_up & ~(size > limit), axis=1).sum(axis=1)
        sound_until = np.where(diverged & (passed > 0), checks[np.maximum(passed - 1, 0)], -1)
    window = slice(0, grid.saved_points)
    fields: dict[str, torch.Tensor] = {}
    if n_future:
        fields["eta_future"] = eta[..., window, n_record:]
        fields["phis_future"] = phis[..., window, n_record:]
    eta, phis = eta[..., :n_record], phis[..., :n_record]
    # The simulated field is periodic, so its spectral slope is exact (no taper needed); the
    # radar sees the true surface slope, also at the edges of the saved window.
    slope = spectral_derivative(eta, grid.dx, dim=-2)
    eta, phis, slope = eta[..., window, :], phis[..., window, :], slope[..., window, :]
    buoys = torch.as_tensor(config.buoy_grid_indices(), device=device)
    fields.update(buoy_eta=buoy_series(eta, buoys), eta=eta, phis=phis)
    radar = config.sensors.radar
    if radar.enabled:
        x = torch.arange(grid.saved_points, dtype=dtype, device=device) * grid.dx
        fields["calibration_eta"] = eta[..., config.calibration_grid_index(), :]
        # one call per sample: each sample's noise comes from its own seeded generator
        fields["radar_intensity"] = torch.stack(
            [
                radar_snapshots(
                    eta[i],
                    x,
                    dt=grid.dt_out,
                    interval=radar.interval,
                    antenna_height=radar.antenna_height,
                    c1=radar.c1,
                    c2=radar.c2,
                    slope=slope[i],
                    noise_std=radar.noise_std,
                    generator=torch.Generator(device=device).manual_seed(sample.noise_seed)
                    if radar.noise_std > 0
                    else None,
                )
                for i, sample in enumerate(samples)
            ]
        )
    arrays = {name: values.detach().to("cpu", torch.float32).numpy() for name, values in fields.items()}
    arrays["energy_drift"] = drift
    return BatchSimulation(
        arrays, diverged, divergence_time, run.energy_removed.numpy().copy(), (run.eta, run.phis), sound_until
    )


def _divergence_reason(time_s: float, drift: float, level: int) -> str:
    tried = f", also with stabilisation levels 1 to {level}" if level > 0 else ""
    if math.isfinite(time_s):
        return f"simulation diverged at t = {time_s:.2f} s of simulated time (relaxation included){tried}"
    if math.isfinite(drift):
        return f"wave energy changed by {drift:.2g} over the saved record (a slow blow-up){tried}"
    return f"simulation diverged (non-finite fields){tried}"


@dataclass
class _BatchResult:
    """Outcome of one batch: the samples that made it with their fields, and the dropped ones.

    ``fields`` includes ``stabilization_level`` (int8) and ``energy_removed`` (float64), one
    value per kept sample, in the order of ``kept``.
    """

    kept: list[PlannedSample]
    fields: dict[str, np.ndarray] | None
    dropped: list[tuple[PlannedSample, str]]


def _run_batch(
    config: GenerationConfig, batch: list[PlannedSample], on_progress: Callable[[float], None] | None = None
) -> _BatchResult:
    """Simulate a batch with all modes; give each diverged sample the next stabilisation level.

    Samples that survive a level are final, so a sample the all-mode run survives is exactly
    the all-mode run of its batch. Only the diverged ones are integrated again, with the next
    filter, and each stays its all-mode run for as long as that run passed the generator's
    check: the filter acts from the last energy check within the tolerance on (the unfiltered
    sea is the reference, docs/physics.md). They go on together, in one run from the earliest
    of those points. A sample whose all-mode run failed before the record starts starts again
    from t = 0, in a run of its own. A sample that diverges at the last level (or at level 0
    with the stabilisation disabled) is dropped.
    """
    last_level = config.physics.stabilization_levels(config.grid, batch[0].peak_wavelength)
    pending = list(batch)
    # per pending sample: (eta, phis, last sound output) of its all-mode run, or None (t = 0)
    resumes: list[tuple[torch.Tensor, torch.Tensor, int] | None] = [None] * len(pending)
    kept: list[PlannedSample] = []
    parts: list[dict[str, np.ndarray]] = []
    dropped: list[tuple[PlannedSample, str]] = []
    for level in range(last_level + 1):
        groups = [[i for i, r in enumerate(resumes) if r is not None], [i for i, r in enumerate(resumes) if r is None]]
        next_pending: list[PlannedSample] = []
        next_resumes: list[tuple[torch.Tensor, torch.Tensor, int] | None] = []
        for rows in filter(None, groups):
            samples = [pending[i] for i in rows]
            resume = None
            if resumes[rows[0]] is not None:
                eta, phis, last = zip(*(resumes[i] for i in rows))
                resume = Resume(torch.stack(eta), torch.stack(phis), torch.tensor(last))
            run = simulate_samples(config, samples, on_progress if level == 0 else None, level, resume)
            survivors = np.flatnonzero(~run.diverged)
            if survivors.size:
                part = {name: values[survivors] for name, values in run.fields.items()}
                part["stabilization_level"] = np.full(survivors.size, level, dtype=np.int8)
                part["energy_removed"] = run.energy_removed[survivors].astype(np.float64)
                parts.append(part)
                kept.extend(samples[i] for i in survivors)
            for i in np.flatnonzero(run.diverged):
                if level == last_level:
                    time_s, drift = float(run.divergence_time[i]), float(run.fields["energy_drift"][i])
                    dropped.append((samples[i], _divergence_reason(time_s, drift, level)))
                    continue
                next_pending.append(samples[i])
                if level > 0:
                    next_resumes.append(resumes[rows[i]])
                elif run.sound_until[i] < 0:
                    next_resumes.append(None)
                else:
                    # clones: a row of the batch's outputs would keep all of them in memory
                    eta, phis = run.periodic[0][i].clone(), run.periodic[1][i].clone()
                    next_resumes.append((eta, phis, int(run.sound_until[i])))
        pending, resumes = next_pending, next_resumes
        if not pending:
            break
    if not kept:
        return _BatchResult([], None, dropped)
    merged = {name: np.concatenate([part[name] for part in parts]) for name in parts[0]}
    return _BatchResult(kept, merged, dropped)


class WorkerError(RuntimeError):
    """A worker process of a parallel generation failed or died."""


# A small pool of our own rather than concurrent.futures.ProcessPoolExecutor, for two things
# it lacks before Python 3.14 (``terminate_workers``): stopping workers in the middle of a
# batch on Ctrl-C or SIGTERM (shutdown(cancel_futures=True) lets a running batch finish, and
# the interpreter then waits for it at exit), and workers that notice a parent killed with
# kill -9 (a pool worker blocks forever on its task queue, whose write end it holds itself).
def _worker_main(tasks: multiprocessing.Queue, results: multiprocessing.Queue) -> None:
    """Loop of a worker process: simulate the batches it is given until it gets None."""
    # Ctrl-C reaches the whole process group: only the parent handles it (and terminates us).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    parent = os.getppid()
    while True:
        try:
            job = tasks.get(timeout=2.0)
        except queue.Empty:
            if os.getppid() != parent:  # the parent was killed (kill -9): do not run on as an orphan
                return
            continue
        if job is None:
            return
        config, batch = job
        try:
            results.put((_run_batch(config, batch), None))
        except Exception:  # noqa: BLE001 - reported to the parent with its traceback
            results.put((None, traceback.format_exc()))
            return


def _run_in_workers(
    config: GenerationConfig, jobs: list[list[PlannedSample]], workers: int, save: Callable[[_BatchResult], None]
) -> None:
    """Simulate ``jobs`` in ``workers`` spawned processes; ``save`` each result as it arrives.

    Results arrive in any order: every sample has its own place in the file. A worker that
    dies (killed, or a script that starts a generation at import time without an
    ``if __name__ == "__main__":`` guard) is an error, not a hang.
    """
    context = multiprocessing.get_context("spawn")
    tasks, results = context.Queue(), context.Queue()
    processes = [
        context.Process(target=_worker_main, args=(tasks, results), daemon=True) for _ in range(min(workers, len(jobs)))
    ]
    for process in processes:
        process.start()
    for job in jobs:
        tasks.put((config, job))
    for _ in processes:
        tasks.put(None)
    try:
        for _ in jobs:
            while True:
                try:
                    result, failure = results.get(timeout=1.0)
                    break
                except queue.Empty:
                    died = [p.exitcode for p in processes if p.exitcode not in (None, 0)]
                    if not died and not all(p.exitcode is not None for p in processes):
                        continue
                try:  # a result may still be in the pipe of a worker that has just exited
                    result, failure = results.get(timeout=5.0)
                    break
                except queue.Empty:
                    raise WorkerError(
                        f"a generation worker process exited (code {died[0] if died else 0}) before finishing its "
                        "batch; a script calling generate_dataset(workers > 1) needs an if __name__ == '__main__': guard"
                    ) from None
            if failure is not None:
                raise WorkerError(f"a generation worker failed:\n{failure}")
            save(result)
    finally:
        for process in processes:
            if process.is_alive():
                process.terminate()
        for process in processes:
            process.join()


def available_cores() -> int:
    """CPU cores this process may run on: the affinity mask where the OS has one, else os.cpu_count()."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def load_config(config: GenerationConfig | str | os.PathLike[str]) -> GenerationConfig:
    """A config object, a YAML path, or the name of a shipped config (``paper``, ``quickstart``)."""
    if isinstance(config, GenerationConfig):
        config.validate("config")
        return config
    try:
        path = resolve_config(config, "generation")
    except ConfigNotFound as error:
        raise ConfigError(str(error)) from None
    return GenerationConfig.from_yaml(path)


def generate_dataset(
    config: GenerationConfig | str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    progress: bool = True,
    workers: int | None = 1,
    threads: int | None = 1,
    stream: TextIO | None = None,
) -> GenerationReport:
    """Generate (or resume generating) a dataset file.

    Args:
        config: A :class:`GenerationConfig`, a YAML path or a shipped config name.
        out: Output HDF5 path; work goes to ``out.part`` until the file is complete, and
            rerunning after an interruption resumes it.
        overwrite: Replace an existing ``out`` (at the end) and restart a partial file.
        progress: Show a progress bar with ETA (rich) and a summary line.
        workers: Processes simulating batches in parallel, one torch thread each (CPU only;
            1 = simulate in this process with torch's current thread setting; None = one per
            available core on a CPU, 1 on a GPU, what ``pinowave generate`` does by default).
            Small FFTs gain little from intra-op threads, so on a CPU ``workers = cores`` is
            fastest.
            Results agree with a single-process run to rounding, not always bit for bit.
        threads: torch intra-op threads while a single-process CPU run simulates (restored
            afterwards); None keeps the current setting. One is the default because the
            HOSM's small FFTs gain little from more and lose several-fold when other
            processes share the cores.
        stream: Text stream for progress and messages (default ``sys.stderr``).

    Returns:
        A :class:`GenerationReport`.

    Raises:
        ConfigError: Invalid config (before any work), an unavailable device, or workers > 1
            on a GPU.
        StoreError: ``out`` exists without ``overwrite``, or a partial file of another config.
    """
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    started = time.perf_counter()
    config = load_config(config)
    device = torch.device(config.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device = {config.device!r}: CUDA is not available on this machine")
    if workers is None:
        workers = available_cores() if device.type == "cpu" else 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers = {workers!r}: must be an integer >= 1 or None")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ConfigError(f"threads = {threads!r}: must be an integer >= 1 or None")
    if workers > 1 and device.type != "cpu":
        raise ConfigError(f"workers = {workers}: parallel worker processes are for device 'cpu', not {config.device!r}")
    samples = plan_samples(config)
    console = Console(file=stream or sys.stderr, highlight=False)
    # The bar and its ETA advance by the estimated work of each batch, not by its samples:
    # the steep batches cost several times more per sample and run first.
    columns = (
        TextColumn("[bold]generate[/]"),
        BarColumn(),
        TextColumn("{task.fields[samples_done]}/" + str(len(samples)) + " samples"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    with WaveStoreWriter(out, store_layout(config, samples), overwrite=overwrite) as writer:
        n_resumed = writer.n_written + len(writer.dropped)
        # only the samples still pending, in their planned batches (a resumed batch keeps the
        # composition an uninterrupted run would integrate)
        jobs = []
        for batch in plan_batches(config, samples):
            pending = [s for s, todo in zip(batch, writer.is_pending([s.index for s in batch])) if todo]
            if pending:
                jobs.append(pending)
        work = {job[0].index: estimated_batch_cost(config, job) for job in jobs}  # a job's first sample names it
        # longest first: the cores of a worker pool then finish at about the same time
        jobs.sort(key=lambda job: work[job[0].index], reverse=True)
        with Progress(*columns, console=console, disable=not progress, transient=False) as bar:
            work_total = sum(work.values()) or 1.0
            task = bar.add_task("generate", total=work_total, samples_done=n_resumed)
            log_progress = _ProgressLines(console, len(samples)) if progress else None
            work_done = 0.0

            def save(result: _BatchResult) -> None:
                nonlocal work_done
                # drop first: a crash before the write resumes with exactly the survivors,
                # the batch an uninterrupted run integrates next
                for reason in dict.fromkeys(r for _, r in result.dropped):
                    writer.drop([s.index for s, r in result.dropped if r == reason], reason)
                if result.kept:
                    writer.write([s.index for s in result.kept], **result.fields)
                first = min(s.index for s in [*result.kept, *(s for s, _ in result.dropped)])
                work_done += work[first]
                samples_done = writer.n_written + len(writer.dropped)
                bar.update(task, completed=work_done, samples_done=samples_done)
                if log_progress is not None:
                    log_progress.update(samples_done, work_done / work_total)

            if workers == 1:
                threads_before = torch.get_num_threads()
                if threads is not None and device.type == "cpu":
                    torch.set_num_threads(threads)
                try:
                    for job in jobs:

                        def show(fraction: float, before: float = work_done, size: float = work[job[0].index]) -> None:
                            bar.update(task, completed=before + fraction * size)

                        save(_run_batch(config, job, show if progress else None))
                finally:
                    torch.set_num_threads(threads_before)
            elif jobs:
                _run_in_workers(config, jobs, workers, save)
        # this run's drops and those of an interrupted earlier run, in design order
        dropped = [(samples[d.index], d.reason) for d in writer.dropped]
        n_written = writer.n_written
        path = writer.finalize()
    elapsed = time.perf_counter() - started
    for sample, reason in dropped:
        console.print(
            f"pinowave generate: dropped sample Lp = {sample.peak_wavelength:g} m, epsilon = {sample.steepness:g}, "
            f"seed = {sample.seed}: {reason}",
            soft_wrap=True,
        )
    if progress:
        split_counts = _split_counts(samples, {s.index for s, _ in dropped})
        console.print(
            f"pinowave generate: wrote {n_written} of {len(samples)} samples to {path} in {elapsed:.1f} s"
            f" ({n_resumed} resumed, {len(dropped)} dropped; split {split_counts})",
            soft_wrap=True,
        )
    return GenerationReport(path, len(samples), n_written, n_resumed, dropped, elapsed)


class _ProgressLines:
    """Plain progress lines for a log file, where rich draws no live bar.

    On a terminal the bar shows progress and this prints nothing; redirected to a file
    (``nohup ... > gen.log``), one line at most every ``interval`` seconds and one at the end.
    """

    def __init__(self, console, total: int, interval: float = 60.0) -> None:
        self.console, self.total, self.interval = console, total, interval
        self.started = self.last = time.perf_counter()

    def update(self, done: int, work_fraction: float) -> None:
        """``done`` samples of ``total`` (resumed ones included); ``work_fraction``: the share
        of this run's estimated work done, which sets the time left."""
        if self.console.is_terminal:
            return
        now = time.perf_counter()
        if now - self.last < self.interval and done < self.total:
            return
        self.last = now
        elapsed = now - self.started
        remaining = (
            f", about {elapsed / work_fraction * (1.0 - work_fraction):.0f} s left"
            if 0 < work_fraction and done < self.total
            else ""
        )
        self.console.print(
            f"pinowave generate: {done} of {self.total} samples after {elapsed:.0f} s{remaining}", soft_wrap=True
        )


def _split_counts(samples: Sequence[PlannedSample], dropped_indices: set[int]) -> str:
    counts = {name: 0 for name in SPLIT_CODES}
    names = {code: name for name, code in SPLIT_CODES.items()}
    for sample in samples:
        if sample.index not in dropped_indices:
            counts[names[sample.split]] += 1
    return " / ".join(f"{count} {name}" for name, count in counts.items())


def generate_command(
    config: str,
    out: Optional[str] = None,
    overwrite: bool = False,
    device: Optional[str] = None,
    batch_size: Optional[PositiveInt] = None,
    workers: Optional[PositiveInt] = None,
    threads: PositiveInt = 1,
    quiet: bool = False,
    print_config: bool = False,
) -> Optional[GenerationReport]:
    """Generate a synthetic HOSM dataset with buoy and radar measurements (HDF5).

    An interrupted run leaves OUT.part; rerunning the same command resumes it.

    Args:
        config: Generation config (YAML), or a shipped name: paper, quickstart.
        out: Output HDF5 file (required unless print_config).
        overwrite: Replace an existing OUT and restart a partial file.
        device: Torch device (cpu, cuda, cuda:1); overrides the config.
        batch_size: Samples integrated together; overrides the config.
        workers: CPU processes simulating in parallel, one thread each (default: one per
            available core; 1 on a GPU).
        threads: Torch threads of this process when workers is 1.
        quiet: No progress bar or summary (dropped samples are still listed).
        print_config: Print the resolved generation config (YAML, every default filled in)
            and exit without generating.

    Returns:
        The report, or None after ``print_config``.

    Raises:
        SystemExit: 130 after Ctrl-C, 143 after SIGTERM (the partial file is kept).
    """
    resolved = load_config(config)
    overrides = {key: value for key, value in (("device", device), ("batch_size", batch_size)) if value is not None}
    if overrides:
        resolved = resolved.replace(**overrides)
    if print_config:
        import yaml

        print(yaml.safe_dump(resolved.to_dict(), sort_keys=False), end="")
        return None
    if out is None:
        raise ConfigError("the following arguments are required: --out")
    # a SIGTERM (a batch scheduler, `kill`) stops the workers and keeps the partial file too
    previous_handler = None
    if threading.current_thread() is threading.main_thread():
        previous_handler = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return generate_dataset(resolved, out, overwrite=overwrite, progress=not quiet, workers=workers, threads=threads)
    except KeyboardInterrupt as interruption:
        print(
            f"pinowave generate: interrupted; {out}.part keeps the finished samples, rerun the same command to resume",
            file=sys.stderr,
        )
        raise SystemExit(143 if isinstance(interruption, _Terminated) else 130) from None
    finally:
        if previous_handler is not None:
            signal.signal(signal.SIGTERM, previous_handler)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``pinowave generate``; ``argv`` excludes the subcommand.

    Returns:
        0 on success, 2 on a bad argument, config or output path (one line on stderr), 130
        when interrupted by Ctrl-C and 143 by SIGTERM (rerun the same command to resume).
    """
    from pinowave.commands import run_command

    return run_command(
        generate_command,
        argv,
        prog="pinowave generate",
        description=generate_command.__doc__.split("\n\n")[0]
        + " --print_config prints the resolved generation config (YAML) and exits.",
        options_file=False,
    )


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C: the workers are stopped and the partial file kept."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise _Terminated()


__all__ = [
    "BatchSimulation",
    "Resume",
    "energy_change",
    "CONFIG_DIR",
    "GenerationReport",
    "PlannedSample",
    "WorkerError",
    "available_cores",
    "generate_command",
    "generate_dataset",
    "load_config",
    "main",
    "peak_period",
    "plan_batches",
    "plan_samples",
    "sample_seeds",
    "simulate_periodic",
    "simulate_samples",
    "stabilization_filter",
    "store_layout",
    "stratified_split",
]
