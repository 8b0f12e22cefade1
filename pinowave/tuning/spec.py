"""Study files: what a hyperparameter study searches, how, and against which training config.

A study file (``sweeps/*.yaml``) is parsed into a frozen :class:`StudySpec` and checked before
any trial starts, so that a typo costs a one-line :class:`~pinowave.tuning.errors.StudyFileError`
rather than an hour of training. The layout::

    study_name: buoy_paper               # optional, default: the file's stem
    base_config: ../conf/buoy_paper.yaml # training config, relative to this file
    overrides: ["--trainer.max_epochs=300"]   # fixed for every trial (CLI style)
    search_space:                        # training config key -> distribution
      model.layers: [2, 3, 4]            # a list is a categorical choice
      model.width: {type: int, low: 16, high: 64, step: 16}
      optimizer.lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
    sampler: {name: grid}                # grid | tpe | random, plus the sampler's options
    objective: {metric: val_loss, direction: minimize}   # val_loss | val_ssp
    pruning: {enabled: false, pruner: median}  # plus the pruner's options
    budget: {n_trials: null, timeout: null}    # trials over all workers; seconds per run
    storage: null                        # null: a journal file next to the MLflow store
    paper_case: A                        # compare the report with paper Table A1 (A) or A2 (B)
    enqueue: []                          # parameter sets to try first (not for grid studies)
    resilience: {heartbeat_interval: 30, grace_period: 120, max_retries: 2}

The sections are dataclasses read by :func:`pinowave.configs.build_section` (unknown keys,
types and declared ranges); what is written here by hand relates several keys, or asks Optuna
(a sampler's options, an ``enqueue`` point's distribution). Which keys exist in the training
config is checked separately (:func:`check_config_keys`), since that needs the training layer.
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import itertools
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, NoReturn

import optuna

from pinowave.configs import FINITE, POSITIVE, Constraint, at_least, build_section, one_of, read_yaml_file
from pinowave.optuna_internals import distribution_contains
from pinowave.tuning.errors import StudyFileError

ParamValue = None | bool | int | float | str

PARAMETER_TYPES = ("categorical", "int", "float")
OBJECTIVE_METRICS = ("val_loss", "val_ssp")
DIRECTIONS = ("minimize", "maximize")
PAPER_CASES = ("A", "B")
PAPER_CASE = Constraint(lambda case: case in PAPER_CASES, "must be A (buoys) or B (radar)")

SAMPLERS: dict[str, type[optuna.samplers.BaseSampler]] = {
    "grid": optuna.samplers.GridSampler,
    "tpe": optuna.samplers.TPESampler,
    "random": optuna.samplers.RandomSampler,
}
PRUNERS: dict[str, type[optuna.pruners.BasePruner]] = {
    "median": optuna.pruners.MedianPruner,
    "percentile": optuna.pruners.PercentilePruner,
    "successive_halving": optuna.pruners.SuccessiveHalvingPruner,
    "hyperband": optuna.pruners.HyperbandPruner,
    "threshold": optuna.pruners.ThresholdPruner,
}


@dataclass(frozen=True)
class ParameterSpec:
    """One searched hyperparameter: a key of the training config and its distribution.

    The Optuna parameter name is the config key itself (``model.layers``), so a trial's
    parameters read as the overrides they stand for. ``low``, ``high`` and ``step`` are ints
    for an ``int`` parameter, floats for a ``float`` one.
    """

    key: str
    kind: str
    choices: tuple[ParamValue, ...] = ()
    low: float | None = None
    high: float | None = None
    step: float | None = None
    log: bool = False

    @property
    def label(self) -> str:
        """Short column name for tables: the last component of the key (``layers``)."""
        return self.key.rsplit(".", 1)[-1]

    def distribution(self) -> optuna.distributions.BaseDistribution:
        """The Optuna distribution this parameter is sampled from."""
        if self.kind == "categorical":
            return optuna.distributions.CategoricalDistribution(self.choices)
        if self.kind == "int":
            return optuna.distributions.IntDistribution(self.low, self.high, log=self.log, step=self.step or 1)
        return optuna.distributions.FloatDistribution(self.low, self.high, log=self.log, step=self.step)

    def suggest(self, trial: optuna.Trial) -> ParamValue:
        """Draw this parameter for ``trial`` (a queued trial reads back its fixed value)."""
        if self.kind == "categorical":
            return trial.suggest_categorical(self.key, self.choices)
        if self.kind == "int":
            return trial.suggest_int(self.key, self.low, self.high, step=self.step or 1, log=self.log)
        return trial.suggest_float(self.key, self.low, self.high, step=self.step, log=self.log)

    def grid_values(self) -> tuple[ParamValue, ...]:
        """The finite set of values a grid search visits (floats ranges have none)."""
        if self.kind == "categorical":
            return self.choices
        if self.kind == "int":
            return tuple(range(self.low, self.high + 1, self.step or 1))
        raise ValueError(f"{self.key} is a float range")

    def override(self, value: ParamValue) -> str:
        """The training CLI override that sets this parameter, e.g. ``--model.layers=3``."""
        text = "null" if value is None else str(value).lower() if isinstance(value, bool) else str(value)
        return f"--{self.key}={text}"

    @classmethod
    def from_dict(cls, key: str, stored: Mapping[str, Any]) -> ParameterSpec:
        """Read back :meth:`to_dict` (a study's stored description)."""
        if stored["type"] == "categorical":
            return cls(key, "categorical", choices=tuple(stored["choices"]))
        bounds = {"low": stored["low"], "high": stored["high"], "step": stored.get("step")}
        return cls(key, stored["type"], **bounds, log=stored.get("log", False))

    def to_dict(self) -> dict[str, Any]:
        """As a study file writes it (stored with the study: keep the form stable)."""
        if self.kind == "categorical":
            return {"type": "categorical", "choices": list(self.choices)}
        out: dict[str, Any] = {"type": self.kind, "low": self.low, "high": self.high}
        if self.step is not None:
            out["step"] = self.step
        if self.log:
            out["log"] = True
        return out


@dataclass(frozen=True)
class _IntRange:
    type: str = "int"
    low: int = 0
    high: int = 0
    step: Annotated[int | None, at_least(1)] = None
    log: bool = False


@dataclass(frozen=True)
class _FloatRange:
    type: str = "float"
    low: Annotated[float, FINITE] = 0.0
    high: Annotated[float, FINITE] = 0.0
    step: Annotated[float | None, POSITIVE] = None
    log: bool = False


@dataclass(frozen=True)
class SamplerSpec:
    """The Optuna sampler by name, with keyword options passed to its constructor."""

    name: str = "tpe"
    options: Mapping[str, Any] = field(default_factory=dict)

    @property
    def is_grid(self) -> bool:
        return self.name == "grid"


@dataclass(frozen=True)
class PruningSpec:
    """Whether unpromising trials are stopped early, and by which Optuna pruner."""

    enabled: bool = False
    pruner: str = "median"
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ObjectiveSpec:
    """What a trial returns to Optuna: ``val_loss`` (the paper's choice) or ``val_ssp``."""

    metric: Annotated[str, one_of(OBJECTIVE_METRICS)] = "val_loss"
    direction: Annotated[str, one_of(DIRECTIONS)] = "minimize"


@dataclass(frozen=True)
class BudgetSpec:
    """Trials over all workers, and seconds after which a ``pinowave sweep`` run starts no new trial."""

    n_trials: Annotated[int | None, at_least(1)] = None
    timeout: Annotated[float | None, POSITIVE] = None


@dataclass(frozen=True)
class ResilienceSpec:
    """How dead workers are detected and their trials rerun (Optuna's heartbeat, see
    :mod:`pinowave.tuning.storage`).

    Attributes:
        heartbeat_interval: seconds between two heartbeats of a running trial.
        grace_period: a running trial without a heartbeat for this long is declared dead.
        max_retries: how many times a trial cut off by a dead worker is rerun.
    """

    heartbeat_interval: Annotated[float, POSITIVE] = 30.0
    grace_period: Annotated[float, POSITIVE] = 120.0
    max_retries: Annotated[int, at_least(0)] = 2


@dataclass(frozen=True)
class StudySpec:
    """A parsed and checked study file (its sections as in the module docstring)."""

    path: Path = Path()
    study_name: str = ""
    base_config: Path = Path()
    search_space: tuple[ParameterSpec, ...] = ()
    overrides: tuple[str, ...] = ()
    sampler: SamplerSpec = SamplerSpec()
    objective: ObjectiveSpec = ObjectiveSpec()
    pruning: PruningSpec = PruningSpec()
    budget: BudgetSpec = BudgetSpec()
    storage: str | None = None
    paper_case: Annotated[str | None, PAPER_CASE] = None
    enqueue: tuple[Mapping[str, ParamValue], ...] = ()
    resilience: ResilienceSpec = ResilienceSpec()

    @property
    def n_trials(self) -> int | None:
        return self.budget.n_trials

    @property
    def timeout(self) -> float | None:
        return self.budget.timeout

    @property
    def parameter_keys(self) -> tuple[str, ...]:
        return tuple(p.key for p in self.search_space)

    def parameter(self, key: str) -> ParameterSpec:
        """The searched parameter with this config key."""
        return next(p for p in self.search_space if p.key == key)

    def grid_points(self) -> list[dict[str, ParamValue]]:
        """Every point of the grid, in the order of the search space (first key slowest)."""
        values = [p.grid_values() for p in self.search_space]
        return [dict(zip(self.parameter_keys, point, strict=True)) for point in itertools.product(*values)]

    @property
    def trial_budget(self) -> int | None:
        """Total trials over all workers: ``n_trials``, or the grid size for a grid study."""
        if self.n_trials is None and self.sampler.is_grid:
            return len(self.grid_points())
        return self.n_trials

    def suggest(self, trial: optuna.Trial) -> dict[str, ParamValue]:
        """Draw (or, for queued trials, read back) every searched parameter of ``trial``."""
        return {p.key: p.suggest(trial) for p in self.search_space}

    def trial_overrides(self, params: Mapping[str, ParamValue]) -> list[str]:
        """The training overrides of one trial: the fixed ones, then the trial's parameters."""
        return [*self.overrides, *(self.parameter(k).override(v) for k, v in params.items())]

    def to_dict(self) -> dict[str, Any]:
        """A plain, JSON-friendly description (logged as the MLflow parent run's params)."""
        return {
            "study_name": self.study_name,
            "base_config": str(self.base_config),
            "overrides": list(self.overrides),
            "search_space": {p.key: p.to_dict() for p in self.search_space},
            "sampler": {"name": self.sampler.name, **self.sampler.options},
            "objective": dataclasses.asdict(self.objective),
            "pruning": {"enabled": self.pruning.enabled, "pruner": self.pruning.pruner, **self.pruning.options},
            "budget": {"n_trials": self.trial_budget, "timeout": self.timeout},
            "paper_case": self.paper_case,
        }


def load_study_spec(
    path: str | Path,
    *,
    n_trials: int | None = None,
    timeout: float | None = None,
    storage: str | None = None,
    study_name: str | None = None,
) -> StudySpec:
    """Read, parse and check a study file; the keyword arguments override its values.

    Args:
        path: the study file (YAML).
        n_trials: total number of trials over all workers (``budget.n_trials``).
        timeout: seconds after which a ``pinowave sweep`` run starts no new trial.
        storage: Optuna storage URL or journal file path (``storage``).
        study_name: name of the study in the storage (``study_name``).

    Raises:
        StudyFileError: one line naming the file, the key and what is wrong.
    """
    path = Path(path)
    where = str(path)

    def fail(message: str) -> NoReturn:
        raise StudyFileError(f"{where}: {message}")

    raw = read_yaml_file(path, StudyFileError, "study file")
    if not isinstance(raw, dict):
        fail(f"expected a mapping of study settings, got {'nothing' if raw is None else type(raw).__name__}")
    if "path" in raw:
        fail("unknown key 'path' (the study file's own path is not a setting)")
    raw = {**raw, **{k: v for k, v in (("study_name", study_name), ("storage", storage)) if v}}
    given = {k: v for k, v in (("n_trials", n_trials), ("timeout", timeout)) if v is not None}
    if given and isinstance(raw.get("budget") or {}, Mapping):
        raw["budget"] = {**(raw.get("budget") or {}), **given}

    def text(value: Any, key: str, what: str = "a non-empty string") -> str:
        if not isinstance(value, str) or not value.strip():
            fail(f"{key} must be {what}, got {value!r}")
        return value.strip()

    def base_config(value: Any, key: str) -> Path:
        if not isinstance(value, str) or not value:
            fail(f"base_config must name the training config file, got {value!r}")
        base = (path.parent / value).resolve()
        if not base.is_file():
            fail(f"base_config {value!r} not found (looked for {base})")
        return base

    def overrides(value: Any, key: str) -> tuple[str, ...]:
        if not isinstance(value, list | None):
            fail(f"overrides must be a list of '--key=value' strings, got {type(value).__name__}")
        for item in value or ():
            if not isinstance(item, str) or not item.startswith("--") or "=" not in item:
                fail(f"override {item!r} is not of the form '--key=value'")
        return tuple(value or ())

    def search_space(value: Any, key: str) -> tuple[ParameterSpec, ...]:
        if not isinstance(value, dict) or not value:
            fail("search_space must map at least one config key to its values")
        return tuple(_parameter(name, item, where) for name, item in value.items())

    def options(registry: Mapping[str, type], name_key: str, default: str) -> Callable[[Any, str], Any]:
        def parse(value: Any, section: str) -> SamplerSpec | PruningSpec:
            if not isinstance(value, dict | None):
                fail(f"{section} must be a mapping, got {type(value).__name__}")
            settings = dict(value or {})
            enabled = settings.pop("enabled", False) if section == "pruning" else None
            if section == "pruning" and not isinstance(enabled, bool):
                fail(f"pruning.enabled must be true or false, got {enabled!r}")
            name = settings.pop(name_key, default)
            if name not in registry:
                fail(f"{section}.{name_key} {name!r} is unknown (expected one of {', '.join(registry)})")
            accepted = set(inspect.signature(registry[name]).parameters) - {"self", "search_space"}
            for option in settings:
                if option not in accepted:
                    fail(
                        f"{section}.{option} is not an option of the {name} {section} "
                        f"(expected one of {', '.join(sorted(accepted))})"
                    )
            if section == "pruning":
                return PruningSpec(enabled, name, settings)
            return SamplerSpec(name, settings)

        return parse

    def enqueue(value: Any, key: str) -> tuple[dict[str, ParamValue], ...]:
        if not isinstance(value, list | None):
            fail(f"enqueue must be a list of parameter mappings, got {type(value).__name__}")
        return tuple(value or ())

    parsers = {
        "study_name": text,
        "storage": lambda value, key: None if value is None else text(value, key, "a URL or a journal file path"),
        "base_config": base_config,
        "overrides": overrides,
        "search_space": search_space,
        "sampler": options(SAMPLERS, "name", "tpe"),
        "pruning": options(PRUNERS, "pruner", "median"),
        "enqueue": enqueue,
    }
    spec = build_section(StudySpec, raw, where, StudyFileError, parsers=parsers)
    spec = dataclasses.replace(spec, path=path, study_name=spec.study_name or path.stem)
    if "base_config" not in raw:
        fail("base_config must name the training config file, got None")
    if not spec.search_space:
        fail("search_space must map at least one config key to its values")
    _check_consistency(spec, fail)
    return spec


def _parameter(key: Any, item: Any, where: str) -> ParameterSpec:
    if not isinstance(key, str) or not key or key.startswith("-") or any(c.isspace() for c in key):
        raise StudyFileError(f"{where}: search_space key {key!r} is not a dotted config key like 'model.layers'")
    name = f"search_space.{key}"
    if isinstance(item, list):
        item = {"type": "categorical", "choices": item}
    if not isinstance(item, dict):
        raise StudyFileError(
            f"{where}: {name} must be a list of choices or a mapping with a type, got {type(item).__name__}"
        )
    kind = item.get("type", "categorical" if "choices" in item else None)
    if kind not in PARAMETER_TYPES:
        raise StudyFileError(f"{where}: {name}.type must be one of {', '.join(PARAMETER_TYPES)}, got {kind!r}")
    if kind == "categorical":
        choices, extra = item.get("choices"), sorted(set(item) - {"type", "choices"})
        if extra:
            raise StudyFileError(f"{where}: {name}: {extra[0]!r} does not apply to categorical parameters")
        if not isinstance(choices, list) or not choices:
            raise StudyFileError(f"{where}: {name}: categorical parameter needs a non-empty list of choices")
        for choice in choices:
            if choice is not None and not isinstance(choice, bool | int | float | str):
                raise StudyFileError(f"{where}: {name}: choice {choice!r} is not a number, string, boolean or null")
        if len(set(map(repr, choices))) != len(choices):
            raise StudyFileError(f"{where}: {name}: choices {choices} contain a value twice")
        return ParameterSpec(key=key, kind=kind, choices=tuple(choices))

    for bound in ("low", "high"):
        if bound not in item:
            raise StudyFileError(f"{where}: {name} needs low and high (a {kind} range)")
    bounds = build_section(_IntRange if kind == "int" else _FloatRange, item, where, StudyFileError, f"{name}.")
    low, high, step, log = bounds.low, bounds.high, bounds.step, bounds.log
    if low >= high:
        raise StudyFileError(f"{where}: {name}: low ({low}) must be smaller than high ({high})")
    if log and low <= 0:
        raise StudyFileError(f"{where}: {name}: a log range needs low > 0, got {low}")
    if log and step is not None:
        raise StudyFileError(f"{where}: {name}: step and log cannot be combined")
    n_steps = (high - low) / (step or 1)
    if step is not None and abs(n_steps - round(n_steps)) > 1e-9 * max(1.0, abs(n_steps)):
        raise StudyFileError(f"{where}: {name}: high - low ({high - low}) is not a multiple of step ({step})")
    return ParameterSpec(key=key, kind=kind, low=low, high=high, step=step, log=log)


def _check_consistency(spec: StudySpec, fail: Callable[[str], NoReturn]) -> None:
    resilience = spec.resilience
    if resilience.grace_period <= resilience.heartbeat_interval:
        fail(
            f"resilience.grace_period ({resilience.grace_period}) must exceed "
            f"heartbeat_interval ({resilience.heartbeat_interval})"
        )
    fixed = {_override_key(o) for o in spec.overrides}
    for parameter in spec.search_space:
        if parameter.key in fixed:
            fail(f"{parameter.key} is both fixed (overrides) and searched (search_space)")
    if spec.sampler.is_grid:
        for parameter in spec.search_space:
            if parameter.kind == "float":
                fail(
                    f"the grid sampler needs finite values but search_space.{parameter.key} is a float range "
                    "(list its values as choices)"
                )
        n_points = len(spec.grid_points())
        if spec.n_trials is not None and spec.n_trials > n_points:
            fail(f"budget.n_trials={spec.n_trials} exceeds the {n_points} grid points")
        if spec.enqueue:
            fail("enqueue does not apply to a grid study (every grid point is queued)")
    elif spec.n_trials is None and spec.timeout is None:
        fail(f"a {spec.sampler.name} search needs budget.n_trials or budget.timeout")
    for index, point in enumerate(spec.enqueue):
        if not isinstance(point, dict) or set(point) != set(spec.parameter_keys):
            fail(f"enqueue[{index}] must give exactly the searched keys {', '.join(spec.parameter_keys)}")
        for key, value in point.items():
            if not distribution_contains(spec.parameter(key).distribution(), value):
                fail(f"enqueue[{index}].{key}={value!r} lies outside its search space")


def _override_key(override: str) -> str:
    return override[2:].split("=", 1)[0]


def check_config_keys(spec: StudySpec, known_keys: Collection[str], config_name: str) -> None:
    """Fail if a searched or fixed key is not a key of the training config.

    Args:
        spec: the study.
        known_keys: dotted keys the training config accepts (``model.layers``, ...).
        config_name: how to name the training config in the message.
    """
    searched = [(p.key, "search_space") for p in spec.search_space]
    for key, origin in [*searched, *((_override_key(o), "overrides") for o in spec.overrides)]:
        if key not in known_keys:
            hint = _closest(key, known_keys)
            raise StudyFileError(
                f"{spec.path}: {origin} names {key!r}, which is not a key of the training config "
                f"{config_name}" + (f" (did you mean {hint!r}?)" if hint else "")
            )


def _closest(key: str, known: Collection[str]) -> str | None:
    """A known key with the same parent and a similar last name (``model.layer`` ->
    ``model.layers``); whole-key similarity would suggest ``model.lr`` for ``model.nx``."""
    parent, _, leaf = key.rpartition(".")
    siblings = {k.rpartition(".")[2]: k for k in known if k.rpartition(".")[0] == parent}
    matches = difflib.get_close_matches(leaf, list(siblings), n=1, cutoff=0.75)
    return siblings[matches[0]] if matches else None


def flatten_keys(config: Mapping[str, Any], prefix: str = "") -> set[str]:
    """Dotted keys of a nested mapping, parents included: ``{"model": {"layers": 3}}`` gives
    ``{"model", "model.layers"}``."""
    keys = set()
    for key, value in config.items():
        keys.add(f"{prefix}{key}")
        if isinstance(value, Mapping):
            keys |= flatten_keys(value, f"{prefix}{key}.")
    return keys


__all__ = [
    "ObjectiveSpec",
    "ParameterSpec",
    "PruningSpec",
    "ResilienceSpec",
    "SamplerSpec",
    "StudySpec",
    "check_config_keys",
    "flatten_keys",
    "load_study_spec",
]
