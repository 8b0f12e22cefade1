"""Figures logged with a test run: the SSP heat map (paper Figs. 4, 6) and reconstruction
panels (paper Figs. 3, 5).

Built on ``matplotlib.figure.Figure`` without pyplot, so no GUI backend is touched and nothing
global changes; each function writes one PNG and closes its figure.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure

from pinowave.physics.regions import central_slices
from pinowave.sensors import sensor_case

__all__ = ["forecast_panel", "forecast_skill_curves", "reconstruction_panel", "ssp_heatmap"]


def ssp_heatmap(
    peak_wavelength: np.ndarray,
    steepness: np.ndarray,
    ssp: np.ndarray,
    path: str | Path,
    *,
    title: str = "mean SSP(eta) on the test set",
) -> Path | None:
    """Mean SSP per (Lp, epsilon) cell, as in paper Figs. 4 and 6.

    Args:
        peak_wavelength: Lp of each sample [m], shape ``(n,)``.
        steepness: epsilon of each sample, shape ``(n,)``.
        ssp: SSP of each sample, shape ``(n,)``.
        path: PNG file to write.
        title: Figure title.

    Returns:
        ``path``, or ``None`` (nothing written) when no sample has finite Lp, epsilon and SSP,
        as for real measurements without sea-state metadata.
    """
    peak_wavelength, steepness, ssp = (np.asarray(a, dtype=float) for a in (peak_wavelength, steepness, ssp))
    known = np.isfinite(peak_wavelength) & np.isfinite(steepness) & np.isfinite(ssp)
    if not known.any():
        return None
    # Rounding merges float noise such as 0.07000000001 into one cell.
    lp_values = np.unique(np.round(peak_wavelength[known], 6))
    eps_values = np.unique(np.round(steepness[known], 6))
    lp_index = np.searchsorted(lp_values, np.round(peak_wavelength[known], 6))
    eps_index = np.searchsorted(eps_values, np.round(steepness[known], 6))
    total = np.zeros((eps_values.size, lp_values.size))
    count = np.zeros_like(total)
    np.add.at(total, (eps_index, lp_index), ssp[known])
    np.add.at(count, (eps_index, lp_index), 1.0)
    with np.errstate(invalid="ignore"):
        mean = total / count  # NaN where no sample falls into a cell

    figure = Figure(figsize=(1.0 + 0.55 * lp_values.size, 1.2 + 0.4 * eps_values.size), layout="constrained")
    axes = figure.add_subplot()
    image = axes.imshow(mean, origin="lower", aspect="auto", cmap="viridis")
    axes.set_xticks(range(lp_values.size), [f"{v:g}" for v in lp_values], rotation=90)
    axes.set_yticks(range(eps_values.size), [f"{v:g}" for v in eps_values])
    axes.set_xlabel("peak wavelength $L_p$ [m]")
    axes.set_ylabel(r"steepness $\epsilon$")
    axes.set_title(title)
    if mean.size <= 400:
        for (row, column), value in np.ndenumerate(mean):
            if np.isfinite(value):
                axes.text(column, row, f"{value:.3f}", ha="center", va="center", fontsize=6, color="w")
    figure.colorbar(image, ax=axes, label="SSP")
    return _save(figure, path)


def reconstruction_panel(
    *,
    x: np.ndarray,
    t: np.ndarray,
    case: str,
    measurements: np.ndarray,
    sensor_index: np.ndarray,
    eta_pred: np.ndarray,
    phis_pred: np.ndarray,
    path: str | Path,
    eta_ref: np.ndarray | None = None,
    phis_ref: np.ndarray | None = None,
    t_radar: np.ndarray | None = None,
    shadow: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """One sample's measurements, reconstruction, reference and cross-sections (paper Figs. 3, 5).

    The top row shows the surface elevation, the bottom row the surface potential; columns
    are the measurements, the reconstruction, the reference (when known) and time series at
    three positions (the middle sensor and the midpoints to its neighbours). Fields are shown
    on the central region, where the reconstruction is evaluated.

    Args:
        x: Grid positions [m], shape ``(nx,)``.
        t: Times [s], shape ``(nt,)``.
        case: ``"buoy"`` or ``"radar"``.
        measurements: Buoy series [m] ``(n_buoys, nt)`` or radar intensities ``(nx, n_snapshots)``.
        sensor_index: Grid indices of the buoys (the calibration buoy in the radar case).
        eta_pred: Reconstructed elevation [m], ``(nx, nt)``.
        phis_pred: Reconstructed surface potential [m^2/s], ``(nx, nt)``.
        path: PNG file to write.
        eta_ref: Reference elevation [m], ``(nx, nt)``, if the file has ground truth.
        phis_ref: Reference surface potential [m^2/s], ``(nx, nt)``, if known.
        t_radar: Radar snapshot times [s] ``(n_snapshots,)``; required for ``case="radar"``.
        shadow: Radar case: True where a snapshot pixel is geometrically shadowed (paper
            Eq. 4), ``(nx, n_snapshots)``; drawn in colour over the grey intensities.
        title: Figure title (sample id, Lp, epsilon, SSPs).

    Returns:
        ``path``.
    """
    x_slice, t_slice = central_slices(eta_pred.shape[-2], eta_pred.shape[-1])
    xc, tc = x[x_slice], t[t_slice]
    extent = (tc[0], tc[-1], xc[0], xc[-1])
    has_reference = eta_ref is not None
    columns = 4 if has_reference else 3
    figure = Figure(figsize=(4.0 * columns, 7.0), layout="constrained")
    grid = figure.subplots(2, columns, squeeze=False)
    sensor_index = np.asarray(sensor_index, dtype=int)
    cuts = _cross_section_indices(sensor_index, eta_pred.shape[-2])

    _draw_measurements(grid[0, 0], case, measurements, x, t, sensor_index, t_radar, x_slice, t_slice, shadow)
    grid[1, 0].axis("off")
    rows = [
        ("\\eta", "m", eta_pred, eta_ref),
        ("\\Phi^s", "m$^2$/s", phis_pred, phis_ref),
    ]
    for row, (symbol, unit, predicted, reference) in enumerate(rows):
        fields = [predicted] + ([reference] if has_reference else [])
        limit = float(max(np.abs(f[x_slice, t_slice]).max() for f in fields)) or 1.0
        labels = [f"reconstruction $\\tilde{{{symbol}}}$", f"reference ${symbol}$"]
        for column, (field, label) in enumerate(zip(fields, labels), start=1):
            axes = grid[row, column]
            image = axes.imshow(
                field[x_slice, t_slice], origin="lower", aspect="auto", extent=extent,
                cmap="RdBu_r", vmin=-limit, vmax=limit,
            )
            for index in cuts:
                axes.axhline(x[index], color="k", lw=0.6, ls="--")
            axes.set_title(label)
            axes.set_xlabel("t [s]")
            axes.set_ylabel("x [m]")
            figure.colorbar(image, ax=axes, label=unit)
        sections = grid[row, columns - 1]
        offset = 0.0
        step = 2.2 * limit
        for index in cuts:
            sections.plot(tc, predicted[index, t_slice] + offset, color="C0", lw=1.0)
            if reference is not None:
                sections.plot(tc, reference[index, t_slice] + offset, color="k", lw=0.8, ls="--")
            sections.text(tc[0], offset + 0.6 * limit, f"x = {x[index]:.0f} m", fontsize=7)
            offset += step
        sections.set_yticks([])
        sections.set_xlabel("t [s]")
        legend = "blue: reconstruction, dashed: reference" if has_reference else "reconstruction"
        sections.set_title(f"cross-sections ({legend})", fontsize=8)
    if title:
        figure.suptitle(title)
    return _save(figure, path)


def forecast_panel(
    *,
    x: np.ndarray,
    t: np.ndarray,
    eta: np.ndarray,
    zone: np.ndarray,
    path: str | Path,
    eta_true: np.ndarray | None = None,
    point_x: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """One sample's forecast over x and t with its predictable zone outlined.

    Args:
        x: Positions [m] ``(nx,)``.
        t: Forecast times [s] ``(nt,)``.
        eta: Predicted elevation [m] ``(nx, nt)``.
        zone: Predictable zone, bool ``(nx, nt)`` (drawn as a black outline).
        path: PNG file to write.
        eta_true: The recorded future [m] ``(nx, nt)``, if known: adds the truth and the
            error inside the zone.
        point_x: Positions [m] of the predicted point series (dashed lines).
        title: Figure title.

    Returns:
        ``path``.
    """
    panels = [("forecast $\\tilde\\eta$", eta)]
    if eta_true is not None:
        panels += [("recorded future $\\eta$", eta_true), ("error in the zone", np.where(zone, eta - eta_true, np.nan))]
    figure = Figure(figsize=(4.2 * len(panels), 4.2), layout="constrained")
    grid = figure.subplots(1, len(panels), squeeze=False)[0]
    limit = float(np.nanmax(np.abs(eta))) or 1.0
    extent = (t[0], t[-1], x[0], x[-1])
    for axes, (label, field) in zip(grid, panels):
        image = axes.imshow(field, origin="lower", aspect="auto", extent=extent, cmap="RdBu_r", vmin=-limit, vmax=limit)
        if zone.any():
            axes.contour(t, x, zone.astype(float), levels=[0.5], colors="k", linewidths=1.0)
        for position in np.atleast_1d(point_x if point_x is not None else []):
            axes.axhline(position, color="k", lw=0.6, ls="--")
        axes.set_title(label)
        axes.set_xlabel("t [s]")
        axes.set_ylabel("x [m]")
        figure.colorbar(image, ax=axes, label="m")
    figure.suptitle((title + " | " if title else "") + "black outline: predictable zone")
    return _save(figure, path)


def forecast_skill_curves(skill: dict[str, np.ndarray], reconstruction_ssp: float, path: str | Path) -> Path:
    """SSP inside the predictable zone against the horizon, for the forecast and baselines.

    Args:
        skill: Columns ``horizon_s`` and ``ssp_<method>`` (``pinowave forecast --score``).
        reconstruction_ssp: The reconstruction SSP of the same samples (a horizontal line).
        path: PNG file to write.

    Returns:
        ``path``.
    """
    labels = {
        "ssp_forecast": "HOSM from the reconstruction",
        "ssp_linear": "linear from the reconstruction",
        "ssp_persistence": "persistence (frozen snapshot)",
        "ssp_true_state": "HOSM from the true state",
    }
    figure = Figure(figsize=(6.5, 4.2), layout="constrained")
    axes = figure.subplots()
    for key, label in labels.items():
        if key in skill:
            axes.plot(skill["horizon_s"], skill[key], label=label)
    if np.isfinite(reconstruction_ssp):
        axes.axhline(reconstruction_ssp, color="k", ls=":", label=f"reconstruction ({reconstruction_ssp:.3f})")
    axes.set_xlabel("horizon after the record [s]")
    axes.set_ylabel("mean SSP(eta) in the predictable zone")
    axes.set_ylim(0.0, 1.0)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8)
    return _save(figure, path)


def _cross_section_indices(sensor_index: np.ndarray, nx: int) -> list[int]:
    """The middle sensor and the midpoints between it and its neighbours (paper Fig. 3)."""
    middle = len(sensor_index) // 2
    centre = int(sensor_index[middle])
    if len(sensor_index) >= 3:
        before = (int(sensor_index[middle - 1]) + centre) // 2
        after = (centre + int(sensor_index[middle + 1])) // 2
    else:
        quarter = nx // 8
        before, after = max(centre - quarter, 0), min(centre + quarter, nx - 1)
    return [before, centre, after]


def _draw_measurements(axes, case, measurements, x, t, sensor_index, t_radar, x_slice, t_slice, shadow=None) -> None:
    if sensor_case(case).sparse_axis == "t":  # snapshots over x: an image per time
        times = t_radar if t_radar is not None else np.arange(measurements.shape[-1])
        xc = x[x_slice]
        extent = (times[0], times[-1], xc[0], xc[-1])
        # Robust grey scale: the near-range intensities are ~10x the far ones (incidence angle).
        visible = measurements[x_slice]
        high = float(np.percentile(visible, 99)) if visible.size else 1.0
        axes.imshow(visible, origin="lower", aspect="auto", cmap="gray", extent=extent, vmin=0.0, vmax=high or 1.0)
        title = "radar intensity $\\xi_m$"
        if shadow is not None:
            dark = np.asarray(shadow, dtype=bool)[x_slice]
            overlay = np.ma.masked_where(~dark, np.ones(dark.shape))
            orange = ListedColormap(["tab:orange"])
            axes.imshow(overlay, origin="lower", aspect="auto", cmap=orange, alpha=0.7, extent=extent, vmin=0, vmax=1)
            title += f", shadowed {100.0 * dark.mean():.0f} % (orange)"
        axes.axhline(x[sensor_index[len(sensor_index) // 2]], color="C0", lw=1.0, label="calibration buoy")
        axes.legend(fontsize=7, loc="upper right")
        axes.set_title(title, fontsize=9)
    else:
        # Top-down view of each buoy series as a thin strip at its position, as in paper Fig. 3.
        tc = t[t_slice]
        limit = float(np.abs(measurements[:, t_slice]).max()) or 1.0
        half_width = 0.012 * (x[x_slice][-1] - x[x_slice][0])
        for series, index in zip(measurements, sensor_index):
            axes.imshow(
                series[None, t_slice], origin="lower", aspect="auto", cmap="RdBu_r",
                vmin=-limit, vmax=limit,
                extent=(tc[0], tc[-1], x[index] - half_width, x[index] + half_width),
            )
        # The outer buoys sit on the edges of the central region: keep their whole strips.
        axes.set_ylim(x[x_slice][0] - half_width, x[x_slice][-1] + half_width)
        axes.set_xlim(tc[0], tc[-1])
        axes.set_title("buoy measurements $\\eta_m$")
    axes.set_xlabel("t [s]")
    axes.set_ylabel("x [m]")


def _save(figure: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    figure.clear()
    return path
