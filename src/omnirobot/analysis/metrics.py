"""Quality indicators of a tracking run (``docs/conventions.md`` §5).

Everything here works on sampled arrays (the output of a simulation) and is
pure NumPy.  The indicators are:

* :func:`step_info` -- a re-implementation, for sampled data, of
  python-control's ``control.step_info`` for one SISO signal (same keys, same
  values, same quirks; see its Notes).
* :func:`error_transient` -- step_info-style figures of a tracking error
  ``e(t)`` (overshoot past zero, 2 % settling, rise and peak time).
* :func:`tracking_indicators` -- the paper's POT, ``t_ss`` and ``e_ss``
  (Tables I-IV), defined relative to the reference amplitude.
* :func:`error_integrals` -- RMSE, IAE, ISE, ITAE and the maximum error.
* :func:`control_energy`, :func:`chattering_index` -- effort and chattering of
  the control input.
* :func:`reaching_time` -- first time a sliding variable reaches zero.
* :func:`compute_metrics` -- all of the above per axis, as a JSON-ready dict.
* :func:`physical_figures` -- what the run asks of a real machine: peak and RMS
  voltage, peak current, peak wheel and body speed, time saturated, electrical
  energy, and the checks against the limit and a plausible supply
  (``docs/metrics.md`` §7).

All integrals of :func:`compute_metrics` use the trapezoid rule on the sample grid;
those of :func:`physical_figures` integrate the held (piecewise-constant) input
exactly (docs/metrics.md §7).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "LATE_FRACTION",
    "chattering_index",
    "compute_metrics",
    "control_energy",
    "error_integrals",
    "error_transient",
    "PHYSICAL_FLAGS",
    "PHYSICAL_KEYS",
    "physical_figures",
    "reaching_time",
    "step_info",
    "tracking_indicators",
]

ZERO_AMPLITUDE_NOTE = "reference amplitude is zero: POT and t_ss undefined"

#: Smallest reference amplitude (m or rad) that POT and t_ss are scaled by: below it,
#: as at zero, they are undefined (docs/metrics.md §1).  A nanometre or a nanoradian
#: is far below any sensor's resolution, and the amplitude divides POT: an amplitude of
#: 1e-300 would make a micrometre of overshoot 1e296 %.
AMPLITUDE_FLOOR = 1e-9

#: Fraction of the reference's own amplitude (over its whole course, e.g. one period of
#: a curve) from which a run counts as covering the reference: then POT and t_ss are
#: scaled by the run's own amplitude (the paper's convention), else by the reference's
#: (docs/metrics.md §1, "Coverage").  Sampling a curve's extremes at a step ``omega dt``
#: loses at most ``(omega dt)^2 / 2`` of the range (5e-7 at 1 ms and 1 rad/s); a run
#: of 0.1 s of a circle of period 2 pi s covers 0.25 % of its x range, and POT scaled
#: by that read 4e4 %.
COVERAGE_FULL = 0.999

#: Start of the late window, as a fraction of the run: the late RMSE of the position
#: error (``rmse_xy_late`` in a run's ``metrics.json``, used by the report's claim 6) is
#: taken over ``t >= t0 + LATE_FRACTION * (t_end - t0)``, after the initial transient.
LATE_FRACTION = 0.2

# Relative slack used when selecting the samples of the last ``ss_fraction`` of
# the run: ``t_end - ss_fraction * (t_end - t0)`` is computed in floating point
# and a grid point that equals it mathematically may land one ulp below it.
_SS_WINDOW_RTOL = 1e-9


# ---------------------------------------------------------------------------
# input handling
# ---------------------------------------------------------------------------


def _as_time(t: ArrayLike, name: str = "t") -> NDArray[np.float64]:
    """Validate a time vector: 1-D, finite, >= 2 samples, strictly increasing."""
    arr = np.asarray(t, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {arr.shape}")
    if arr.size < 2:
        raise ValueError(f"{name} must have at least 2 samples, got {arr.size}")
    with np.errstate(invalid="ignore", over="ignore"):  # (non-finite t: refused below)
        step = np.diff(arr)
    # one pass decides both checks when they hold (every metric validates t again):
    # with finite ends and every difference > 0 (a NaN anywhere makes the minimum NaN,
    # not > 0; an infinite sample makes a difference -inf or NaN), every sample lies
    # between the ends, so all are finite
    if math.isfinite(arr[0]) and math.isfinite(arr[-1]) and step.min() > 0:
        return arr
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must contain only finite values")
    raise ValueError(f"{name} must be strictly increasing")


def _as_signal(x: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    """Validate a 1-D signal of ``n`` samples (matching the time vector)."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ValueError(f"{name} must have shape ({n},) to match t, got shape {arr.shape}")
    return arr


