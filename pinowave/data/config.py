"""The synthetic-data generation config (``conf/data/*.yaml``), validated before any work.

The YAML mirrors :class:`GenerationConfig`; every section and key is optional and defaults to
the paper's design (FACTS.md). Unknown keys are errors (with a suggestion), so a typo never
silently falls back to a default. ``peak_wavelengths`` and ``steepnesses`` are a list, a single
number, or an inclusive range ``{start: 100, stop: 200, step: 10}``; they are stored expanded,
so two spellings of the same design are the same config.

Every problem raises :class:`ConfigError` with one line naming the file, the key and the value.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any

import torch

from pinowave.configs import (
    BOOLEAN,
    NON_NEGATIVE,
    POSITIVE,
    WATER_DEPTH,
    Constraint,
    at_least,
    build_section,
    check_declared,
    is_number,
    one_of,
    read_yaml_file,
    show_value,
    within,
)
from pinowave.errors import PinowaveError
from pinowave.physics.constants import PhysicsInputError
from pinowave.physics.hosm import TRUNCATIONS
from pinowave.sensors import RadarInstrument, buoy_indices, snapshot_stride

MIN_POINTS_PER_WAVELENGTH: float = 8.0
"""Fewest grid points per peak wavelength we accept (the spectrum then still has a resolved
tail up to about 4 k_p below the Nyquist wavenumber)."""

MAX_STEEPNESS: float = 0.2
"""Largest accepted epsilon = k_p Hs / 2: irregular seas break well below that."""

ANTENNA_CLEARANCE_HS: float = 2.0
"""The antenna must stand higher than this many Hs of the highest sea state (a crest of 2 Hs
is already a rogue wave); the radar model needs the antenna above the surface."""

DTYPES: tuple[str, ...] = ("float32", "float64")


class ConfigError(PinowaveError):
    """Invalid generation config: one line naming the source, the key and the value."""


@dataclass(frozen=True)
class GridConfig:
    """Periodic HOSM domain and the saved window.

    Attributes:
        domain_length: Length of the periodic simulation domain [m].
        n_points: Grid points of the simulation domain (dx = domain_length / n_points).
        saved_points: Points saved, the first ``saved_points`` of the domain (not periodic).
        dt_out: Saved time step [s].
        n_steps_out: Saved time steps (record length n_steps_out * dt_out).
        future_horizon: Seconds simulated and saved after the record (``eta_future``,
            ``phis_future``, the ground truth a forecast is scored against), a multiple of
            ``dt_out``; 0 for none.
    """

    domain_length: Annotated[float, POSITIVE] = 2000.0
    n_points: Annotated[int, at_least(8)] = 512
    saved_points: Annotated[int, at_least(3)] = 500
    dt_out: Annotated[float, POSITIVE] = 0.2
    n_steps_out: Annotated[int, at_least(2)] = 500
    future_horizon: Annotated[float, NON_NEGATIVE] = 0.0

    @property
    def dx(self) -> float:
        """Grid spacing [m]."""
        return self.domain_length / self.n_points

    @property
    def n_steps_future(self) -> int:
        """Saved steps of the future record, future_horizon / dt_out (validated config)."""
        return round(self.future_horizon / self.dt_out)


@dataclass(frozen=True)
class SpectrumConfig:
    """JONSWAP-TMA shape parameters (paper Sec. II.C.1)."""

    gamma: Annotated[float, POSITIVE] = 3.3
    sigma_a: Annotated[float, POSITIVE] = 0.07
    sigma_b: Annotated[float, POSITIVE] = 0.09


@dataclass(frozen=True)
class SeaStatesConfig:
    """The design: every (Lp, epsilon) combination, ``samples_per_combination`` times.

    Attributes:
        peak_wavelengths: Lp values [m].
        steepnesses: epsilon = k_p Hs / 2 values.
        samples_per_combination: Random-phase samples per (Lp, epsilon).
        base_seed: Entropy from which every sample's phase seed is derived.
    """

    peak_wavelengths: Annotated[tuple[float, ...], POSITIVE] = tuple(float(v) for v in range(100, 201, 10))
    steepnesses: Annotated[tuple[float, ...], within(0.0, MAX_STEEPNESS, low_open=True)] = tuple(
        round(0.02 + 0.01 * i, 10) for i in range(12)
    )
    samples_per_combination: Annotated[int, at_least(1)] = 8
    base_seed: Annotated[int, at_least(0)] = 0


MAX_FILTER_STRENGTH: float = 700.0
"""Largest filter strength alpha: exp(-700) is still a normal float64, beyond it the filter
is a sharp cutoff and alpha means nothing more."""

MAX_FILTER_ORDER: float = 100.0
MAX_STABILIZATION_LEVELS: int = 8
LOWEST_FILTER_CUTOFF_KP: float = 3.0
"""The strongest stabilisation level must keep every wave up to this many k_p (the energetic
waves and their second-order bound harmonics)."""


@dataclass(frozen=True)
class StabilizationConfig:
    """Per-sample fallback for steep seas that diverge with all modes (docs/physics.md).

    A sample is first simulated without any filter; only if it diverges is it simulated
    again at level 1 with the Hou & Li (2007) filter, which acts from the all-mode run's
    last passed energy check on (the sample is its all-mode run up to there; from t = 0 if
    that run diverged during the relaxation): the filter
    exp(-filter_strength (k / k_1)^filter_order) applied to every mode after each step,
    k_1 = the largest simulated wavenumber; if it diverges again, at level 2 with
    k_2 = cutoff_ratio k_1, and so on up to ``levels``. A sample that still diverges is
    dropped. The file records each sample's level (0: untouched) and the energy the filter
    removed.

    Attributes:
        enabled: false: a diverging sample is dropped at once (no fallback).
        filter_strength: alpha, in (0, 700] (Hou & Li: 36).
        filter_order: p, in [2, 100] (Hou & Li: 36).
        levels: Most escalation levels, 1 .. 8; a level whose cutoff would fall below
            3 k_p of the sea state is not used (:meth:`PhysicsConfig.stabilization_levels`).
        cutoff_ratio: k_{n+1} / k_n, in (0, 1).
        energy_tolerance: An all-mode run that does not diverge but whose wave energy over
            the saved record (and future) changes by more than this fraction of its value at
            the record's start is treated as diverging: the Hamiltonian is an invariant after
            the ramp, so a run that does not keep it is not a solution of potential flow
            (a slow blow-up, or a nearly breaking crest that the series no longer resolves).
            In (0, 1], or null to check divergence only. The energy is the 8th-order series
            evaluated without aliasing, confirmed with the 14th-order one where it exceeds
            the tolerance (docs/physics.md, "Steep seas").
        growth_tolerance: The same check for the filtered runs of levels >= 1, where only a
            growth of the energy counts (the filter removes energy by design). In (0, 1], or
            null to check divergence only.
    """

    enabled: Annotated[bool, BOOLEAN] = True
    filter_strength: Annotated[float, within(0.0, MAX_FILTER_STRENGTH, low_open=True)] = 36.0
    filter_order: Annotated[float, within(2.0, MAX_FILTER_ORDER)] = 36.0
    levels: Annotated[int, within(1, MAX_STABILIZATION_LEVELS, integer=True)] = 3
    cutoff_ratio: Annotated[float, within(0.0, 1.0, low_open=True, high_open=True)] = 0.7
    energy_tolerance: Annotated[float | None, within(0.0, 1.0, low_open=True, note=" or be null")] = 1e-3
    growth_tolerance: Annotated[float | None, within(0.0, 1.0, low_open=True, note=" or be null")] = 1e-2


KEEPS_THE_PEAK = Constraint(
    lambda value: is_number(value) and value > 1.0, "must be a number > 1 (the cutoff must keep the peak) or null"
)


def _at_least(steepness: float, threshold: float | None) -> bool:
    """Whether a steepness reaches a threshold (None: never), tolerant of the rounding of
    design values such as 0.02 + 6 * 0.01."""
    return threshold is not None and steepness >= threshold - 1e-9


@dataclass(frozen=True)
class PhysicsConfig:
    """HOSM settings.

    Attributes:
        order: Order M of the HOSM series.
        truncation: "consistent" (West et al. 1987, default) or "full" products.
        relaxation_periods: Simulated time before recording, in peak periods Tp.
        ramp_periods: Time constant T_a of the Dommermuth (2000) ramp of the nonlinear terms,
            in peak periods (the ramp is complete after about 1.5 T_a).
        dt: Largest internal HOSM time step [s], or None for the solver's default (1/20 of
            the period of the shortest kept wave); the solver shortens it to divide
            ``grid.dt_out``, so a given value must divide ``grid.dt_out``.
        steep_dt: The step [s] of the seas at least ``steep_from`` steep (None: every sea
            takes ``dt``); must divide ``grid.dt_out`` and be at most ``dt``. The error of
            the fourth-order time stepping grows with the steepness (about as eps^3.5 dt^4,
            docs/physics.md), so the gentle seas may take a longer step than the steep ones
            at the same fidelity. Samples of different steps never share a batch.
        steep_from: Steepness eps = k_p Hs / 2 from which a sea takes ``steep_dt`` and
            ``steep_order``, in (0, 1); set together with at least one of them.
        steep_order: The HOSM order M of the seas at least ``steep_order_from`` steep (None:
            every sea takes ``order``). The truncated series of order M conserves the energy only
            to an error that grows with the steepness: at M = 4 the untouched seas of
            eps >= 0.10 drift by up to 1e-2 over the run, at M = 6 ten times less (the time
            step and float64 change nothing; docs/physics.md, "The HOSM order").
            Samples of different steps or orders never share a batch.
        steep_order_from: Steepness from which a sea takes ``steep_order`` (None: from
            ``steep_from``), in (0, 1). The order's truncation error becomes large at a lower
            steepness than the step's (docs/physics.md, "The HOSM order"), so the two need
            their own thresholds.
        max_wavenumber_factor: Optional low-pass of every simulation, k <= factor * k_p
            (None, the default: every mode of the grid). It changes how the energetic waves
            evolve (at 8 k_p, SSP 4e-2 below 5 k_p against the all-mode run after 100 s at
            epsilon = 0.1), so the default keeps all modes and stabilises only the samples
            that diverge (``stabilization``).
        stabilization: The per-sample fallback for diverging steep seas.
    """

    order: Annotated[int, at_least(1)] = 4
    truncation: Annotated[str, one_of(TRUNCATIONS)] = "consistent"
    relaxation_periods: Annotated[float, NON_NEGATIVE] = 20.0
    ramp_periods: Annotated[float, NON_NEGATIVE] = 5.0
    dt: Annotated[float | None, POSITIVE] = None
    steep_dt: Annotated[float | None, POSITIVE] = None
    steep_from: Annotated[float | None, within(0.0, 1.0, low_open=True, high_open=True)] = None
    steep_order: Annotated[int | None, at_least(1)] = None
    steep_order_from: Annotated[float | None, within(0.0, 1.0, low_open=True, high_open=True)] = None
    max_wavenumber_factor: Annotated[float | None, KEEPS_THE_PEAK] = None
    stabilization: StabilizationConfig = field(default_factory=StabilizationConfig)

    def time_step(self, steepness: float) -> float | None:
        """The HOSM step [s] of a sea of steepness eps (None: the solver's default)."""
        return self.steep_dt if self.steep_dt is not None and _at_least(steepness, self.steep_from) else self.dt

    def hosm_order(self, steepness: float) -> int:
        """The HOSM order M of a sea of steepness eps."""
        threshold = self.steep_order_from if self.steep_order_from is not None else self.steep_from
        return self.steep_order if self.steep_order is not None and _at_least(steepness, threshold) else self.order

    def batch_key(self, steepness: float) -> tuple[float | None, int]:
        """What the samples of one batch share besides their Lp: (HOSM step, HOSM order)."""
        return self.time_step(steepness), self.hosm_order(steepness)

    def simulated_wavenumber(self, grid: GridConfig, peak_wavelength: float) -> float:
        """Largest wavenumber the simulation keeps [rad/m]: the grid's last mode below
        Nyquist, or the last one below ``max_wavenumber_factor`` k_p."""
        highest_mode = (grid.n_points + 1) // 2 - 1
        if self.max_wavenumber_factor is not None:
            cutoff = self.max_wavenumber_factor * 2 * math.pi / peak_wavelength
            highest_mode = min(highest_mode, math.floor(cutoff * grid.domain_length / (2 * math.pi) + 1e-9))
        return 2 * math.pi * highest_mode / grid.domain_length

    def stabilization_levels(self, grid: GridConfig, peak_wavelength: float) -> int:
        """Stabilisation levels available to a sea of peak wavelength Lp (0: none, drop on divergence).

        Level n filters at k_n = cutoff_ratio^(n - 1) k_1; only levels with k_n >= 3 k_p
        are used, so the filter never reaches the energetic waves and their second-order
        bound harmonics.
        """
        stabilization = self.stabilization
        if not stabilization.enabled:
            return 0
        top = self.simulated_wavenumber(grid, peak_wavelength)
        floor = LOWEST_FILTER_CUTOFF_KP * 2 * math.pi / peak_wavelength
        cutoffs = [top * stabilization.cutoff_ratio ** (level - 1) for level in range(1, stabilization.levels + 1)]
        return sum(1 for cutoff in cutoffs if cutoff >= floor)


@dataclass(frozen=True)
class RadarConfig(RadarInstrument):
    """Synthetic X-band radar: the instrument's settings (:class:`RadarInstrument`; the
    ``interval`` a multiple of ``grid.dt_out``) and whether to generate it.

    Attributes:
        enabled: Whether radar snapshots (and the calibration buoy series) are generated.
    """

    enabled: Annotated[bool, BOOLEAN] = True


@dataclass(frozen=True)
class SensorsConfig:
    """Buoys and radar.

    Attributes:
        n_buoys: Buoys at ``buoy_indices(saved_points, n_buoys)`` (ignored with
            ``buoy_positions``); the calibration buoy of the radar case is the middle one.
        buoy_positions: Explicit buoy positions [m] inside the saved window, snapped to the
            nearest grid point; None for the default layout.
        radar: Radar settings.
    """

    n_buoys: Annotated[int, at_least(1)] = 5
    buoy_positions: tuple[float, ...] | None = None
    radar: RadarConfig = field(default_factory=RadarConfig)


@dataclass(frozen=True)
class SplitConfig:
    """Fractions of the train / val / test split, stratified by (Lp, epsilon)."""

    train: Annotated[float, NON_NEGATIVE] = 0.6
    val: Annotated[float, NON_NEGATIVE] = 0.2
    test: Annotated[float, NON_NEGATIVE] = 0.2
    seed: Annotated[int, at_least(0)] = 0


@dataclass(frozen=True)
class GenerationConfig:
    """Everything ``pinowave generate`` needs; the defaults are the paper's 1056 samples.

    Attributes:
        grid: Simulation domain and saved window.
        depth: Water depth [m] (``.inf`` in YAML for deep water).
        spectrum: JONSWAP-TMA shape.
        sea_states: The (Lp, epsilon, replicate) design and its seeds.
        physics: HOSM settings.
        sensors: Buoys and radar.
        split: Split fractions and seed.
        batch_size: Samples of one Lp integrated together.
        dtype: Simulation precision ("float64" or "float32"); the file stores float32.
        device: Torch device of the simulation ("cpu", "cuda", "cuda:1", ...).
    """

    grid: GridConfig = field(default_factory=GridConfig)
    depth: Annotated[float, WATER_DEPTH] = 500.0
    spectrum: SpectrumConfig = field(default_factory=SpectrumConfig)
    sea_states: SeaStatesConfig = field(default_factory=SeaStatesConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    batch_size: Annotated[int, at_least(1)] = 16
    dtype: Annotated[str, one_of(DTYPES)] = "float64"
    device: str = "cpu"

    # ------------------------------------------------------------------ derived
    @property
    def n_samples(self) -> int:
        """Planned samples: combinations times samples per combination."""
        states = self.sea_states
        return len(states.peak_wavelengths) * len(states.steepnesses) * states.samples_per_combination

    def buoy_grid_indices(self) -> list[int]:
        """Buoy indices into the saved window (validated config)."""
        grid = self.grid
        if self.sensors.buoy_positions is None:
            return buoy_indices(grid.saved_points, self.sensors.n_buoys).tolist()
        return [round(position / grid.dx) for position in self.sensors.buoy_positions]

    def calibration_grid_index(self) -> int:
        """The calibration buoy of the radar case: the middle buoy."""
        indices = self.buoy_grid_indices()
        return indices[len(indices) // 2]

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (lists for tuples), the form stored in the file."""
        return _to_plain(dataclasses.asdict(self))

    def to_json(self) -> str:
        """Canonical JSON (sorted keys): equal configs give equal strings."""
        return json.dumps(self.to_dict(), sort_keys=True)

    def replace(self, **changes: Any) -> GenerationConfig:
        """A validated copy with top-level fields changed (e.g. ``batch_size``, ``device``)."""
        updated = dataclasses.replace(self, **changes)
        updated.validate("overrides")
        return updated

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, source: str = "config") -> GenerationConfig:
        """Build and validate a config from nested mappings (as loaded from YAML).

        Raises:
            ConfigError: On an unknown key, a value of the wrong type, or a failed check.
        """
        config = build_section(
            cls,
            data,
            source,
            ConfigError,
            parsers={
                "peak_wavelengths": lambda value, key: _expand_values(value, key, source),
                "steepnesses": lambda value, key: _expand_values(value, key, source),
                "buoy_positions": lambda value, key: None if value is None else _expand_values(value, key, source),
            },
        )
        config.validate(source)
        return config

    @classmethod
    def from_yaml(cls, path: str | os.PathLike[str]) -> GenerationConfig:
        """Load and validate a YAML file.

        Raises:
            ConfigError: If the file is missing, not YAML, not a mapping, or invalid.
        """
        source = str(path)
        data = read_yaml_file(path, ConfigError)
        if data is not None and not isinstance(data, Mapping):
            raise ConfigError(f"{source}: expected a mapping of config sections, got {type(data).__name__}")
        return cls.from_dict(data, source)

    @classmethod
    def from_json(cls, text: str, source: str = "generator_config") -> GenerationConfig:
        """Rebuild a config from :meth:`to_json` (e.g. a store's ``generator_config``)."""
        return cls.from_dict(json.loads(text), source)

    # ------------------------------------------------------------------ checks
    def validate(self, source: str = "config") -> None:
        """Check every value; raise :class:`ConfigError` at the first problem.

        Args:
            source: Where the config came from, for the message (a file name).
        """

        def fail(key: str, value: Any, reason: str) -> typing.NoReturn:
            raise ConfigError(f"{source}: {key} = {show_value(value)}: {reason}")

        check_declared(self, fail)
        grid = self.grid
        if grid.saved_points > grid.n_points:
            fail("grid.saved_points", grid.saved_points, f"more than grid.n_points = {grid.n_points}")
        if grid.future_horizon > 0 and not _is_multiple(grid.future_horizon, grid.dt_out):
            fail(
                "grid.future_horizon",
                grid.future_horizon,
                f"cannot be saved: not a multiple of the output step grid.dt_out = {grid.dt_out:g} s",
            )

        states = self.sea_states
        for key, values in (
            ("sea_states.peak_wavelengths", states.peak_wavelengths),
            ("sea_states.steepnesses", states.steepnesses),
        ):
            if not values:
                fail(key, list(values), "needs at least one value")
            if len(set(values)) != len(values):
                fail(key, list(values), "values repeat")
        shortest = MIN_POINTS_PER_WAVELENGTH * grid.dx
        for wavelength in states.peak_wavelengths:
            if wavelength < shortest:
                fail(
                    "sea_states.peak_wavelengths",
                    wavelength,
                    f"not resolved by the grid: fewer than {MIN_POINTS_PER_WAVELENGTH:g} points per wavelength "
                    f"(dx = {grid.dx:g} m, need Lp >= {shortest:g} m)",
                )
            if wavelength > grid.domain_length:
                fail(
                    "sea_states.peak_wavelengths",
                    wavelength,
                    f"longer than the domain (grid.domain_length = {grid.domain_length:g} m)",
                )

        physics = self.physics
        if physics.dt is not None and not _is_multiple(grid.dt_out, physics.dt):
            fail("grid.dt_out", grid.dt_out, f"not a multiple of the HOSM step physics.dt = {physics.dt:g} s")
        if physics.steep_order_from is not None and physics.steep_order is None:
            fail("physics.steep_order", None, "must be set together with physics.steep_order_from")
        # steep_from sets the step's threshold, and the order's unless steep_order_from does
        uses_steep_from = [
            name
            for name, used in (
                ("steep_dt", physics.steep_dt is not None),
                ("steep_order", physics.steep_order is not None and physics.steep_order_from is None),
            )
            if used
        ]
        if physics.steep_from is None and uses_steep_from:
            fail("physics.steep_from", None, f"must be set together with physics.{uses_steep_from[0]}")
        if physics.steep_from is not None and not uses_steep_from:
            fail("physics.steep_dt", None, "must be set together with physics.steep_from (or physics.steep_order)")
        if physics.steep_dt is not None:
            if not _is_multiple(grid.dt_out, physics.steep_dt):
                fail("physics.steep_dt", physics.steep_dt, f"does not divide grid.dt_out = {grid.dt_out:g} s")
            if physics.dt is not None and physics.steep_dt > physics.dt:
                fail("physics.steep_dt", physics.steep_dt, f"longer than physics.dt = {physics.dt:g} s")

        sensors = self.sensors
        if sensors.buoy_positions is None:
            try:
                buoy_indices(grid.saved_points, sensors.n_buoys)
            except PhysicsInputError:
                fail(
                    "sensors.n_buoys",
                    sensors.n_buoys,
                    f"more buoys than points in the central region of {grid.saved_points} saved points",
                )
        else:
            if not sensors.buoy_positions:
                fail("sensors.buoy_positions", [], "needs at least one position (or null for the default layout)")
            for position in sensors.buoy_positions:
                if not is_number(position) or not 0 <= position <= (grid.saved_points - 1) * grid.dx:
                    fail(
                        "sensors.buoy_positions",
                        position,
                        f"outside the saved window [0, {(grid.saved_points - 1) * grid.dx:g}] m",
                    )
            snapped = self.buoy_grid_indices()
            if any(b <= a for a, b in itertools.pairwise(snapped)):
                fail(
                    "sensors.buoy_positions",
                    list(sensors.buoy_positions),
                    f"must be increasing and on distinct grid points (dx = {grid.dx:g} m)",
                )
        radar = sensors.radar
        highest_hs = max(2 * e / (2 * math.pi / lp) for lp in states.peak_wavelengths for e in states.steepnesses)
        if radar.enabled and radar.antenna_height <= ANTENNA_CLEARANCE_HS * highest_hs:
            fail(
                "sensors.radar.antenna_height",
                radar.antenna_height,
                f"not above {ANTENNA_CLEARANCE_HS:g} Hs = {ANTENNA_CLEARANCE_HS * highest_hs:.3g} m of the highest sea state",
            )
        try:
            snapshot_stride(grid.dt_out, radar.interval)  # the radar's own rule
        except PhysicsInputError:
            fail(
                "sensors.radar.interval",
                radar.interval,
                f"not a multiple of the output step grid.dt_out = {grid.dt_out:g} s",
            )

        split = self.split
        total = split.train + split.val + split.test
        if abs(total - 1.0) > 1e-9:
            fail(
                "split",
                {"train": split.train, "val": split.val, "test": split.test},
                f"fractions sum to {total:g}, not 1",
            )
        try:
            torch.device(self.device)
        except (RuntimeError, TypeError):
            fail("device", self.device, "not a torch device (cpu, cuda, cuda:0, mps, ...)")


# ----------------------------------------------------------------------------- helpers


def _is_multiple(value: float, step: float) -> bool:
    ratio = value / step
    return round(ratio) >= 1 and abs(round(ratio) * step - value) <= 1e-9 * value


def _to_plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: _to_plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_plain(item) for item in value]
    return value


def _expand_values(value: Any, key: str, source: str) -> tuple[float, ...]:
    """A list, a single number, or an inclusive ``{start, stop, step}`` range."""

    def fail(reason: str) -> typing.NoReturn:
        raise ConfigError(f"{source}: {key} = {show_value(_to_plain(value))}: {reason}")

    if isinstance(value, Mapping):
        unknown = sorted(set(value) - {"start", "stop", "step"})
        if unknown:
            fail(f"unknown range key {unknown[0]!r} (expected start, stop, step)")
        if set(value) != {"start", "stop", "step"}:
            fail("a range needs start, stop and step")
        start, stop, step = value["start"], value["stop"], value["step"]
        if not all(is_number(v) for v in (start, stop, step)) or step <= 0 or stop < start:
            fail("a range needs numbers with step > 0 and stop >= start")
        count = (stop - start) / step
        if abs(count - round(count)) > 1e-6:
            fail("(stop - start) is not a whole number of steps")
        return tuple(round(start + i * step, 10) for i in range(round(count) + 1))
    values = value if isinstance(value, (list, tuple)) else [value]
    if not all(is_number(v) for v in values):
        fail("expected a number, a list of numbers or {start, stop, step}")
    return tuple(float(v) for v in values)
