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

Which keys exist in the training config is checked separately
(:func:`check_config_keys`), since that needs the training layer.
"""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import optuna

from pinowave.configs import POSITIVE, at_least, build_section, one_of, read_yaml_file
from pinowave.tuning.errors import StudyFileError
from pinowave.tuning.optuna_internals import distribution_contains

ParamValue = None | bool | int | float | str

PARAMETER_TYPES = ("categorical", "int", "float")
OBJECTIVE_METRICS = ("val_loss", "val_ssp")
DIRECTIONS = ("minimize", "maximize")
PAPER_CASES = ("A", "B")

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

_TOP_LEVEL_KEYS = {
    "study_name", "base_config", "overrides", "search_space", "sampler", "objective",
    "pruning", "budget", "storage", "paper_case", "enqueue", "resilience",
}  # fmt: skip


@dataclass(frozen=True)
class ParameterSpec:
    """One searched hyperparameter: a key of the training config and its distribution.

    The Optuna parameter name is the config key itself (``model.layers``), so a trial's
    parameters read as the overrides they stand for.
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
            return optuna.distributions.IntDistribution(
                int(self.low), int(self.high), log=self.log, step=int(self.step or 1)
            )
        return optuna.distributions.FloatDistribution(
            self.low, self.high, log=self.log, step=self.step
        )

    def suggest(self, trial: optuna.Trial) -> ParamValue:
        """Draw this parameter for ``trial`` (a queued trial reads back its fixed value)."""
        if self.kind == "categorical":
            return trial.suggest_categorical(self.key, self.choices)
        if self.kind == "int":
            step = int(self.step or 1)
            return trial.suggest_int(
                self.key, int(self.low), int(self.high), step=step, log=self.log
            )
        return trial.suggest_float(self.key, self.low, self.high, step=self.step, log=self.log)

    def grid_values(self) -> tuple[ParamValue, ...]:
        """The finite set of values a grid search visits (floats ranges have none)."""
        if self.kind == "categorical":
            return self.choices
        if self.kind == "int":
            return tuple(range(int(self.low), int(self.high) + 1, int(self.step or 1)))
        raise ValueError(f"{self.key} is a float range")

    def override(self, value: ParamValue) -> str:
        """The training CLI override that sets this parameter, e.g. ``--model.layers=3``."""
        return f"--{self.key}={_yaml_scalar(value)}"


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
    """How dead workers are detected and their trials rerun (see :mod:`pinowave.tuning.liveness`).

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
    """A parsed and checked study file."""

    path: Path
    study_name: str
    base_config: Path
    search_space: tuple[ParameterSpec, ...]
    overrides: tuple[str, ...] = ()
    sampler: SamplerSpec = SamplerSpec()
    objective: ObjectiveSpec = ObjectiveSpec()
    pruning: PruningSpec = PruningSpec()
    n_trials: int | None = None
    timeout: float | None = None
    storage: str | None = None
    paper_case: str | None = None
    enqueue: tuple[Mapping[str, ParamValue], ...] = ()
    resilience: ResilienceSpec = ResilienceSpec()

    @property
    def parameter_keys(self) -> tuple[str, ...]:
        return tuple(p.key for p in self.search_space)

    def parameter(self, key: str) -> ParameterSpec:
        """The searched parameter with this config key."""
        for parameter in self.search_space:
            if parameter.key == key:
                return parameter
        raise KeyError(key)

    def grid_points(self) -> list[dict[str, ParamValue]]:
        """Every point of the grid, in the order of the search space (first key slowest)."""
        values = [p.grid_values() for p in self.search_space]
        return [
            dict(zip(self.parameter_keys, point, strict=True))
            for point in itertools.product(*values)
        ]

    @property
    def trial_budget(self) -> int | None:
        """Total trials over all workers: ``n_trials``, or the grid size for a grid study."""
        if self.n_trials is not None:
            return self.n_trials
        if self.sampler.is_grid:
            return len(self.grid_points())
        return None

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
            "search_space": {p.key: _parameter_to_dict(p) for p in self.search_space},
            "sampler": {"name": self.sampler.name, **self.sampler.options},
            "objective": dataclasses.asdict(self.objective),
            "pruning": {
                "enabled": self.pruning.enabled,
                "pruner": self.pruning.pruner,
                **self.pruning.options,
            },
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
    raw = read_yaml_file(path, StudyFileError, "study file")
    if not isinstance(raw, dict):
        raise StudyFileError(f"{where}: expected a mapping of study settings, got {_kind(raw)}")
    unknown = sorted(set(raw) - _TOP_LEVEL_KEYS)
    if unknown:
        raise StudyFileError(
            f"{where}: unknown key {unknown[0]!r} "
            f"(expected one of {', '.join(sorted(_TOP_LEVEL_KEYS))})"
        )

    budget = build_section(BudgetSpec, raw.get("budget"), where, StudyFileError, "budget.")
    given = {key: value for key, value in (("n_trials", n_trials), ("timeout", timeout)) if value is not None}
    if given:
        budget = build_section(BudgetSpec, {**dataclasses.asdict(budget), **given}, where, StudyFileError, "budget.")
    spec = StudySpec(
        path=path,
        study_name=_study_name(study_name or raw.get("study_name", path.stem), where),
        base_config=_base_config(raw, path),
        overrides=_overrides(raw.get("overrides"), where),
        search_space=_search_space(raw.get("search_space"), where),
        sampler=_sampler(raw.get("sampler"), where),
        objective=build_section(ObjectiveSpec, raw.get("objective"), where, StudyFileError, "objective."),
        pruning=_pruning(raw.get("pruning"), where),
        n_trials=budget.n_trials,
        timeout=budget.timeout,
        storage=_storage(storage or raw.get("storage"), where),
        paper_case=_paper_case(raw.get("paper_case"), where),
        resilience=_resilience(raw.get("resilience"), where),
    )
    spec = dataclasses.replace(spec, enqueue=_enqueue(raw.get("enqueue"), spec, where))
    _check_consistency(spec, where)
    return spec


def check_config_keys(spec: StudySpec, known_keys: Collection[str], config_name: str) -> None:
    """Fail if a searched or fixed key is not a key of the training config.

    Args:
        spec: the study.
        known_keys: dotted keys the training config accepts (``model.layers``, ...).
        config_name: how to name the training config in the message.
    """
    fixed = [_override_key(o) for o in spec.overrides]
    for key, origin in [
        *((p.key, "search_space") for p in spec.search_space),
        *((k, "overrides") for k in fixed),
    ]:
        if key not in known_keys:
            hint = _closest(key, known_keys)
            raise StudyFileError(
                f"{spec.path}: {origin} names {key!r}, which is not a key of the training config "
                f"{config_name}" + (f" (did you mean {hint!r}?)" if hint else "")
            )


# -- parsing helpers -----------------------------------------------------------------------------


def _kind(value: Any) -> str:
    return "nothing" if value is None else type(value).__name__


def _yaml_scalar(value: ParamValue) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def _mapping(
    raw: Mapping[str, Any], key: str, where: str, allowed: set[str] | None = None
) -> dict[str, Any]:
    value = raw.get(key)
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise StudyFileError(f"{where}: {key} must be a mapping, got {_kind(value)}")
    if allowed is not None:
        unknown = sorted(set(value) - allowed)
        if unknown:
            raise StudyFileError(
                f"{where}: {key}.{unknown[0]} is not a known setting "
                f"(expected {', '.join(sorted(allowed))})"
            )
    return dict(value)


def _study_name(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise StudyFileError(f"{where}: study_name must be a non-empty string, got {value!r}")
    return value.strip()


def _base_config(raw: Mapping[str, Any], path: Path) -> Path:
    value = raw.get("base_config")
    if not isinstance(value, str) or not value:
        raise StudyFileError(
            f"{path}: base_config must name the training config file, got {value!r}"
        )
    base = Path(value)
    if not base.is_absolute():
        base = (path.parent / base).resolve()
    if not base.is_file():
        raise StudyFileError(f"{path}: base_config {value!r} not found (looked for {base})")
    return base


def _overrides(value: Any, where: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list):
        raise StudyFileError(
            f"{where}: overrides must be a list of '--key=value' strings, got {_kind(value)}"
        )
    for item in value:
        if not isinstance(item, str) or not item.startswith("--") or "=" not in item:
            raise StudyFileError(f"{where}: override {item!r} is not of the form '--key=value'")
    return tuple(value)


def _override_key(override: str) -> str:
    return override[2:].split("=", 1)[0]


def _search_space(value: Any, where: str) -> tuple[ParameterSpec, ...]:
    if not isinstance(value, dict) or not value:
        raise StudyFileError(
            f"{where}: search_space must map at least one config key to its values"
        )
    return tuple(_parameter(key, item, where) for key, item in value.items())


def _parameter(key: Any, item: Any, where: str) -> ParameterSpec:
    if not isinstance(key, str) or not key or key.startswith("-") or any(c.isspace() for c in key):
        raise StudyFileError(
            f"{where}: search_space key {key!r} is not a dotted config key like 'model.layers'"
        )
    name = f"{where}: search_space.{key}"
    if isinstance(item, list):
        item = {"type": "categorical", "choices": item}
    if not isinstance(item, dict):
        raise StudyFileError(
            f"{name} must be a list of choices or a mapping with a type, got {_kind(item)}"
        )
    kind = item.get("type", "categorical" if "choices" in item else None)
    if kind not in PARAMETER_TYPES:
        raise StudyFileError(
            f"{name}.type must be one of {', '.join(PARAMETER_TYPES)}, got {kind!r}"
        )
    allowed = (
        {"type", "choices"} if kind == "categorical" else {"type", "low", "high", "step", "log"}
    )
    unknown = sorted(set(item) - allowed)
    if unknown:
        raise StudyFileError(f"{name}: {unknown[0]!r} does not apply to {kind} parameters")

    if kind == "categorical":
        choices = item.get("choices")
        if not isinstance(choices, list) or not choices:
            raise StudyFileError(f"{name}: categorical parameter needs a non-empty list of choices")
        for choice in choices:
            if choice is not None and not isinstance(choice, (bool, int, float, str)):
                raise StudyFileError(
                    f"{name}: choice {choice!r} is not a number, string, boolean or null"
                )
        if len(set(map(repr, choices))) != len(choices):
            raise StudyFileError(f"{name}: choices {choices} contain a value twice")
        return ParameterSpec(key=key, kind=kind, choices=tuple(choices))

    number = _int_field if kind == "int" else _float_field
    low, high = number(item.get("low"), f"{name}.low"), number(item.get("high"), f"{name}.high")
    step = None if item.get("step") is None else number(item["step"], f"{name}.step")
    log = item.get("log", False)
    if not isinstance(log, bool):
        raise StudyFileError(f"{name}.log must be true or false, got {log!r}")
    if low >= high:
        raise StudyFileError(f"{name}: low ({low}) must be smaller than high ({high})")
    if log and low <= 0:
        raise StudyFileError(f"{name}: a log range needs low > 0, got {low}")
    if log and step is not None:
        raise StudyFileError(f"{name}: step and log cannot be combined")
    if step is not None:
        if step <= 0:
            raise StudyFileError(f"{name}.step must be positive, got {step}")
        n_steps = (high - low) / step
        if abs(n_steps - round(n_steps)) > 1e-9 * max(1.0, abs(n_steps)):
            raise StudyFileError(
                f"{name}: high - low ({high - low}) is not a multiple of step ({step})"
            )
    return ParameterSpec(key=key, kind=kind, low=low, high=high, step=step, log=log)


def _int_field(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise StudyFileError(f"{name} must be an integer, got {value!r}")
    return value


def _float_field(value: Any, name: str) -> float:
    # YAML 1.1 (PyYAML) reads 1e-4 without a dot as a string; accept what float() accepts.
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise StudyFileError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _options(
    raw: dict[str, Any], name_key: str, registry: Mapping[str, type], where: str, section: str
) -> tuple[str, dict[str, Any]]:
    name = raw.pop(name_key)
    if name not in registry:
        raise StudyFileError(
            f"{where}: {section}.{name_key} {name!r} is unknown "
            f"(expected one of {', '.join(registry)})"
        )
    accepted = set(inspect.signature(registry[name]).parameters) - {"self", "search_space"}
    for option in raw:
        if option not in accepted:
            raise StudyFileError(
                f"{where}: {section}.{option} is not an option of the {name} {section} "
                f"(expected one of {', '.join(sorted(accepted))})"
            )
    return name, raw


def _sampler(value: Any, where: str) -> SamplerSpec:
    raw = _mapping({"sampler": value}, "sampler", where)
    raw.setdefault("name", "tpe")
    name, options = _options(raw, "name", SAMPLERS, where, "sampler")
    return SamplerSpec(name=name, options=options)


def _pruning(value: Any, where: str) -> PruningSpec:
    raw = _mapping({"pruning": value}, "pruning", where)
    enabled = raw.pop("enabled", False)
    if not isinstance(enabled, bool):
        raise StudyFileError(f"{where}: pruning.enabled must be true or false, got {enabled!r}")
    raw.setdefault("pruner", "median")
    name, options = _options(raw, "pruner", PRUNERS, where, "pruning")
    return PruningSpec(enabled=enabled, pruner=name, options=options)


def _resilience(value: Any, where: str) -> ResilienceSpec:
    spec = build_section(ResilienceSpec, value, where, StudyFileError, "resilience.")
    if spec.grace_period <= spec.heartbeat_interval:
        raise StudyFileError(
            f"{where}: resilience.grace_period ({spec.grace_period}) must exceed "
            f"heartbeat_interval ({spec.heartbeat_interval})"
        )
    return spec


def _storage(value: Any, where: str) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip():
        raise StudyFileError(
            f"{where}: storage must be a URL or a journal file path, got {value!r}"
        )
    return value.strip()


def _paper_case(value: Any, where: str) -> str | None:
    if value is None:
        return None
    if value not in PAPER_CASES:
        raise StudyFileError(f"{where}: paper_case must be A (buoys) or B (radar), got {value!r}")
    return value


def _enqueue(value: Any, spec: StudySpec, where: str) -> tuple[dict[str, ParamValue], ...]:
    if value is None:
        return ()
    if not isinstance(value, list):
        raise StudyFileError(
            f"{where}: enqueue must be a list of parameter mappings, got {_kind(value)}"
        )
    if value and spec.sampler.is_grid:
        raise StudyFileError(
            f"{where}: enqueue does not apply to a grid study (every grid point is queued)"
        )
    points = []
    for index, point in enumerate(value):
        if not isinstance(point, dict) or set(point) != set(spec.parameter_keys):
            raise StudyFileError(
                f"{where}: enqueue[{index}] must give exactly the searched keys "
                f"{', '.join(spec.parameter_keys)}"
            )
        for key, item in point.items():
            distribution = spec.parameter(key).distribution()
            if not distribution_contains(distribution, item):
                raise StudyFileError(
                    f"{where}: enqueue[{index}].{key}={item!r} lies outside its search space"
                )
        points.append(dict(point))
    return tuple(points)


def _check_consistency(spec: StudySpec, where: str) -> None:
    fixed = {_override_key(o) for o in spec.overrides}
    for parameter in spec.search_space:
        if parameter.key in fixed:
            raise StudyFileError(
                f"{where}: {parameter.key} is both fixed (overrides) and searched (search_space)"
            )
    if spec.sampler.is_grid:
        for parameter in spec.search_space:
            if parameter.kind == "float":
                raise StudyFileError(
                    f"{where}: the grid sampler needs finite values but "
                    f"search_space.{parameter.key} is a float range (list its values as choices)"
                )
        n_points = len(spec.grid_points())
        if spec.n_trials is not None and spec.n_trials > n_points:
            raise StudyFileError(
                f"{where}: budget.n_trials={spec.n_trials} exceeds the {n_points} grid points"
            )
    elif spec.n_trials is None and spec.timeout is None:
        raise StudyFileError(
            f"{where}: a {spec.sampler.name} search needs budget.n_trials or budget.timeout"
        )


def _parameter_to_dict(parameter: ParameterSpec) -> dict[str, Any]:
    if parameter.kind == "categorical":
        return {"type": "categorical", "choices": list(parameter.choices)}
    out: dict[str, Any] = {"type": parameter.kind, "low": parameter.low, "high": parameter.high}
    if parameter.step is not None:
        out["step"] = parameter.step
    if parameter.log:
        out["log"] = True
    return out


def _closest(key: str, known: Collection[str]) -> str | None:
    """A known key with the same parent and a similar last name (``model.layer`` ->
    ``model.layers``); whole-key similarity would suggest ``model.lr`` for ``model.nx``."""
    import difflib

    parent, _, leaf = key.rpartition(".")
    siblings = {k.rpartition(".")[2]: k for k in known if k.rpartition(".")[0] == parent}
    matches = difflib.get_close_matches(leaf, list(siblings), n=1, cutoff=0.75)
    return siblings[matches[0]] if matches else None


def flatten_keys(config: Mapping[str, Any], prefix: str = "") -> set[str]:
    """Dotted keys of a nested mapping, parents included: ``{"model": {"layers": 3}}`` gives
    ``{"model", "model.layers"}``."""
    keys = set()
    for key, value in config.items():
        dotted = f"{prefix}{key}"
        keys.add(dotted)
        if isinstance(value, Mapping):
            keys |= flatten_keys(value, f"{dotted}.")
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
