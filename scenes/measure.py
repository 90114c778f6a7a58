"""Measurements on scene results: angle of repose of a pile, mass-flow spectrum, CVFU, rolling distance.

NumPy only at import (SciPy imported inside the functions that use it). All inputs and outputs are SI:
positions and radii in m, times in s, angles returned in degrees where the name says ``_deg``.

- :func:`repose_angle` — the angle of repose of a pile measured from the particles, as the study's
  cylinder-lifting test reports it, but automatic: a free-surface profile on several azimuthal sectors and a
  line fitted to the flank of each; :func:`heap_repose_angle` does the same for the two flanks of a 2-D heap.
- :func:`amplitude_spectrum`, :func:`harmonic_amplitudes`, :func:`groove_passing_frequency` — the outlet
  mass-flow ripple of the fluted wheel at the groove-passing frequency Z·n/60 and its harmonics.
- :func:`cvfu` — the coefficient of variation of fertilization uniformity (paper eqs. 9–11). This is the
  one implementation; sensors and calibration import it from here.
- :func:`rolling_distance` — how far a particle rolls on the horizontal plate of the incline test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from warpdem.errors import ParameterError


# --------------------------------------------------------------------------------------------------------------
# input checks shared by the measurements


def _finite_array(name: str, value, ndim: int | None = None, last: int | None = None) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(name, value, "an array of numbers") from None
    if ndim is not None and a.ndim != ndim:
        shape = "[n]" if ndim == 1 else f"[n, {last}]"
        raise ParameterError(name, f"array of shape {a.shape}", f"an array of shape {shape}")
    if last is not None and a.shape[-1] != last:
        raise ParameterError(name, f"array of shape {a.shape}", f"an array of shape [n, {last}]")
    if not np.all(np.isfinite(a)):
        rows = ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1) if a.ndim else np.array([True])
        bad = int(np.flatnonzero(rows)[0])
        raise ParameterError(name, f"non-finite entry at index {bad}", "finite numbers")
    return a


def _unit_vector(name: str, value) -> np.ndarray:
    v = _finite_array(name, value, ndim=1)
    norm = float(np.linalg.norm(v)) if v.shape == (3,) else 0.0
    if norm == 0.0:
        raise ParameterError(name, value, "a non-zero 3-vector")
    return v / norm


# --------------------------------------------------------------------------------------------------------------
# CVFU (paper eqs. 9-11)


def cvfu(cell_mass, ddof: int = 1, axis: int = -1) -> float | np.ndarray:
    """Coefficient of variation of fertilization uniformity [%] of the masses collected in the cells.

    σ = s / m̄ × 100 %, with m̄ the mean cell mass (eq. 9) and s the sample standard deviation with n − 1 in
    the denominator (eq. 10, ``ddof = 1``, the default), eq. 11. ``cell_mass`` holds the n >= 2 cell masses
    along ``axis`` (any mass unit: the ratio is dimensionless), e.g. shape [cell_count] (returns a float) or
    [world_count, cell_count] (returns shape [world_count]). Every set of cells needs a positive mean.

    The CVFU column of the study's Table 20 is reproduced (to its 0.01 %) only with the population SD,
    ``ddof = 0``, not with its own eq. 10; ``ddof = 0`` is offered to compare with such published values.
    """
    if ddof not in (0, 1):
        raise ParameterError("ddof", ddof, "1 (sample SD, paper eq. 10) or 0 (population SD)")
    m = _finite_array("cell_mass", cell_mass)
    if m.ndim == 0:
        raise ParameterError("cell_mass", m.tolist(), "an array of at least 2 cell masses")
    try:
        n = m.shape[axis]
    except IndexError:
        raise ParameterError("axis", axis, f"an axis of the cell_mass array of shape {m.shape}") from None
    if n < 2:
        raise ParameterError("cell_mass", m.tolist(), "at least 2 cell masses along the cell axis")
    if np.any(m < 0.0):
        raise ParameterError("cell_mass", m.tolist(), "non-negative masses")
    mean = m.mean(axis=axis)
    if np.any(mean <= 0.0):
        raise ParameterError("cell_mass", m.tolist(), "cells holding some mass (mean > 0)")
    out = m.std(axis=axis, ddof=ddof) / mean * 100.0
    return float(out) if np.ndim(out) == 0 else out


# --------------------------------------------------------------------------------------------------------------
# angle of repose


@dataclass
class ReposeAngle:
    """Angle of repose of a pile measured on azimuthal sectors."""

    mean_deg: float
    """Mean of the valid sector angles [deg]."""
    sd_deg: float
    """Sample standard deviation (ddof = 1) of the valid sector angles [deg]; 0 with one sector."""
    sector_deg: np.ndarray
    """Angle of each sector [deg], shape [sector_count]; NaN where the flank had too few bins to fit."""
    pile_radius: np.ndarray
    """Radius of the pile base of each sector [m] (fitted flank line meets the floor), shape [sector_count]."""
    centre: np.ndarray
    """Point on the pile axis used [m], shape [3]."""
    floor_height: float
    """Height of the floor along the axis [m]."""

    @property
    def valid_sector_count(self) -> int:
        return int(np.count_nonzero(np.isfinite(self.sector_deg)))


def _frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing ``axis`` to a right-handed orthonormal frame; the first is the x axis
    (else the y axis) made perpendicular to ``axis``, so about z the azimuth is measured from +x."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = helper - (helper @ axis) * axis
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def _fit_line(x: np.ndarray, y: np.ndarray, min_points: int, scale: float) -> tuple[float, float] | None:
    """Robust line y = a + b x: Theil-Sen start (median of the pairwise slopes, so one hole in the surface
    cannot tilt it), then least squares on the points within 3 robust SDs, or ``scale``, of that line.
    Returns (a, b), or None with fewer than ``min_points`` points."""
    if x.size < min_points:
        return None
    i, j = np.triu_indices(x.size, 1)
    dx = x[j] - x[i]
    ok = dx != 0.0
    if not ok.any():
        return None
    b = float(np.median((y[j] - y[i])[ok] / dx[ok]))
    a = float(np.median(y - b * x))
    residual = y - (a + b * x)
    mad = 1.4826 * float(np.median(np.abs(residual)))
    keep = np.abs(residual) <= max(3.0 * mad, scale)
    if keep.sum() >= min_points:
        b, a = np.polyfit(x[keep], y[keep], 1)
    return float(a), float(b)


def _flank_fit(top_rho: np.ndarray, top: np.ndarray, floor: float, toe_height: float,
               fit_fraction: tuple[float, float], bin_width: float) -> tuple[float, float]:
    """Slope angle [deg] and base radius [m] of one sector's profile: ``top`` [m], the highest particle top
    of each radial bin, at that particle's distance ``top_rho`` [m] from the axis (NaN: empty bin).

    The base radius starts as the outer edge of the part of the profile that stands above ``toe_height``
    (contiguous from the axis, one empty bin tolerated), then becomes the radius where the fitted flank line
    meets the floor; the flank is the profile between the two fractions of that radius.
    """
    occupied = np.isfinite(top)
    standing = occupied & (top > floor + toe_height)
    last, gap = -1, 0
    for i in range(top.size):
        if standing[i]:
            last, gap = i, 0
        else:
            gap += 1
            if gap > 1 and last >= 0:
                break
    if last < 2:
        return math.nan, math.nan
    radius = (last + 1) * bin_width
    lo, hi = fit_fraction
    angle = math.nan
    for _ in range(4):  # the base radius converges in one or two passes
        sel = occupied & (top_rho >= lo * radius) & (top_rho <= hi * radius)
        line = _fit_line(top_rho[sel], top[sel], 3, 0.5 * bin_width)
        if line is None or line[1] >= 0.0:
            return math.nan, math.nan
        a, b = line
        angle = math.degrees(math.atan(-b))
        new_radius = (a - floor) / -b
        if abs(new_radius - radius) < 0.25 * bin_width:
            radius = new_radius
            break
        radius = new_radius
    return angle, radius


def _pile_inputs(particle_position, particle_radius, up, up_name, fit_fraction, bin_width):
    """Checked (position [n, 3], radius [n], unit up [3], fit fractions, bin width [m]) of a pile."""
    x = _finite_array("particle_position", particle_position, ndim=2, last=3)
    r = _finite_array("particle_radius", particle_radius, ndim=1)
    if r.shape[0] != x.shape[0]:
        raise ParameterError("particle_radius", f"{r.shape[0]} radii", f"one radius per particle ({x.shape[0]})")
    if np.any(r <= 0.0):
        raise ParameterError("particle_radius", float(r.min()), "radii > 0")
    up = _unit_vector(up_name, up)
    lo, hi = fit_fraction
    if not 0.0 <= lo < hi <= 1.0:
        raise ParameterError("fit_fraction", fit_fraction, "two fractions 0 <= lower < upper <= 1")
    width = float(2.0 * r.mean()) if bin_width is None else float(bin_width)
    if not width > 0.0:
        raise ParameterError("bin_width", bin_width, "a width > 0 m")
    return x, r, up, (float(lo), float(hi)), width


def _centre(x: np.ndarray, r: np.ndarray, centre) -> np.ndarray:
    """``centre`` checked, or the volume-weighted centroid of the particles [m], shape [3]."""
    if centre is None:
        volume = r**3
        return (x * volume[:, None]).sum(axis=0) / volume.sum()
    c = _finite_array("centre", centre, 1)
    if c.shape != (3,):
        raise ParameterError("centre", centre, "a point [x, y, z] in m")
    return c


def _sector_flanks(rho, sector, sector_count, top_height, floor, width, fit_fraction, diameter, particle_count):
    """Flank angle [deg] and base radius [m] of each sector, shape [sector_count] each.

    ``rho`` [m] is each particle's distance from the axis (or crest), ``sector`` its sector index and
    ``top_height`` [m] the height of its top along the axis. The surface point of a radial bin is the particle
    with the highest top, placed at its own distance: placing it at the bin centre would bias the slope,
    since a bin with more particles (farther out) has its highest one nearer its inner edge.
    """
    nbin = int(rho.max() // width) + 1
    radial = (rho // width).astype(int)
    order = np.lexsort((top_height, radial, sector))
    group = sector[order] * nbin + radial[order]
    last = order[np.append(group[1:] != group[:-1], True)]
    top = np.full((sector_count, nbin), np.nan)
    top_rho = np.full((sector_count, nbin), np.nan)
    top[sector[last], radial[last]] = top_height[last]
    top_rho[sector[last], radial[last]] = rho[last]

    toe = 1.5 * diameter  # one loose layer on the floor is toe, two layers are pile
    angles = np.full(sector_count, np.nan)
    radii = np.full(sector_count, np.nan)
    for s in range(sector_count):
        angles[s], radii[s] = _flank_fit(top_rho[s], top[s], floor, toe, fit_fraction, width)
    valid = np.count_nonzero(np.isfinite(angles))
    need = max(1, (sector_count + 1) // 2)
    if valid < need:
        raise ParameterError("particle_position", f"a pile of {particle_count} particles",
                             f"a pile whose flank spans at least 3 radial bins of {width * 1e3:.3g} mm on "
                             f"{need} of {sector_count} sectors (got {valid})")
    return angles, radii


def _result(angles, radii, centre, floor) -> ReposeAngle:
    valid = angles[np.isfinite(angles)]
    sd = float(valid.std(ddof=1)) if valid.size > 1 else 0.0
    return ReposeAngle(float(valid.mean()), sd, angles, radii, centre, floor)


def repose_angle(particle_position, particle_radius, centre=None, axis=(0.0, 0.0, 1.0), floor_height=None,
                 sector_count: int = 8, bin_width: float | None = None,
                 fit_fraction: tuple[float, float] = (0.25, 0.75)) -> ReposeAngle:
    """Angle of repose [deg] of a conical pile, from its free surface on ``sector_count`` azimuthal sectors.

    Args:
        particle_position: particle centres [m], shape [particle_count, 3].
        particle_radius: particle radii [m], shape [particle_count].
        centre: a point on the pile axis [m], shape [3]; default: the volume-weighted centroid of the
            particles (on a symmetric pile it lies on the axis).
        axis: upward direction of the pile axis (normal of the floor), shape [3]; normalised here.
        floor_height: height of the floor along ``axis`` (``dot(x, axis)``) [m]; default: the lowest
            particle bottom.
        sector_count: number of equal azimuthal sectors; about z, sector 0 starts at +x and they go
            counter-clockwise.
        bin_width: width of the radial bins [m]; default: the mean particle diameter.
        fit_fraction: the flank is fitted between these fractions of the pile's base radius, which leaves
            out the rounded top and the toe.

    In every sector and radial bin (by centre distance from the axis) the surface is the highest particle
    top, height + radius. A robust line fitted to the flank gives the sector's slope; the angle is
    atan(|slope|). The base radius is where that line meets the floor (refined with the fit range).
    Returns a :class:`ReposeAngle` (mean and sample SD over the sectors, and each sector's value).
    """
    x, r, up, fit, width = _pile_inputs(particle_position, particle_radius, axis, "axis", fit_fraction,
                                              bin_width)
    if int(sector_count) != sector_count or sector_count < 1:
        raise ParameterError("sector_count", sector_count, "an integer >= 1")
    sector_count = int(sector_count)
    c = _centre(x, r, centre)
    height = x @ up
    floor = float((height - r).min()) if floor_height is None else float(floor_height)
    e1, e2 = _frame(up)
    rel = x - c
    rho = np.hypot(rel @ e1, rel @ e2)
    phi = np.mod(np.arctan2(rel @ e2, rel @ e1), 2.0 * np.pi)
    sector = np.minimum((phi / (2.0 * np.pi) * sector_count).astype(int), sector_count - 1)
    angles, radii = _sector_flanks(rho, sector, sector_count, height + r, floor, width, fit,
                                   2.0 * float(r.mean()), x.shape[0])
    return _result(angles, radii, c, floor)


def cone_reading_deg(pile_height, base_radius) -> float:
    """The cone reading of a pile [°]: atan(height / base radius), the chord from the pile's edge to its apex —
    what a line drawn on a side image of the pile measures (an angle tool on a photograph or a screenshot). In the study's cylinder it lies
    4–5° below the flank fit of :func:`repose_angle` (a rounded apex, a spread toe); on a pile a few granules
    high it can lie above. NaN where either is unknown."""
    if not (math.isfinite(pile_height) and math.isfinite(base_radius)):
        return math.nan
    return math.degrees(math.atan2(pile_height, base_radius))


def heap_repose_angle(particle_position, particle_radius, direction=(1.0, 0.0, 0.0), up=(0.0, 0.0, 1.0),
                      crest=None, floor_height=None, bin_width: float | None = None,
                      fit_fraction: tuple[float, float] = (0.25, 0.75)) -> ReposeAngle:
    """Angles of repose [deg] of the two flanks of a 2-D heap (a wedge, uniform along its crest line).

    ``direction`` is the horizontal direction across the crest, ``up`` the floor normal (both shape [3],
    normalised here); ``crest`` a point on the crest line [m] (default: the volume-weighted centroid). The
    profile is taken against the distance from the crest along ``direction``; ``sector_deg`` holds the flank
    on the +direction side first, then the −direction side, and ``pile_radius`` each flank's half-width [m].
    Other arguments as in :func:`repose_angle`.
    """
    x, r, n, fit, width = _pile_inputs(particle_position, particle_radius, up, "up", fit_fraction, bin_width)
    d = _unit_vector("direction", direction)
    d = d - (d @ n) * n
    if np.linalg.norm(d) < 1e-6:
        raise ParameterError("direction", direction, "a direction across the crest, not along up")
    d /= np.linalg.norm(d)
    c = _centre(x, r, crest)
    height = x @ n
    floor = float((height - r).min()) if floor_height is None else float(floor_height)
    across = (x - c) @ d
    side = (across < 0.0).astype(int)
    angles, radii = _sector_flanks(np.abs(across), side, 2, height + r, floor, width, fit,
                                   2.0 * float(r.mean()), x.shape[0])
    return _result(angles, radii, c, floor)


# --------------------------------------------------------------------------------------------------------------
# mass-flow spectrum


def groove_passing_frequency(grooves: int, shaft_speed_rpm: float) -> float:
    """Groove-passing frequency f = Z·n/60 [Hz] of a fluted wheel with ``grooves`` Z at ``shaft_speed_rpm`` n."""
    if int(grooves) != grooves or grooves < 1:
        raise ParameterError("grooves", grooves, "an integer >= 1")
    if not shaft_speed_rpm > 0.0:
        raise ParameterError("shaft_speed_rpm", shaft_speed_rpm, "a speed > 0 rpm")
    return float(grooves) * float(shaft_speed_rpm) / 60.0


def _series(signal, dt: float, window: str) -> tuple[np.ndarray, np.ndarray]:
    """The mean-free series and its window weights."""
    from scipy.signal import get_window

    x = _finite_array("mass_flow", signal, ndim=1)
    if x.size < 8:
        raise ParameterError("mass_flow", f"{x.size} samples", "at least 8 samples")
    if not dt > 0.0:
        raise ParameterError("dt", dt, "a sample interval > 0 s")
    try:
        w = get_window(window, x.size, fftbins=True)
    except ValueError:
        raise ParameterError("window", window, "a scipy.signal window name, e.g. 'hann', 'boxcar'") from None
    return x - x.mean(), w


def amplitude_spectrum(mass_flow, dt: float, window: str = "hann") -> tuple[np.ndarray, np.ndarray]:
    """Single-sided amplitude spectrum of a mass-flow series sampled every ``dt`` [s].

    ``mass_flow`` has shape [sample_count] (any unit, e.g. kg/s). Returns (frequency [Hz], amplitude in the
    unit of the series), each of shape [sample_count // 2 + 1]. Normalisation: the mean is removed and
    reported at 0 Hz; at f > 0, A_k = 2 |Σ w_n x_n e^(−2πi k n / N)| / Σ w_n, so a sinusoid
    A sin(2π f t) whose frequency falls on a bin reads A (window ``window``, Hann by default; between bins
    the reading is lower, by up to 15 % for Hann — use :func:`harmonic_amplitudes` for a known frequency).
    """
    x, w = _series(mass_flow, dt, window)
    spectrum = 2.0 * np.abs(np.fft.rfft(w * x)) / w.sum()
    spectrum[0] = float(np.mean(np.asarray(mass_flow, dtype=np.float64)))
    return np.fft.rfftfreq(x.size, dt), spectrum


def harmonic_amplitudes(mass_flow, dt: float, fundamental_hz: float, harmonic_count: int = 3,
                        window: str = "hann") -> np.ndarray:
    """Amplitudes of the fundamental and its harmonics in a mass-flow series sampled every ``dt`` [s].

    Returns shape [harmonic_count]: entry h − 1 is the amplitude at h·``fundamental_hz``, in the unit of the
    series, evaluated at that exact frequency (windowed discrete-time Fourier transform, same normalisation as
    :func:`amplitude_spectrum`, so no loss between bins): A(f) = 2 |Σ w_n x_n e^(−2πi f n dt)| / Σ w_n.
    The series must cover at least 4 periods of the fundamental (so the Hann main lobe, ±2/T wide, separates
    neighbouring harmonics) and the highest harmonic must lie below the Nyquist frequency 1/(2 dt).
    """
    x, w = _series(mass_flow, dt, window)
    if not fundamental_hz > 0.0:
        raise ParameterError("fundamental_hz", fundamental_hz, "a frequency > 0 Hz")
    if int(harmonic_count) != harmonic_count or harmonic_count < 1:
        raise ParameterError("harmonic_count", harmonic_count, "an integer >= 1")
    duration = x.size * dt
    if duration * fundamental_hz < 4.0:
        raise ParameterError("mass_flow", f"{duration:g} s of samples",
                             f"a series of at least 4 periods of {fundamental_hz:g} Hz ({4.0 / fundamental_hz:g} s)")
    nyquist = 0.5 / dt
    if harmonic_count * fundamental_hz >= nyquist:
        raise ParameterError("harmonic_count", harmonic_count,
                             f"harmonics below the Nyquist frequency {nyquist:g} Hz "
                             f"(at most {math.ceil(nyquist / fundamental_hz) - 1})")
    t = np.arange(x.size) * dt
    f = fundamental_hz * np.arange(1, int(harmonic_count) + 1)
    phase = np.exp(-2j * np.pi * f[:, None] * t[None, :])
    return 2.0 * np.abs(phase @ (w * x)) / w.sum()


MIN_PERIODS = 4.5
"""Fundamental periods a windowed flow series spans at least in :func:`flow_harmonics` (harmonic_amplitudes
needs 4)."""


def flow_harmonics(flow, flow_time, window, fundamental_hz: float, sample_interval: float,
                   count: int = 3) -> list[float]:
    """Amplitudes [unit of ``flow``] at k · ``fundamental_hz``, k = 1 … (≤ ``count``, below Nyquist).

    ``flow`` [samples] rate per window of ``sample_interval`` [s] centred at ``flow_time`` [samples] s;
    ``window`` (start, end) [s] the span of interest, extended back to :data:`MIN_PERIODS` periods where the
    series has them, so neighbouring harmonics separate. Returns [] when the series is too short (fewer than 4
    periods or 8 samples) or the fundamental is 0 (:func:`harmonic_amplitudes`)."""
    flow = np.asarray(flow, float)
    t = np.asarray(flow_time, float)
    if not fundamental_hz > 0.0 or flow.size == 0:
        return []
    n = min(int(count), math.ceil(0.5 / (sample_interval * fundamental_hz)) - 1)
    if n < 1:
        return []
    end = float(window[1])
    span = max(end - float(window[0]), MIN_PERIODS / fundamental_hz)
    sel = (t >= end - span - 1e-9) & (t <= end + 1e-9)
    if sel.sum() * sample_interval * fundamental_hz < 4.0 or sel.sum() < 8:
        return []
    return harmonic_amplitudes(flow[sel], sample_interval, fundamental_hz, n).tolist()


# --------------------------------------------------------------------------------------------------------------
# rolling distance


@dataclass
class RollingDistance:
    """Where a particle stopped on the horizontal plate of the incline test."""

    distance: float
    """Distance [m] from the incline foot to the stop position, along the rolling direction."""
    lateral: float
    """Offset [m] of the stop position across the rolling direction, in the plane of the plate."""
    stop_time: float
    """Time [s] of the stop (first sample from which the speed stays below the threshold)."""
    stopped: bool
    """False if the particle still moved at the last sample; the other fields then hold the last sample."""


def rolling_distance(time, position, foot, direction, velocity=None, speed_threshold: float = 5e-3,
                     up=(0.0, 0.0, 1.0)) -> RollingDistance:
    """Rolling distance of one particle on the horizontal plate, from its trajectory.

    Args:
        time: sample times [s], shape [sample_count], strictly increasing.
        position: particle centre [m], shape [sample_count, 3].
        foot: a point on the line where the incline meets the horizontal plate [m], shape [3].
        direction: the rolling direction on the plate, away from the incline, shape [3]; normalised here.
        velocity: particle velocity [m/s], shape [sample_count, 3]; default: finite differences of position.
        speed_threshold: the particle has stopped once its speed stays below this [m/s] to the end.
        up: normal of the horizontal plate, shape [3]; the lateral offset is measured in the plate.

    The stop is sought among the samples past the foot (projection on ``direction`` ≥ 0), so the rest before
    release does not count. The distance is the projection of (stop position − foot) on ``direction``.
    """
    t = _finite_array("time", time, ndim=1)
    x = _finite_array("position", position, ndim=2, last=3)
    if t.size != x.shape[0] or t.size < 2:
        raise ParameterError("time", f"{t.size} samples", f"one time per position sample ({x.shape[0]}), at least 2")
    if np.any(np.diff(t) <= 0.0):
        i = int(np.flatnonzero(np.diff(t) <= 0.0)[0]) + 1
        raise ParameterError("time", f"time[{i}] = {t[i]:g} after time[{i - 1}] = {t[i - 1]:g}",
                             "strictly increasing times")
    if not speed_threshold > 0.0:
        raise ParameterError("speed_threshold", speed_threshold, "a speed > 0 m/s")
    p0 = _finite_array("foot", foot, ndim=1)
    if p0.shape != (3,):
        raise ParameterError("foot", foot, "a point [x, y, z] in m")
    d = _unit_vector("direction", direction)
    n = _unit_vector("up", up)
    d = d - (d @ n) * n
    if np.linalg.norm(d) < 1e-6:
        raise ParameterError("direction", direction, "a direction in the plate (not along up)")
    d /= np.linalg.norm(d)
    v = np.gradient(x, t, axis=0) if velocity is None else _finite_array("velocity", velocity, ndim=2, last=3)
    if v.shape != x.shape:
        raise ParameterError("velocity", f"array of shape {v.shape}", f"the shape of position {x.shape}")

    along = (x - p0) @ d
    past = np.flatnonzero(along >= 0.0)
    if past.size == 0:
        raise ParameterError("position", "a trajectory that never passes the foot",
                             "a trajectory reaching the horizontal plate (direction·(x − foot) ≥ 0)")
    speed = np.linalg.norm(v, axis=1)
    moving = np.flatnonzero(speed[past[0]:] >= speed_threshold)
    stopped = moving.size == 0 or moving[-1] + past[0] < t.size - 1
    i = t.size - 1 if not stopped else past[0] + (0 if moving.size == 0 else moving[-1] + 1)
    offset = x[i] - p0
    across = offset - (offset @ d) * d - (offset @ n) * n
    return RollingDistance(float(offset @ d), float(np.linalg.norm(across)), float(t[i]), bool(stopped))
