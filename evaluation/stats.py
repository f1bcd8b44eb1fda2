"""Means over runs with their 95 % t intervals, paired differences (runs pair by seed), and
intervals of a mean that stay within the range of the per-run values (:func:`bounded_interval`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mapopt.validation import Integer, as_float_array, invalid, validate

__all__ = ["FAILS", "HOLDS", "Interval", "UNSEPARATED", "at_least", "ci95_halfwidth"]
__all__ += ["interval", "paired", "paired_ratio", "bounded_interval"]

HOLDS, FAILS, UNSEPARATED = "holds", "does not hold", "not separable at 95 %"  # verdicts
MIN_BOOTSTRAP_RUNS = 5  # fewer runs: bounded_interval gives their min and max
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP, MIN_MAX = "percentile bootstrap", "min-max"  # Bounds.method


def at_least(low: float, high: float, target: float) -> str:
    """The verdict on "estimate >= target" from its 95 % interval [low, high] (NaN: unseparated).

    >>> at_least(1.02, 1.04, 1.0), at_least(0.95, 0.99, 1.0), at_least(0.61, 1.46, 1.0)
    ('holds', 'does not hold', 'not separable at 95 %')
    """
    for name, value in (("low", low), ("high", high), ("target", target)):
        if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
            raise TypeError(f"{name}={value!r} is invalid: must be a real number")
    if not math.isfinite(target):
        raise invalid("target", target, "a finite number")
    return HOLDS if low >= target else FAILS if high < target else UNSEPARATED


def _samples(name: str, value: Any, max_ndim: int) -> np.ndarray:
    try:
        x = as_float_array(name, value)
    except ValueError as err:  # "x contains NaN": said as "x is invalid" (a one-letter name)
        raise ValueError(f"{name} is invalid: must be finite numeric samples ({err})") from None
    if not 1 <= x.ndim <= max_ndim or x.shape[0] == 0:
        shape = "(N,)" if max_ndim == 1 else "(N,) or (N, T)"
        raise invalid(name, f"an array of shape {x.shape}", f"an array of shape {shape}, N >= 1")
    return x


def ci95_halfwidth(samples: np.ndarray, axis: int = 0) -> np.ndarray | float:
    """Half-width of the 95 % t interval of the mean along ``axis`` of (N,) or (N, T) samples."""
    from scipy import stats

    x = _samples("samples", samples, 2)
    n = x.shape[axis := validate("axis", axis, Integer(-x.ndim, x.ndim - 1))]
    if n < 2:  # no interval: NaN (callers store it as None)
        return float("nan") if x.ndim == 1 else np.full(np.delete(x.shape, axis), np.nan)
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is redone below
        std = x.std(axis=axis, ddof=1)
    if not np.all(np.isfinite(std)):  # squares beyond the float range: the same std, scaled
        scale = np.max(np.abs(x), axis=axis, keepdims=True)
        std = (x / scale).std(axis=axis, ddof=1) * np.squeeze(scale, axis=axis)
    with np.errstate(over="ignore"):  # refused below
        half = stats.t.ppf(0.975, n - 1) * std / math.sqrt(n)
    if not np.all(np.isfinite(half)):
        raise invalid("samples", "an array", "values whose 95 % interval is finite (too spread)")
    return float(half) if np.ndim(half) == 0 else half


@dataclass(frozen=True)
class Interval:
    """A mean over runs and the half-width of its 95 % t interval (NaN with fewer than 2)."""

    mean: float
    ci95: float
    n: int

    lo, hi = (property(lambda self, k=k: self.mean + k * self.ci95) for k in (-1.0, 1.0))
    sign = property(lambda self: 1 if self.lo > 0 else -1 if self.hi < 0 else 0)  # 0: holds 0


def interval(x: Any) -> Interval:
    """The mean of ``x`` (finite, (N,), N >= 1) over runs with its 95 % t interval."""
    x = _samples("x", x, 1)
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is redone below
        mean = float(x.mean())
    if not math.isfinite(mean):  # a sum beyond the float range: the same mean, scaled
        mean = float((x / (scale := float(np.max(np.abs(x))))).mean()) * scale
    return Interval(mean, float(ci95_halfwidth(x)), int(x.size))


def paired(a: Any, b: Any) -> Interval:
    """The mean per-run difference a - b with its 95 % interval (runs paired by seed)."""
    a, b = _samples("a", a, 1), _samples("b", b, 1)
    if a.shape != b.shape:
        msg = f"a={a.shape} and b={b.shape} (shapes) are invalid: must be equal"
        raise ValueError(msg + " (paired runs need equal shapes)")
    with np.errstate(over="ignore", invalid="ignore"):  # refused below
        diff = a - b
    if not np.all(np.isfinite(diff)):
        raise invalid("a", "an array", "values whose differences from b are finite")
    return interval(diff)


def paired_ratio(a: Any, b: Any) -> tuple[float, float, float]:
    """``mean(a) / mean(b)`` of paired runs, its 95 % CI from the paired differences.
    >>> [round(v, 3) for v in paired_ratio([11.0, 12.0, 13.0], [10.0, 11.0, 12.0])]
    [1.091, 1.091, 1.091]
    """
    diff, ref = paired(a, b), float(np.mean(b))
    if ref == 0.0:
        raise invalid("b", b, "runs whose mean is not 0 (the reference of a ratio)")
    return float(np.mean(a)) / ref, 1.0 + diff.lo / ref, 1.0 + diff.hi / ref


@dataclass(frozen=True)
class Bounds:
    """An interval [lo, hi] of a mean over runs (floats, or (T,) arrays per slot) and the
    ``method`` that gave it (:data:`BOOTSTRAP` or :data:`MIN_MAX`)."""

    lo: Any
    hi: Any
    method: str
    n: int


def bounded_interval(samples: Any, rng: np.random.Generator) -> Bounds:
    """A 95 % interval of the mean over runs (axis 0 of finite (N,) or (N, T) samples) that
    stays within the range of the runs, hence within any physical range they respect (a rate
    in [0, demand], a fraction in [0, 1]), where a t interval of few runs passes beyond it.

    N >= :data:`MIN_BOOTSTRAP_RUNS`: the percentile bootstrap (:data:`BOOTSTRAP_RESAMPLES`
    resamples of the runs, drawn from ``rng``; the same resampled runs for every slot); fewer:
    the min and max of the runs (too few to resample).

    >>> b = bounded_interval([10.0, 30.0, 20.0], np.random.default_rng(0))
    >>> (b.lo, b.hi, b.method)
    (10.0, 30.0, 'min-max')
    >>> b = bounded_interval([0.9, 1.0, 1.0, 1.0, 0.95, 1.0], np.random.default_rng(0))
    >>> 0.9 <= b.lo < b.hi <= 1.0, b.method
    (True, 'percentile bootstrap')
    """
    x = _samples("samples", samples, 2)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng={rng!r} is invalid: must be a numpy.random.Generator")
    low, high, n = x.min(axis=0), x.max(axis=0), x.shape[0]
    scalar = x.ndim == 1
    if n < MIN_BOOTSTRAP_RUNS:
        return Bounds(*(float(v) if scalar else v for v in (low, high)), MIN_MAX, n)
    counts = rng.multinomial(n, np.full(n, 1.0 / n), size=BOOTSTRAP_RESAMPLES)  # (B, N)
    scale = np.max(np.abs(x), axis=0)
    scale = np.where(scale > 0, scale, 1.0)  # means of x / scale: no overflow at huge values
    means = counts @ (x / scale) / n * scale  # (B,) or (B, T)
    lo, hi = np.percentile(means, [2.5, 97.5], axis=0)
    # a mean lies within its runs' range: what rounding put beyond it by an ulp goes back
    lo, hi = np.clip(lo, low, high), np.clip(hi, low, high)
    return Bounds(*(float(v) if scalar else v for v in (lo, hi)), BOOTSTRAP, n)