def _as_matrix(x: ArrayLike, n: int, name: str, ncols: int | None = None) -> NDArray[np.float64]:
    """Validate an ``(n, m)`` array; a 1-D input of length ``n`` is one channel."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 1 and ncols in (None, 1):
        arr = arr[:, np.newaxis]
    if arr.ndim != 2 or arr.shape[0] != n or (ncols is not None and arr.shape[1] != ncols):
        want = f"({n}, {ncols})" if ncols is not None else f"({n}, m)"
        raise ValueError(f"{name} must have shape {want} to match t, got shape {arr.shape}")
    if arr.shape[1] < 1:
        raise ValueError(f"{name} must have at least one channel, got shape {arr.shape}")
    return arr


#: squares and integrals of a finite run may exceed float64's range: they are then inf
#: (docs/metrics.md §6), as NumPy computes them, without NumPy's RuntimeWarning
_OVERFLOW_IS_INF = np.errstate(over="ignore")


def _trapezoid(f: NDArray[np.float64], t: NDArray[np.float64]) -> float | NDArray[np.float64]:
    """Trapezoid rule along axis 0 (``np.trapz`` was renamed across NumPy versions)."""
    dt = np.diff(t)
    mid = 0.5 * (f[1:] + f[:-1])
    # element-wise products and sums, not np.dot / @: a BLAS call here wakes OpenBLAS
    # threads that spin on the other cores, which slows batches run in parallel
    if mid.ndim == 1:
        return float(np.sum(dt * mid))
    return np.sum(dt[:, None] * mid, axis=0)


def _json_float(x: Any) -> float | None:
    """Plain Python float, or ``None`` for None/NaN/inf (strict JSON has neither)."""
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


# ---------------------------------------------------------------------------
# step_info
# ---------------------------------------------------------------------------


def step_info(
    y: ArrayLike,
    t: ArrayLike,
    yfinal: float | None = None,
    settling_threshold: float = 0.02,
    rise_time_limits: tuple[float, float] = (0.1, 0.9),
) -> dict[str, float]:
    """Step-response characteristics of a sampled SISO signal.

    Re-implementation of ``control.step_info(sysdata=y, T=t, yfinal=yfinal,
    SettlingTimeThreshold=settling_threshold, RiseTimeLimits=rise_time_limits)``
    (python-control 0.10) for one time series, with the same keys and values.

    Parameters
    ----------
    y : array_like, shape (N,)
        Sampled response.
    t : array_like, shape (N,)
        Sample times, strictly increasing.
    yfinal : float, optional
        Steady-state value ``y_inf``.  If ``None`` -- or any falsy value such
        as ``0``, exactly as in python-control -- the last sample ``y[-1]`` is
        used.
    settling_threshold : float, optional
        Relative band for the settling time (default 2 %).
    rise_time_limits : tuple of float, optional
        Lower and upper fraction of ``y_inf`` for the rise time.

    Returns
    -------
    dict
        ``RiseTime``
            ``t[i_hi] - t[i_lo]``, first samples with
            ``sign(y_inf) * (y - lim * y_inf) >= 0`` for the upper and lower limit.
        ``SettlingTime``
            Time of the sample after the last one with
            ``|y / y_inf - 1| >= settling_threshold`` (``t[0]`` if none; NaN
            if the last sample itself is outside the band).
        ``SettlingMin``, ``SettlingMax``
            Min / max of ``y`` from the upper rise-time sample on, each also
            compared with ``y_inf``.
        ``Overshoot``
            ``100 * (|max(sign(y_inf) y)| - |y_inf|) / |y_inf|`` if positive, else 0.
        ``Undershoot``
            ``-100 * y_us / y_inf`` with ``y_us`` the sample minimising
            ``sign(y_inf) * y``, if it is on the opposite side of zero, else 0.
        ``Peak``, ``PeakTime``
            ``max |y|`` and the time of its first occurrence.
        ``SteadyStateValue``
            ``y_inf``.

        All values are Python floats.  If ``y_inf`` is NaN or infinite, every
        entry is NaN except ``Peak`` and ``PeakTime``, which are ``inf``.

    Notes
    -----
    Behaviour of python-control that is reproduced on purpose:

    * The initial value is ignored: levels are fractions of ``y_inf`` measured
      from **zero**, not from ``y[0]``, and the settling band is relative to
      ``|y_inf|``, not to the step size ``|y_inf - y[0]|``.  For a response
      from ``y0 != 0`` (or with ``y_inf == y[0]``) the figures are therefore
      not those of MATLAB's ``stepinfo``; normalise the signal first (as
      :func:`error_transient` does) when that matters.
    * ``Overshoot`` and ``Undershoot`` are relative to ``y_inf``; ``Peak`` is
      the peak of ``|y|``, not of ``y - y[0]``.
    * ``yfinal=0`` is treated as "not given" (python-control tests
      ``if yfinal:``).  With ``y_inf == 0`` (final sample zero) ``RiseTime``
      is 0, ``Overshoot`` and ``Undershoot`` are 0, and ``SettlingTime`` is
      the time after the last non-zero sample.

    One deliberate difference: python-control raises ``IndexError`` when the
    signal never reaches a rise-time level (possible with an explicit
    ``yfinal``); here ``RiseTime`` -- and, if the upper level is never
    reached, ``SettlingMin`` and ``SettlingMax`` -- are NaN instead.
    """
    tt = _as_time(t)
    yy = _as_signal(y, tt.size, "y")
    if not settling_threshold > 0:
        raise ValueError(f"settling_threshold must be > 0, got {settling_threshold}")
    if len(rise_time_limits) != 2:
        raise ValueError(f"rise_time_limits must be a pair, got {rise_time_limits!r}")
    lo_lim, hi_lim = (float(v) for v in rise_time_limits)

    # python-control: ``InfValues = np.atleast_2d(yfinal) if yfinal else Yout[..., -1]``
    y_inf = float(yfinal) if yfinal else float(yy[-1])

    nan = float("nan")
    out: dict[str, float] = {
        "RiseTime": nan,
        "SettlingTime": nan,
        "SettlingMin": nan,
        "SettlingMax": nan,
        "Overshoot": nan,
        "Undershoot": nan,
        "Peak": float("inf"),
        "PeakTime": float("inf"),
        "SteadyStateValue": nan,
    }
    if not math.isfinite(y_inf):
        return out

    sgn = float(np.sign(y_inf))

    # rise time: first samples at/above the lower and upper levels
    lo_idx = np.flatnonzero(sgn * (yy - lo_lim * y_inf) >= 0)
    hi_idx = np.flatnonzero(sgn * (yy - hi_lim * y_inf) >= 0)
    if lo_idx.size and hi_idx.size:
        out["RiseTime"] = float(tt[hi_idx[0]] - tt[lo_idx[0]])

    # settling time: the sample after the last one outside the band
    with np.errstate(divide="ignore", invalid="ignore"):
        outside = np.flatnonzero(np.abs(yy / y_inf - 1.0) >= settling_threshold)
    settled = 0 if outside.size == 0 else int(outside[-1]) + 1
    if settled < tt.size:
        out["SettlingTime"] = float(tt[settled])

    if hi_idx.size:
        tail = yy[hi_idx[0] :]
        out["SettlingMin"] = float(min(tail.min(), y_inf))
        out["SettlingMax"] = float(max(tail.max(), y_inf))

    # overshoot, relative to |y_inf|
    dy_os = abs(float((sgn * yy).max())) - abs(y_inf)
    out["Overshoot"] = float(abs(100.0 * dy_os / y_inf)) if dy_os > 0 else 0.0

    # undershoot: the extreme sample on the opposite side of zero
    y_us = float(yy[int((sgn * yy).argmin())])
    out["Undershoot"] = float(-100.0 * y_us / y_inf) if sgn * y_us < 0 else 0.0

    peak_index = int(np.abs(yy).argmax())
    out["Peak"] = float(abs(yy[peak_index]))
    out["PeakTime"] = float(tt[peak_index])
    out["SteadyStateValue"] = y_inf
    return out


# ---------------------------------------------------------------------------
# tracking-error figures
# ---------------------------------------------------------------------------


def error_transient(
    t: ArrayLike, e: ArrayLike, settling_threshold: float = 0.02
) -> dict[str, float | None]:
    """Step_info-style transient figures of a tracking error.

    The error is normalised to ``z = 1 - e / e(0)``, a unit step from 0 to 1
    (``z -> 1`` as ``e -> 0``), and :func:`step_info` is applied with
    ``yfinal=1``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, strictly increasing.
    e : array_like, shape (N,)
        Tracking error ``y - y_ref``.
    settling_threshold : float, optional
        Band, as a fraction of ``|e(0)|``, for the settling time (default 2 %).

    Returns
    -------
    dict
        ``overshoot_pct``
            How far ``e`` goes past zero (to the side opposite ``e(0)``), in
            % of ``|e(0)|``; 0 if it never crosses.
        ``settling_time``
            First sample time after which ``|e| < settling_threshold * |e(0)|``
            for the rest of the run; ``None`` if not settled at the end.
        ``rise_time``
            Time for ``|e|`` to fall from 90 % to 10 % of ``|e(0)|`` (first
            crossings); ``None`` if it never falls to 10 %.
        ``peak_time``
            Time of the first maximum of ``|z| = |1 - e / e(0)|``: the deepest
            excursion past zero if ``e`` crosses zero, the first sample of the
            smallest ``|e|`` (often near the end) if it decays without
            crossing, or the worst growth if ``e`` first grows beyond
            ``2 |e(0)|`` (step_info's ``PeakTime`` of ``z``).

        All four are ``None`` when ``e(0) == 0``: the normalisation divides by
        ``e(0)``, and an error that starts at zero has no transient to
        measure (a step of size zero).
    """
    tt = _as_time(t)
    ee = _as_signal(e, tt.size, "e")
    keys = ("overshoot_pct", "settling_time", "rise_time", "peak_time")
    e0 = float(ee[0])
    if e0 == 0.0 or not math.isfinite(e0):
        return dict.fromkeys(keys)
    z = 1.0 - ee / e0
    info = step_info(z, tt, yfinal=1.0, settling_threshold=settling_threshold)
    return {
        "overshoot_pct": _json_float(info["Overshoot"]),
        "settling_time": _json_float(info["SettlingTime"]),
        "rise_time": _json_float(info["RiseTime"]),
        "peak_time": _json_float(info["PeakTime"]),
    }


def tracking_indicators(
    t: ArrayLike,
    y: ArrayLike,
    y_ref: ArrayLike,
    band: float = 0.02,
    ss_fraction: float = 0.1,
    full_amplitude: float | None = None,
) -> dict[str, float | str | None]:
    """The paper's quality indicators POT, ``t_ss`` and ``e_ss`` for one axis.

    Definitions follow conventions §5 (``docs/conventions.md``), with ``e = y - y_ref``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, strictly increasing.
    y : array_like, shape (N,)
        Actual trajectory of the axis (true state).
    y_ref : array_like, shape (N,)
        Reference trajectory of the axis.
    band : float, optional
        Settling band as a fraction of the reference amplitude (default 2 %).
    ss_fraction : float, optional
        Fraction of the run, at its end, over which ``e_ss`` is averaged
        (default 10 %), in ``[0, 1]``.
    full_amplitude : float, optional
        The reference's own amplitude on this axis over its whole course
        (:meth:`omnirobot.plant.references.Reference.amplitudes`); ``None`` or NaN:
        not known, the run's amplitude is used.

    Returns
    -------
    dict
        ``amplitude``
            ``A = (max y_ref - min y_ref) / 2`` over the run, or ``full_amplitude``
            where the run covers less than :data:`COVERAGE_FULL` of it.
        ``POT``
            ``100 * max(0, max y - max y_ref, min y_ref - min y) / A`` (%):
            how far ``y`` goes beyond the reference's extent.
        ``t_ss``
            First sample time after which ``|e| <= band * A`` for the rest of
            the run; ``t[0]`` if that holds at every sample; ``None`` ("not
            settled") if the last sample is outside the band.
        ``e_ss``
            Mean ``|e|`` over the samples with
            ``t >= t_end - ss_fraction * (t_end - t[0])`` (with a relative
            slack of 1e-9 of the duration against rounding of that bound).
        ``note``
            ``None``, or why ``POT`` and ``t_ss`` are ``None`` (``e_ss`` is still
            given): ``"reference amplitude is zero: POT and t_ss undefined"`` when
            ``A == 0`` (e.g. a constant heading); the same words with the amplitude
            when ``0 < A <`` :data:`AMPLITUDE_FLOOR`.
    """
    tt = _as_time(t)
    yy = _as_signal(y, tt.size, "y")
    rr = _as_signal(y_ref, tt.size, "y_ref")
    if not band > 0:
        raise ValueError(f"band must be > 0, got {band}")
    if not 0 <= ss_fraction <= 1:
        raise ValueError(f"ss_fraction must be in [0, 1], got {ss_fraction}")

    err = np.abs(yy - rr)
    duration = float(tt[-1] - tt[0])
    t_start_ss = float(tt[-1]) - ss_fraction * duration - _SS_WINDOW_RTOL * duration
    e_ss = float(np.mean(err[tt >= t_start_ss]))

    amplitude = 0.5 * float(rr.max() - rr.min())
    full = math.nan if full_amplitude is None else float(full_amplitude)
    if math.isfinite(full) and amplitude < COVERAGE_FULL * full:
        amplitude = full  # the run covers part of the reference: scale by all of it
    result: dict[str, float | str | None] = {
        "amplitude": amplitude,
        "POT": None,
        "t_ss": None,
        "e_ss": e_ss,
        "note": None,
    }
    if amplitude == 0.0:
        result["note"] = ZERO_AMPLITUDE_NOTE
        return result
    if amplitude < AMPLITUDE_FLOOR:
        result["note"] = (
            f"reference amplitude {amplitude:.3g} is below {AMPLITUDE_FLOOR:g}: "
            "POT and t_ss undefined"
        )
        return result

    beyond = max(0.0, float(yy.max() - rr.max()), float(rr.min() - yy.min()))
    result["POT"] = 100.0 * beyond / amplitude

    outside = np.flatnonzero(~(err <= band * amplitude))  # NaN counts as outside
    if outside.size == 0:
        result["t_ss"] = float(tt[0])
    elif outside[-1] + 1 < tt.size:
        result["t_ss"] = float(tt[outside[-1] + 1])
    return result


@_OVERFLOW_IS_INF
def error_integrals(t: ArrayLike, e: ArrayLike) -> dict[str, float]:
    """Integral error criteria over the run (trapezoid rule on the sample grid).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, strictly increasing.
    e : array_like, shape (N,)
        Tracking error.

    Returns
    -------
    dict
        ``rmse``
            ``sqrt(ISE / (t_end - t[0]))``, the time-weighted RMS error (equal
            to the sample RMS on a uniform grid up to the end-point weights).
        ``iae``
            ``int |e| dt``.
        ``ise``
            ``int e^2 dt``.
        ``itae``
            ``int (t - t[0]) |e| dt``: time measured from the start of the run.
        ``max_abs_error``
            ``max |e|``.
    """
    tt = _as_time(t)
    ee = _as_signal(e, tt.size, "e")
    abs_e = np.abs(ee)
    ise = float(_trapezoid(ee * ee, tt))
    return {
        "rmse": math.sqrt(ise / float(tt[-1] - tt[0])) if ise >= 0 else float("nan"),
        "iae": float(_trapezoid(abs_e, tt)),
        "ise": ise,
        "itae": float(_trapezoid((tt - tt[0]) * abs_e, tt)),
        "max_abs_error": float(abs_e.max()),
    }


# ---------------------------------------------------------------------------
# control input and sliding variable
# ---------------------------------------------------------------------------


@_OVERFLOW_IS_INF
def control_energy(t: ArrayLike, u: ArrayLike) -> float:
    """Control energy ``int sum_i u_i(t)^2 dt`` (trapezoid rule).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, strictly increasing.
    u : array_like, shape (N, m) or (N,)
        Control input; a 1-D array is one channel.

    Returns
    -------
    float
        The energy, in (units of u)^2 * s.
    """
    tt = _as_time(t)
    uu = _as_matrix(u, tt.size, "u")
    return float(_trapezoid(np.sum(uu * uu, axis=1), tt))


def chattering_index(t: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
    """Chattering index per channel: total variation of ``u`` per second.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, strictly increasing.
    u : array_like, shape (N, m) or (N,)
        Control input; a 1-D array is one channel.

    Returns
    -------
    ndarray, shape (m,)
        ``sum_k |u[k+1] - u[k]| / (t_end - t[0])`` for each channel (units of
        u per second).  A smooth input scores its mean slope; a switching
        input scores roughly twice its amplitude times its switching rate.
    """
    tt = _as_time(t)
    uu = _as_matrix(u, tt.size, "u")
    total_variation = np.sum(np.abs(np.diff(uu, axis=0)), axis=0)
    return total_variation / float(tt[-1] - tt[0])


def reaching_time(t: ArrayLike, s: ArrayLike) -> float | None:
    """First sample time at which a sliding variable reaches zero.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, strictly increasing.
    s : array_like, shape (N,)
        One component of the sliding variable.

    Returns
    -------
    float or None
        ``t[0]`` if ``s[0] == 0``; otherwise the first ``t[k]`` with
        ``s[k] == 0`` or ``sign(s[k]) != sign(s[0])`` (the sample at or just
        after the first crossing); ``None`` if ``s`` never reaches zero (or
        ``s[0]`` is not finite).  NaN samples are never counted as a crossing.
    """
    tt = _as_time(t)
    ss = _as_signal(s, tt.size, "s")
    s0 = float(ss[0])
    if s0 == 0.0:
        return float(tt[0])
    if not math.isfinite(s0):
        return None
    # for s0 != 0, sign(s) != sign(s0) means sign(s) is 0 or -sign(s0); this
    # form also keeps NaN samples (sign NaN) from counting as a crossing
    reached = np.flatnonzero((ss == 0) | (np.sign(ss) == -np.sign(s0)))
    return float(tt[reached[0]]) if reached.size else None


# ---------------------------------------------------------------------------
# everything, per axis
# ---------------------------------------------------------------------------


#: the metrics of :func:`compute_metrics`, by the function that computes them together:
#: per axis, then of the control input (``"control"``)
METRIC_GROUPS: dict[str, tuple[str, ...]] = {
    "tracking": ("amplitude", "POT", "t_ss", "e_ss", "note"),
    "integrals": ("rmse", "iae", "ise", "itae", "max_abs_error"),
    "transient": (
        "transient_overshoot_pct",
        "transient_settling_time",
        "transient_rise_time",
        "transient_peak_time",
    ),
    "reaching": ("reaching_time",),
}
CONTROL_METRIC_NAMES = ("energy", "chattering_index", "max_abs", "rms")


def check_metric_names(only: Collection[str] | None) -> set[str]:
    """The metrics ``only`` asks for (all when ``None``), as a set.

    Raises
    ------
    ValueError
        When a name is not one of :data:`METRIC_GROUPS` or :data:`CONTROL_METRIC_NAMES`.
    """
    known = {*CONTROL_METRIC_NAMES, *(m for g in METRIC_GROUPS.values() for m in g)}
    if only is None:
        return known
    if isinstance(only, str):
        raise ValueError(f"only: must be a collection of metric names, got {only!r}")
    wanted = set(only)
    if not wanted <= known:
        raise ValueError(
            f"only: unknown metric(s) {sorted(wanted - known)}; known: {sorted(known)}"
        )
    return wanted


@_OVERFLOW_IS_INF
def compute_metrics(
    t: ArrayLike,
    q: ArrayLike,
    q_ref: ArrayLike,
    u: ArrayLike | None = None,
    s: ArrayLike | None = None,
    axes: Sequence[str] = ("x", "y", "phi"),
    band: float = 0.02,
    ss_fraction: float = 0.1,
    reference_amplitude: ArrayLike | None = None,
    only: Collection[str] | None = None,
) -> dict[str, Any]:
    """All quality indicators of a run, per axis, as a JSON-ready dict.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, strictly increasing, N >= 2.
    q : array_like, shape (N, len(axes))
        Actual pose (true state), one column per axis.
    q_ref : array_like, shape (N, len(axes))
        Reference pose.
    u : array_like, shape (N, m), optional
        Control input (e.g. wheel torques or voltages).
    s : array_like, shape (N, len(axes)), optional
        Sliding variable, column ``j`` for axis ``j``.
    axes : sequence of str, optional
        Axis names, used as keys (default ``("x", "y", "phi")``).
    band : float, optional
        Settling band for ``t_ss`` as a fraction of the reference amplitude;
        also the band of the ``transient_settling_time`` (fraction of
        ``|e(0)|``).
    ss_fraction : float, optional
        Final fraction of the run averaged for ``e_ss``.
    reference_amplitude : array_like, shape (len(axes),), optional
        The reference's own amplitude per axis over its whole course (NaN: not
        known), for the coverage rule of :func:`tracking_indicators`.
    only : collection of str, optional
        Compute only these metrics (names as below, e.g. ``{"POT", "rmse"}``, as a
        study that keeps a few does); default all.  A metric comes with the others of
        its group (:data:`METRIC_GROUPS`: e.g. ``rmse`` with the other error
        integrals, ``t_ss`` with its ``note``), each computed as without ``only``;
        the metrics of the groups not asked for are left out of the dict.

    Returns
    -------
    dict
        ``{axis: {...}, ..., "control": {...}}`` containing only plain Python
        floats, strings, lists and ``None`` (``json.dumps(..., allow_nan=False)``
        works; non-finite numbers become ``None``).  Per axis: ``amplitude``,
        ``POT``, ``t_ss``, ``e_ss``, ``note`` (see :func:`tracking_indicators`),
        ``rmse``, ``iae``, ``ise``, ``itae``, ``max_abs_error`` (see
        :func:`error_integrals`), ``transient_overshoot_pct``,
        ``transient_settling_time``, ``transient_rise_time``,
        ``transient_peak_time`` (see :func:`error_transient`), and, if ``s`` is
        given, ``reaching_time`` (see :func:`reaching_time`).  ``"control"`` is
        present only if ``u`` is given: ``energy``, and per-channel lists
        ``chattering_index``, ``max_abs`` and ``rms`` (time-weighted,
        ``sqrt(int u_i^2 dt / duration)``).
    """
    axes = tuple(axes)
    if len(axes) == 0:
        raise ValueError("axes must name at least one axis")
    if not all(isinstance(a, str) for a in axes):
        raise ValueError(f"axes must be strings, got {axes!r}")
    if len(set(axes)) != len(axes) or "control" in axes:
        raise ValueError(f"axes must be distinct and not 'control', got {axes!r}")
    tt = _as_time(t)
    n, k = tt.size, len(axes)
    qq = _as_matrix(q, n, "q", ncols=k)
    rr = _as_matrix(q_ref, n, "q_ref", ncols=k)
    sv = None if s is None else _as_matrix(s, n, "s", ncols=k)
    full = np.full(k, np.nan)
    if reference_amplitude is not None:
        full = np.asarray(reference_amplitude, dtype=float).reshape(-1)
        if full.shape != (k,):
            raise ValueError(f"reference_amplitude must have {k} entries, got {full.size}")
    uu = None if u is None else _as_matrix(u, n, "u")
    wanted = check_metric_names(only)
    groups = {g for g, names in METRIC_GROUPS.items() if wanted & set(names)}

    out: dict[str, Any] = {}
    for j, name in enumerate(axes):
        e = qq[:, j] - rr[:, j]
        row: dict[str, Any] = {}
        if "tracking" in groups:
            for key, val in tracking_indicators(
                tt, qq[:, j], rr[:, j], band=band, ss_fraction=ss_fraction,
                full_amplitude=full[j],
            ).items():  # fmt: skip
                row[key] = val if isinstance(val, str) else _json_float(val)
        if "integrals" in groups:
            for key, val in error_integrals(tt, e).items():
                row[key] = _json_float(val)
        if "transient" in groups:
            for key, val in error_transient(tt, e, settling_threshold=band).items():
                row[f"transient_{key}"] = _json_float(val)
        if sv is not None and "reaching" in groups:
            row["reaching_time"] = _json_float(reaching_time(tt, sv[:, j]))
        out[name] = row

    control = wanted & set(CONTROL_METRIC_NAMES)
    if uu is not None and control:
        part: dict[str, Any] = {}
        if "energy" in control:
            part["energy"] = _json_float(control_energy(tt, uu))
        if "chattering_index" in control:
            part["chattering_index"] = [_json_float(v) for v in chattering_index(tt, uu)]
        if "max_abs" in control:
            part["max_abs"] = [_json_float(v) for v in np.max(np.abs(uu), axis=0)]
        if "rms" in control:
            duration = float(tt[-1] - tt[0])
            sq = _trapezoid(uu * uu, tt)
            part["rms"] = [_json_float(math.sqrt(v / duration)) for v in np.atleast_1d(sq)]
        out["control"] = part
    return out


# ---------------------------------------------------------------------------
# physical figures (docs/metrics.md §7)
# ---------------------------------------------------------------------------

#: the numeric physical figures of a run (docs/metrics.md §7), in the order of tables
PHYSICAL_KEYS = (
    "u_peak",
    "u_cmd_peak",
    "u_rms",
    "current_peak",
    "wheel_speed_peak",
    "speed_peak",
    "saturated_time",
    "energy",
    "energy_regenerated",
    "over_supply_time",
)
#: the checks of docs/metrics.md §7.3 (True, False, or None when not applicable)
PHYSICAL_FLAGS = ("over_limit", "over_supply")


def _optional_matrix(x: ArrayLike | None, n: int, name: str) -> NDArray[np.float64] | None:
    return None if x is None else _as_matrix(x, n, name)


def _row_max_abs(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``max_i |x[:, i]|`` per row, column by column (a reduction along the short
    axis of an (N, m) array is several times slower in NumPy)."""
    out = np.abs(x[:, 0])
    for j in range(1, x.shape[1]):
        np.maximum(out, np.abs(x[:, j]), out=out)
    return out


def _row_mean_square(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``mean_i x[:, i]^2`` per row, column by column (see :func:`_row_max_abs`)."""
    out = x[:, 0] * x[:, 0]
    for j in range(1, x.shape[1]):
        out += x[:, j] * x[:, j]
    return out / x.shape[1]


def _limit(value: float | None, name: str) -> float | None:
    """``None`` or a finite positive number (``0`` counts as "none": no check)."""
    if value is None:
        return None
    v = float(value)
    if math.isnan(v) or v < 0:
        raise ValueError(f"{name} must be > 0, 0 or None, got {value!r}")
    return None if v == 0 else v


@_OVERFLOW_IS_INF
def physical_figures(
    t: ArrayLike,
    u: ArrayLike,
    u_cmd: ArrayLike | None = None,
    *,
    velocity: ArrayLike | None = None,
    wheel_speed: ArrayLike | None = None,
    current: ArrayLike | None = None,
    energy: ArrayLike | None = None,
    u_max: float | None = None,
    supply_check: float | None = None,
) -> dict[str, Any]:
    """What a run asks of a real robot: voltages, current, speeds, energy, saturation.

    Definitions: docs/metrics.md §7.  Row ``k`` of ``u`` and ``u_cmd`` is the input
    held over ``[t[k], t[k+1])`` (zero-order hold, docs/conventions.md §3); the last
    row is never applied, so the input figures use the rows ``0..N-1`` and integrate
    the held input exactly (rectangle sums).  The state figures (speeds, current)
    use every row ``0..N``.

    Parameters
    ----------
    t : array_like, shape (N+1,)
        Sample times, strictly increasing.
    u : array_like, shape (N+1, m)
        Applied (saturated) inputs, V.
    u_cmd : array_like, shape (N+1, m), optional
        Commanded inputs before the limit (default: ``u``).
    velocity : array_like, shape (N+1, 2), optional
        ``(xdot, ydot)`` of the true state, m/s (``None``: a plant without a planar
        position; ``speed_peak`` is then ``None``).
    wheel_speed : array_like, shape (N+1, m_w), optional
        Wheel angular speeds, rad/s (``None``: a plant without wheels).
    current : array_like, shape (N+1, m), optional
        Armature currents, A (``None``: no motor model; ``current_peak``, ``energy``
        and ``energy_regenerated`` are then ``None``).
    energy : array_like, shape (N+1,), optional
        The electrical energy drawn since ``t_0`` at every row, J, integrated by the
        loop (a motor model's energy state): when given, ``energy`` and
        ``energy_regenerated`` come from its increments per period instead of the
        trapezoid of ``current``.
    u_max : float, optional
        The plant's input limit, V (``None``: an ideal actuator).
    supply_check : float, optional
        A plausible supply voltage to check the applied voltage against, V
        (``None`` or 0: no check).

    Returns
    -------
    dict
        Plain floats, bools and ``None`` (non-finite numbers become ``None``):

        ``u_peak``, ``u_cmd_peak``
            ``max_{k<N, i} |u_{k,i}|`` of the applied and of the commanded input.
        ``u_rms``
            ``sqrt(sum_{k<N} (t_{k+1} - t_k) mean_i u_{k,i}^2 / (t_N - t_0))``.
        ``current_peak``
            ``max_{k<=N, i} |i_{k,i}|``.
        ``wheel_speed_peak``
            ``max_{k<=N, i} |omega_{k,i}|``.
        ``speed_peak``
            ``max_{k<=N} sqrt(xdot_k^2 + ydot_k^2)``.
        ``saturated_time``
            ``sum_{k<N} (t_{k+1} - t_k) [max_i |u_cmd_{k,i}| > u_max]`` (``None``
            without a limit).
        ``energy``, ``energy_regenerated``
            ``sum_{k<N} E_k`` and ``sum_{k<N} max(0, -E_k)``, ``E_k`` the energy drawn
            in period ``k``: ``E(t_{k+1}) - E(t_k)`` of ``energy`` if given, else
            ``(t_{k+1} - t_k) sum_i u_{k,i} (i_{k,i} + i_{k+1,i}) / 2``.
        ``over_supply_time``
            ``sum_{k<N} (t_{k+1} - t_k) [max_i |u_{k,i}| > supply_check]`` (``None``
            without a check).
        ``u_max``, ``supply_check``
            The limit and the supply checked against (``None``: none).
        ``over_limit``
            ``u_cmd_peak > u_max``: the controller asked for more than the actuator
            has (``None`` without a limit).
        ``over_supply``
            ``u_peak > supply_check``: the run applied a voltage beyond the supply
            checked against (``None`` without a check).
    """
    tt = _as_time(t)
    n = tt.size
    uu = _as_matrix(u, n, "u")
    uc = uu if u_cmd is None else _as_matrix(u_cmd, n, "u_cmd", ncols=uu.shape[1])
    vel = _optional_matrix(velocity, n, "velocity")
    if vel is not None and vel.shape[1] != 2:
        raise ValueError(f"velocity must have shape ({n}, 2) to match t, got shape {vel.shape}")
    ws = _optional_matrix(wheel_speed, n, "wheel_speed")
    cur = None if current is None else _as_matrix(current, n, "current", ncols=uu.shape[1])
    limit = _limit(u_max, "u_max")
    supply = _limit(supply_check, "supply_check")

    dt = np.diff(tt)  # period k: [t_k, t_{k+1}), input row k held
    duration = float(tt[-1] - tt[0])
    held, held_cmd = uu[:-1], uc[:-1]
    peak_held = _row_max_abs(held)  # per period, over the inputs
    peak_cmd = peak_held if uc is uu else _row_max_abs(held_cmd)
    u_peak = float(peak_held.max())
    u_cmd_peak = float(peak_cmd.max())
    mean_sq = _row_mean_square(held)
    u_rms = math.sqrt(float(np.sum(dt * mean_sq)) / duration)

    out: dict[str, Any] = {
        "u_peak": _json_float(u_peak),
        "u_cmd_peak": _json_float(u_cmd_peak),
        "u_rms": _json_float(u_rms),
        "current_peak": None,
        "wheel_speed_peak": None,
        "speed_peak": None,
        "saturated_time": None,
        "energy": None,
        "energy_regenerated": None,
        "over_supply_time": None,
        "u_max": limit,
        "supply_check": supply,
        "over_limit": None,
        "over_supply": None,
    }
    if cur is not None:
        out["current_peak"] = _json_float(np.abs(cur).max())
    per_period = None  # E_k, J
    if energy is not None:
        per_period = np.diff(_as_signal(energy, n, "energy"))
    elif cur is not None:
        per_period = dt * np.sum(held * (0.5 * (cur[:-1] + cur[1:])), axis=1)
    if per_period is not None:
        out["energy"] = _json_float(np.sum(per_period))
        out["energy_regenerated"] = _json_float(np.sum(np.maximum(0.0, -per_period)))
    if ws is not None:
        out["wheel_speed_peak"] = _json_float(np.abs(ws).max())
    if vel is not None:
        out["speed_peak"] = _json_float(np.sqrt(np.max(vel[:, 0] ** 2 + vel[:, 1] ** 2)))
    if limit is not None:
        out["saturated_time"] = _json_float(np.sum(dt[peak_cmd > limit]))
        out["over_limit"] = bool(u_cmd_peak > limit)
    if supply is not None:
        out["over_supply_time"] = _json_float(np.sum(dt[peak_held > supply]))
        out["over_supply"] = bool(u_peak > supply)
    return out
