"""The sensor cases, declared once: what a model reconstructs from.

Paper case A reconstructs eta(x, t) from a few buoys, each a time series at one point:
the input is sparse along x and dense along t, ``(n_buoys, nt)``. Case B reconstructs it
from X-band radar snapshots, each an image over x at one instant: the input is dense along x
and sparse along t, ``(nx, n_snapshots)``, and its amplitude is calibrated by one buoy.

Everything the layers above need to tell the cases apart is a field of :class:`SensorCase`:
the store fields it reads, the axis its sensors sample sparsely (the axis the network lifts
the input along), and whether a calibration buoy carries the sensor loss. The config value
(``data.case``, ``model.case``) stays the case's name, so checkpoints and files keep their
strings. A new sensor type is one more entry in :data:`SENSOR_CASES`, next to its simulation
in this package.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from pinowave.sensors.buoys import SensorInputError

__all__ = ["BUOY", "CASE_NAMES", "RADAR", "SENSOR_CASES", "CaseName", "SensorCase", "sensor_case"]


@dataclass(frozen=True)
class SensorCase:
    """One sensor case.

    Attributes:
        name: Config value and file attribute ("buoy", "radar").
        paper_case: The paper's label ("A", "B").
        fields: Store fields the case reads; the first is the network input.
        sparse_axis: Grid axis the sensors sample sparsely: "x" (buoys at a few points) or
            "t" (snapshots at a few times). The network lifts its input along it to the full
            grid; the other axis is on the grid already.
        sensors: What the input's sparse axis counts, for messages ("buoys", "snapshots").
        calibration_field: Store field of the buoy series that carries the sensor loss when
            the input is not an elevation (radar); None when the input itself is (buoys).
        validity_field: Store field marking measured (1) and gap-filled (0) input samples
            in imported records, or None where the case has none.
    """

    name: str
    paper_case: str
    fields: tuple[str, ...]
    sparse_axis: Literal["x", "t"]
    sensors: str
    calibration_field: str | None = None
    validity_field: str | None = None

    @property
    def input_field(self) -> str:
        """Store field of the network input (``buoy_eta``, ``radar_intensity``)."""
        return self.fields[0]

    @property
    def sensor_dim(self) -> int:
        """Dimension of the sparse axis in one input sample (0 for buoys, 1 for radar)."""
        return 0 if self.sparse_axis == "x" else 1

    def input_shape(self, nx: int, nt: int, n_sensors: int) -> tuple[int, int]:
        """Shape of one input sample: ``(n_sensors, nt)`` or ``(nx, n_sensors)``."""
        return (n_sensors, nt) if self.sparse_axis == "x" else (nx, n_sensors)

    def lifted_length(self, nx: int, nt: int) -> int:
        """Length of the grid axis the input is lifted to (nx for buoys, nt for radar)."""
        return nx if self.sparse_axis == "x" else nt

    def sensors_last(self, measurements: torch.Tensor) -> torch.Tensor:
        """The input with its sensor axis last, ``(..., dense, n_sensors)``; the same swap
        turns a field lifted along that axis back into ``(..., nx, nt)``."""
        return measurements.mT if self.sparse_axis == "x" else measurements

    def subsample_input(self, measurements, x_stride: int, t_stride: int):
        """Keep every ``x_stride``-th / ``t_stride``-th point of the input's dense axis
        (its sparse axis holds the sensors, which are never subsampled)."""
        if self.sparse_axis == "x":
            return measurements[:, ::t_stride]
        return measurements[::x_stride, :]


BUOY = SensorCase(
    name="buoy", paper_case="A", fields=("buoy_eta",), sparse_axis="x", sensors="buoys", validity_field="buoy_valid"
)
RADAR = SensorCase(
    name="radar",
    paper_case="B",
    fields=("radar_intensity", "calibration_eta"),
    sparse_axis="t",
    sensors="snapshots",
    calibration_field="calibration_eta",
)
SENSOR_CASES: dict[str, SensorCase] = {case.name: case for case in (BUOY, RADAR)}
CASE_NAMES: tuple[str, ...] = tuple(SENSOR_CASES)

CaseName = Literal["buoy", "radar"]
"""The type of a case in configs (jsonargparse checks ``data.case`` against it); a static
copy of :data:`CASE_NAMES`, which a test keeps equal."""


def sensor_case(name: str | SensorCase) -> SensorCase:
    """The case of that name (a :class:`SensorCase` is returned as it is).

    Raises:
        SensorInputError: For an unknown name, listing the known ones.
    """
    if isinstance(name, SensorCase):
        return name
    try:
        return SENSOR_CASES[name]
    except (KeyError, TypeError):
        raise SensorInputError(f"case must be one of {CASE_NAMES}, got {name!r}") from None
