"""The central region of a space-time field where losses and metrics are evaluated."""

from pinowave.physics.constants import PhysicsInputError

__all__ = ["central_slices"]

CENTRAL_PERCENT_X: int = 25
"""Percentage of the x axis dropped on each side (paper Sec. II.C.2: i = nx/4 ... 3nx/4)."""

CENTRAL_PERCENT_T: int = 4
"""Percentage of the t axis dropped on each side (paper Sec. II.C.2: j = nt/25 ... 24nt/25)."""


def central_slices(nx: int, nt: int) -> tuple[slice, slice]:
    """Index ranges of the region that the Tukey tapering leaves untouched.

    Args:
        nx: Number of points along x.
        nt: Number of points along t.

    Returns:
        ``(slice_x, slice_t)`` with x indices ``[floor(0.25 nx), nx - floor(0.25 nx))`` and
        t indices ``[floor(0.04 nt), nt - floor(0.04 nt))``, to index a ``(..., nx, nt)``
        field as ``field[..., slice_x, slice_t]``.

    Raises:
        PhysicsInputError: If ``nx`` or ``nt`` is not a positive integer.
    """
    for name, value in (("nx", nx), ("nt", nt)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise PhysicsInputError(f"central_slices: {name} must be a positive int, got {value!r}")
    # Integer arithmetic, so the floor never depends on how 0.04 rounds in binary.
    drop_x = nx * CENTRAL_PERCENT_X // 100
    drop_t = nt * CENTRAL_PERCENT_T // 100
    return slice(drop_x, nx - drop_x), slice(drop_t, nt - drop_t)
