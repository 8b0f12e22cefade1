"""Synthetic X-band marine radar images of a long-crested sea (paper Sec. II.B, Eqs. 3-4).

Geometry: the antenna stands at horizontal position ``antenna_x`` (x = 0 m for the generated
data, the near edge of the saved window) at height ``antenna_height`` z_a above the still
water level, and looks along +x. A surface point (x, eta) at range R = x - antenna_x sees the
antenna along u = (-R, z_a - eta); its facet normal is n = (-eta_x, 1).

- Tilt modulation (Eq. 3): T = c1 cos(Theta~) + c2 with cos(Theta~) = n.u / (|n| |u|), where
  the facet faces the antenna (|Theta~| <= pi/2, i.e. n.u >= 0), else 0.
- Shadowing (Eq. 4): with the nominal incidence angle Theta = atan(R / (z_a - eta)), a point is
  dark if any strictly nearer point has Theta' >= Theta (a nearer point at exactly the same
  angle hides it too: the ray grazes it first). The point itself never shadows itself.
- Intensity: xi = 0 where shadowed, T elsewhere, optionally plus Gaussian noise.

The calibration constants c1, c2 are not given in the paper (they depend on the radar
system); c1 = 1, c2 = 0 make xi the plain cosine of the local incidence angle. The antenna
height is not given either: 30 m, the middle of the 20-45 m typical of a platform or a ship's
mast, is our default.

All functions take fields shaped ``(..., nx, nt)`` (x second-to-last, as everywhere in
pinowave), are batched over leading dimensions and keep the dtype and device of ``eta``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Annotated

import torch

from pinowave.configs import FINITE, NON_NEGATIVE, POSITIVE
from pinowave.physics.spectral import spectral_derivative
from pinowave.sensors.buoys import SensorInputError

__all__ = [
    "DEFAULT_ANTENNA_HEIGHT",
    "DEFAULT_INTERVAL",
    "RadarInstrument",
    "nominal_incidence_angle",
    "radar_image_mismatch",
    "radar_intensity",
    "radar_snapshots",
    "shadow_mask",
    "snapshot_stride",
    "surface_slope",
    "tilt_modulation",
]

DEFAULT_ANTENNA_HEIGHT: float = 30.0
"""Antenna height above still water z_a [m] (our choice; the paper does not give it)."""

DEFAULT_INTERVAL: float = 2.0
"""Antenna rotation period Delta t_r [s] between two snapshots (paper Sec. II.C.1)."""


@dataclass(frozen=True)
class RadarInstrument:
    """What the snapshots of an X-band radar depend on besides the sea (paper Eqs. 3-4).

    Declared once: the generation config (``sensors.radar``) and the record of a file's
    radar (attributes ``radar_<name>``) both hold these fields.

    Attributes:
        antenna_height: Antenna height above still water z_a [m].
        c1: Tilt-modulation scale (calibration constant; the paper gives none: 1).
        c2: Tilt-modulation offset (calibration constant; 0).
        interval: Rotation period between snapshots [s].
        noise_std: Standard deviation of additive Gaussian intensity noise (0: none).
    """

    antenna_height: Annotated[float, POSITIVE] = DEFAULT_ANTENNA_HEIGHT
    c1: Annotated[float, FINITE] = 1.0
    c2: Annotated[float, FINITE] = 0.0
    interval: Annotated[float, POSITIVE] = DEFAULT_INTERVAL
    noise_std: Annotated[float, NON_NEGATIVE] = 0.0

    def instrument(self) -> dict[str, float]:
        """The instrument's fields alone (a subclass's own fields left out), by name."""
        return {item.name: float(getattr(self, item.name)) for item in dataclasses.fields(RadarInstrument)}


def snapshot_stride(dt: float, interval: float) -> int:
    """Number of output time steps between two radar snapshots.

    Args:
        dt: Time step of the field [s], positive.
        interval: Rotation period of the antenna Delta t_r [s], a positive multiple of ``dt``.

    Returns:
        ``round(interval / dt)``, at least 1.

    Raises:
        SensorInputError: If either value is not positive, or ``interval`` is not a multiple of
            ``dt`` (relative tolerance 1e-9).
    """
    for name, value in (("dt", dt), ("interval", interval)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise SensorInputError(f"snapshot_stride: {name} must be a positive number of seconds, got {value!r}")
    stride = round(interval / dt)
    if stride < 1 or abs(stride * dt - interval) > 1e-9 * interval:
        raise SensorInputError(
            f"snapshot_stride: radar interval {interval!r} s is not a multiple of the time step {dt!r} s"
        )
    return stride


def _check_geometry(
    caller: str, eta: torch.Tensor, x: torch.Tensor, antenna_height: float, antenna_x: float
) -> torch.Tensor:
    """Validate the common arguments; return the range R [m] shaped ``(nx, 1)`` like eta."""
    if eta.dim() < 2 or not eta.is_floating_point():
        raise SensorInputError(
            f"{caller}: eta must be a floating-point tensor shaped (..., nx, nt), got shape "
            f"{tuple(eta.shape)} dtype {eta.dtype}"
        )
    nx = eta.shape[-2]
    if x.dim() != 1 or x.shape[0] != nx:
        raise SensorInputError(f"{caller}: x must have shape ({nx},) to match eta, got {tuple(x.shape)}")
    if not isinstance(antenna_height, (int, float)) or not math.isfinite(antenna_height) or antenna_height <= 0:
        raise SensorInputError(f"{caller}: antenna_height must be a positive number of metres, got {antenna_height!r}")
    range_ = x.to(device=eta.device, dtype=eta.dtype) - antenna_x
    if nx > 1 and not bool((range_[1:] > range_[:-1]).all()):
        raise SensorInputError(f"{caller}: x must be strictly increasing")
    if bool((range_ < 0).any()):
        raise SensorInputError(
            f"{caller}: the antenna at x = {antenna_x} m must not lie beyond the first grid point "
            f"x = {float(x[0])} m (the radar looks along +x)"
        )
    highest = float(eta.detach().max()) if eta.numel() else -math.inf
    if highest >= antenna_height:
        raise SensorInputError(
            f"{caller}: the surface reaches {highest:.3g} m, not below the antenna height {antenna_height} m"
        )
    return range_.unsqueeze(-1)


def nominal_incidence_angle(
    eta: torch.Tensor, x: torch.Tensor, *, antenna_height: float = DEFAULT_ANTENNA_HEIGHT, antenna_x: float = 0.0
) -> torch.Tensor:
    """Nominal incidence angle Theta = atan(R / (z_a - eta)) (paper, below Eq. 3).

    Args:
        eta: Surface elevation [m], shape ``(..., nx, nt)``, below ``antenna_height``.
        x: Grid positions [m], shape ``(nx,)``, strictly increasing, all ``>= antenna_x``.
        antenna_height: Antenna height above still water z_a [m].
        antenna_x: Horizontal position of the antenna [m].

    Returns:
        Theta [rad] in ``[0, pi/2)``, shape, dtype and device of ``eta``; 0 at the antenna's
        foot, growing towards pi/2 with range.

    Raises:
        SensorInputError: On shapes, a non-positive antenna height, points before the antenna
            or a surface that reaches the antenna.
    """
    range_ = _check_geometry("nominal_incidence_angle", eta, x, antenna_height, antenna_x)
    return torch.atan2(range_, antenna_height - eta)


def shadow_mask(
    eta: torch.Tensor, x: torch.Tensor, *, antenna_height: float = DEFAULT_ANTENNA_HEIGHT, antenna_x: float = 0.0
) -> torch.Tensor:
    """Geometric shadowing mask (paper Eq. 4): True where a nearer point hides the surface.

    A point r is dark if some r' with R(r') < R(r) has Theta(r') >= Theta(r). The maximum of
    Theta over the strictly nearer points is a cumulative maximum along x shifted by one point
    (the nearest point, at the antenna, has no nearer points and is never dark).

    Args:
        eta: Surface elevation [m], shape ``(..., nx, nt)``, below ``antenna_height``.
        x: Grid positions [m], shape ``(nx,)``, strictly increasing, all ``>= antenna_x``.
        antenna_height: Antenna height above still water z_a [m].
        antenna_x: Horizontal position of the antenna [m].

    Returns:
        Boolean tensor shaped like ``eta`` (True = shadowed), on its device.

    Raises:
        SensorInputError: As :func:`nominal_incidence_angle`.
    """
    theta = nominal_incidence_angle(eta, x, antenna_height=antenna_height, antenna_x=antenna_x)
    nearest_max = torch.cummax(theta, dim=-2).values
    # Exclusive maximum: shift by one along x, -inf in front so the first point stays lit.
    in_front = torch.full_like(theta[..., :1, :], -math.inf)
    max_of_nearer_points = torch.cat([in_front, nearest_max[..., :-1, :]], dim=-2)
    return max_of_nearer_points >= theta


def surface_slope(eta: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Slope eta_x by second-order finite differences (centred inside, one-sided at the ends).

    The saved window is not periodic, so a spectral derivative would need a Tukey taper that
    changes the slope within alpha/2 of the domain at both ends (about 49 m of 1953 m at
    alpha = 0.05), i.e. right in front of the antenna. Centred differences have no edge
    artefact; their relative error (k dx)^2 / 6 is 1 % for a 100 m wave at dx = 3.9 m.
    Callers holding the periodic field should pass its exact spectral slope instead.

    Args:
        eta: Surface elevation [m], shape ``(..., nx, nt)`` with nx >= 3.
        x: Grid positions [m], shape ``(nx,)``, strictly increasing (need not be uniform).

    Returns:
        eta_x [1], shape, dtype and device of ``eta``.
    """
    if eta.dim() < 2 or eta.shape[-2] < 3 or x.dim() != 1 or x.shape[0] != eta.shape[-2]:
        raise SensorInputError(
            f"surface_slope: need eta shaped (..., nx, nt) with nx >= 3 and x shaped (nx,), got "
            f"{tuple(eta.shape)} and {tuple(x.shape)}"
        )
    return torch.gradient(eta, spacing=(x.to(device=eta.device, dtype=eta.dtype),), dim=-2, edge_order=2)[0]


def tilt_modulation(
    eta: torch.Tensor,
    x: torch.Tensor,
    *,
    antenna_height: float = DEFAULT_ANTENNA_HEIGHT,
    c1: float = 1.0,
    c2: float = 0.0,
    slope: torch.Tensor | None = None,
    antenna_x: float = 0.0,
) -> torch.Tensor:
    """Tilt modulation T (paper Eq. 3), without shadowing.

    T = c1 n.u / (|n| |u|) + c2 with n = (-eta_x, 1), u = (antenna_x - x, z_a - eta), on
    facets that face the antenna (n.u >= 0); 0 on facets that face away. On a flat sea
    T = c1 cos(Theta) + c2 with the nominal incidence angle Theta.

    Args:
        eta: Surface elevation [m], shape ``(..., nx, nt)``, below ``antenna_height``.
        x: Grid positions [m], shape ``(nx,)``, strictly increasing, all ``>= antenna_x``.
        antenna_height: Antenna height above still water z_a [m].
        c1: Calibration scale (not given in the paper; 1 by default).
        c2: Calibration offset (not given in the paper; 0 by default).
        slope: eta_x shaped like ``eta``; by default :func:`surface_slope` (finite differences).
        antenna_x: Horizontal position of the antenna [m].

    Returns:
        T shaped like ``eta``; differentiable with respect to ``eta`` (and ``slope``).

    Raises:
        SensorInputError: As :func:`nominal_incidence_angle`, or a ``slope`` of another shape.
    """
    range_ = _check_geometry("tilt_modulation", eta, x, antenna_height, antenna_x)
    if slope is None:
        slope = surface_slope(eta, x)
    elif slope.shape != eta.shape:
        raise SensorInputError(
            f"tilt_modulation: slope must have the shape of eta {tuple(eta.shape)}, got {tuple(slope.shape)}"
        )
    height_above_facet = antenna_height - eta
    # n.u with n = (-eta_x, 1) and u = (-R, z_a - eta)
    normal_dot_view = slope * range_ + height_above_facet
    norms = torch.sqrt(1.0 + slope * slope) * torch.sqrt(range_ * range_ + height_above_facet * height_above_facet)
    cos_local_incidence = normal_dot_view / norms
    faces_antenna = cos_local_incidence >= 0
    return torch.where(faces_antenna, c1 * cos_local_incidence + c2, torch.zeros_like(cos_local_incidence))


def radar_intensity(
    eta: torch.Tensor,
    x: torch.Tensor,
    *,
    antenna_height: float = DEFAULT_ANTENNA_HEIGHT,
    c1: float = 1.0,
    c2: float = 0.0,
    slope: torch.Tensor | None = None,
    antenna_x: float = 0.0,
) -> torch.Tensor:
    """Noise-free backscatter intensity xi (paper Eq. 4): 0 where shadowed, tilt elsewhere.

    Args:
        eta, x, antenna_height, c1, c2, slope, antenna_x: As :func:`tilt_modulation`.

    Returns:
        xi shaped like ``eta``.
    """
    tilt = tilt_modulation(eta, x, antenna_height=antenna_height, c1=c1, c2=c2, slope=slope, antenna_x=antenna_x)
    dark = shadow_mask(eta, x, antenna_height=antenna_height, antenna_x=antenna_x)
    return torch.where(dark, torch.zeros_like(tilt), tilt)


def radar_image_mismatch(
    eta_snapshots: torch.Tensor,
    intensity: torch.Tensor,
    x: torch.Tensor,
    *,
    antenna_height: float = DEFAULT_ANTENNA_HEIGHT,
    antenna_x: float = 0.0,
    window_alpha: float = 0.05,
    rows: slice = slice(None),
) -> torch.Tensor:
    """How far the radar images of an elevation are from the observed ones, free of calibration.

    The intensity of a lit pixel is ``c1 cos(Theta~) + c2`` (paper Eq. 3) with constants c1 > 0,
    c2 that a real radar does not know. Removing each range bin's mean over the snapshots
    removes c2 and the range trend of the nominal incidence angle; what is left, the wave
    modulation, is c1 times the modulation of the elevation's own tilt. The mismatch is one
    minus the cosine similarity of the two modulations over the lit pixels:

        a_obs = xi - <xi>_t,   a = T(eta) - <T(eta)>_t   (means over the lit snapshots of a bin)
        mismatch = 1 - <a, a_obs> / (|a| |a_obs|)

    It is 0 for the true elevation (up to the slope's discretisation), about 1 for one whose
    waves stand a quarter wavelength off, up to 2 for the mirror image; it does not depend
    on c1 > 0 and c2, and hardly on the amplitude of eta (a buoy has to set that). Pixels the
    radar saw dark (``intensity <= 0``) are left out: shadowing says little about the phase.
    With receiver noise, dark pixels that the noise lifts above 0 stay in and only add
    uncorrelated noise.

    Args:
        eta_snapshots: Elevation [m] at the snapshot times, ``(batch, nx, n_snapshots)``.
        intensity: Observed intensities, same shape.
        x: Grid positions [m], ``(nx,)``, uniform, strictly increasing, all ``>= antenna_x``.
        antenna_height: Antenna height above still water z_a [m].
        antenna_x: Horizontal position of the antenna [m].
        window_alpha: Tukey parameter of the x taper before the spectral slope (the window is
            not periodic; the slope is exact away from the tapered ends).
        rows: The x rows compared (e.g. the loss's central region).

    Returns:
        Mismatch per sample, ``(batch,)``, in [0, 2]; differentiable with respect to
        ``eta_snapshots``. A sample without modulated lit pixels gets 1.

    Raises:
        SensorInputError: On shapes, or as :func:`tilt_modulation`.
    """
    if eta_snapshots.dim() != 3 or intensity.shape != eta_snapshots.shape:
        raise SensorInputError(
            "radar_image_mismatch: eta_snapshots and intensity must both be shaped (batch, nx, n_snapshots), "
            f"got {tuple(eta_snapshots.shape)} and {tuple(intensity.shape)}"
        )
    if x.dim() != 1 or x.shape[0] != eta_snapshots.shape[-2] or x.shape[0] < 3:
        raise SensorInputError(
            f"radar_image_mismatch: x must have shape ({eta_snapshots.shape[-2]},) with at least 3 points, got {tuple(x.shape)}"
        )
    intensity = intensity.to(eta_snapshots.dtype)
    dx = float(x[1] - x[0])
    # Finite differences miss most of the slope of the short waves, which dominate the tilt
    # modulation: on the true elevation they leave a mismatch of about 0.08, the spectral slope
    # none in the central region.
    slope = spectral_derivative(eta_snapshots, dx, dim=-2, window_alpha=window_alpha)
    tilt = tilt_modulation(eta_snapshots, x, antenna_height=antenna_height, slope=slope, antenna_x=antenna_x)
    lit = (intensity > 0).to(eta_snapshots.dtype)[:, rows]
    counts = lit.sum(-1, keepdim=True).clamp_min(1.0)

    def modulation(image: torch.Tensor) -> torch.Tensor:
        image = image[:, rows]
        return lit * (image - (lit * image).sum(-1, keepdim=True) / counts)

    observed, predicted = modulation(intensity), modulation(tilt)
    dot = (observed * predicted).sum(dim=(-2, -1))
    norms = observed.square().sum(dim=(-2, -1)).sqrt() * predicted.square().sum(dim=(-2, -1)).sqrt()
    tiny = torch.finfo(eta_snapshots.dtype).tiny
    return 1.0 - torch.where(norms > tiny, dot / norms.clamp_min(tiny), torch.zeros_like(dot))


def radar_snapshots(
    eta: torch.Tensor,
    x: torch.Tensor,
    *,
    dt: float,
    interval: float = DEFAULT_INTERVAL,
    antenna_height: float = DEFAULT_ANTENNA_HEIGHT,
    c1: float = 1.0,
    c2: float = 0.0,
    slope: torch.Tensor | None = None,
    noise_std: float = 0.0,
    generator: torch.Generator | None = None,
    antenna_x: float = 0.0,
) -> torch.Tensor:
    """Radar image sequence: one snapshot of xi per antenna rotation.

    Snapshot j is the intensity at time index ``j * snapshot_stride(dt, interval)``, so a
    100 s record at dt = 0.2 s with the paper's 2.0 s rotation gives 50 snapshots at
    t = 0, 2, ..., 98 s. The rotation is taken as instantaneous along the range (the beam
    sweeps a 2 km line in microseconds of its rotation).

    Args:
        eta: Surface elevation [m], shape ``(..., nx, nt)``, below ``antenna_height``.
        x: Grid positions [m], shape ``(nx,)``, strictly increasing, all ``>= antenna_x``.
        dt: Time step of ``eta`` [s].
        interval: Rotation period Delta t_r [s], a multiple of ``dt``.
        antenna_height, c1, c2, antenna_x: As :func:`tilt_modulation`.
        slope: eta_x shaped like ``eta`` (all time steps); default finite differences.
        noise_std: Standard deviation of additive Gaussian noise on xi (every pixel, shadowed
            ones included, as a receiver noise floor); 0 for none.
        generator: Random generator for the noise (on the device of ``eta``), for
            reproducible noise; the global one if None.

    Returns:
        Intensities shaped ``(..., nx, n_snapshots)`` with ``n_snapshots = ceil(nt / stride)``.

    Raises:
        SensorInputError: As :func:`tilt_modulation` and :func:`snapshot_stride`, or a
            negative ``noise_std``.
    """
    stride = snapshot_stride(dt, interval)
    if not isinstance(noise_std, (int, float)) or not math.isfinite(noise_std) or noise_std < 0:
        raise SensorInputError(f"radar_snapshots: noise_std must be a non-negative number, got {noise_std!r}")
    if eta.dim() < 2:
        raise SensorInputError(f"radar_snapshots: eta must be shaped (..., nx, nt), got shape {tuple(eta.shape)}")
    if slope is not None and slope.shape != eta.shape:
        raise SensorInputError(
            f"radar_snapshots: slope must have the shape of eta {tuple(eta.shape)}, got {tuple(slope.shape)}"
        )
    if slope is None:
        # the slope along x of each snapshot does not need the other time steps
        slope = surface_slope(eta[..., ::stride], x)
    else:
        slope = slope[..., ::stride]
    intensity = radar_intensity(
        eta[..., ::stride], x, antenna_height=antenna_height, c1=c1, c2=c2, slope=slope, antenna_x=antenna_x
    )
    if noise_std > 0:
        noise = torch.randn(intensity.shape, generator=generator, dtype=intensity.dtype, device=intensity.device)
        intensity = intensity + noise_std * noise
    return intensity
