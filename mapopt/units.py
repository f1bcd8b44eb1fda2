"""Explicit conversions between logarithmic and linear units.

Every quantity in mapopt carries its unit in its name (``_db``, ``_dbm``,
``_w``, ``_hz``, ``_m``). Powers in dBm are referred to one milliwatt, gains
and losses in dB are ratios. These helpers accept scalars or arrays of any
shape and return arrays of the same shape. Inputs must be finite numbers (a string, a
NaN or an infinity raises ``ValueError`` naming the argument), linear values positive,
and a level whose linear value would overflow (beyond about 3080 dB) is refused rather
than returned as inf.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from mapopt.validation import Real, as_float_array, invalid, validate

#: Speed of light in vacuum, m/s.
SPEED_OF_LIGHT_MPS = 299_792_458.0

#: Bit/s in one Mbit/s and in one Gbit/s: rates are bit/s inside, these scale what is shown.
BPS_PER_MBPS = 1e6
BPS_PER_GBPS = 1e9
#: Milliseconds in one second (decision times are measured in s, reported in ms).
MS_PER_S = 1e3
#: Bits in one Mbit (energy efficiency is bit/J inside, shown in Mbit/J).
BITS_PER_MBIT = 1e6
#: Joules in one kilojoule (propulsion energy is J inside, per-episode totals shown in kJ).
J_PER_KJ = 1e3


#: Largest level, dB, whose linear value is finite (10^308.25 is the float maximum).
MAX_LEVEL_DB = 10.0 * math.log10(np.finfo(float).max)


def _level(name: str, value: ArrayLike, offset_db: float = 0.0) -> np.ndarray:
    """Finite levels in dB whose linear value (after ``offset_db``) does not overflow."""
    arr = as_float_array(name, value)
    high = np.flatnonzero(arr.ravel() - offset_db > MAX_LEVEL_DB)
    if high.size:
        bound = f"<= {MAX_LEVEL_DB + offset_db:.2f} (beyond, the linear value overflows)"
        raise invalid(name, float(arr.ravel()[high[0]]), bound)
    return arr


def _positive(name: str, value: ArrayLike) -> np.ndarray:
    """Finite, positive linear values (the dB of 0 is -inf, of a negative one NaN)."""
    arr = as_float_array(name, value)
    bad = np.flatnonzero(arr.ravel() <= 0)
    if bad.size:
        raise invalid(name, float(arr.ravel()[bad[0]]), "positive (its dB value is finite)")
    return arr


def db_to_linear(value_db: ArrayLike) -> np.ndarray:
    """Power ratio from dB: ``10 ** (value_db / 10)``.

    >>> round(float(db_to_linear(3.0103)), 4)
    2.0
    """
    return np.power(10.0, _level("value_db", value_db) / 10.0)


def linear_to_db(value: ArrayLike) -> np.ndarray:
    """dB from a positive power ratio: ``10 log10(value)``."""
    return 10.0 * np.log10(_positive("value", value))


def dbm_to_watt(power_dbm: ArrayLike) -> np.ndarray:
    """Watts from dBm."""
    return np.power(10.0, (_level("power_dbm", power_dbm, 30.0) - 30.0) / 10.0)


def watt_to_dbm(power_w: ArrayLike) -> np.ndarray:
    """dBm from watts."""
    return 10.0 * np.log10(_positive("power_w", power_w)) + 30.0


def thermal_noise_dbm(
    bandwidth_hz: float, noise_psd_dbm_per_hz: float = -174.0, noise_figure_db: float = 0.0
) -> float:
    """Noise power over a band: ``N0 + 10 log10(B) + NF`` in dBm.

    >>> round(thermal_noise_dbm(10e6), 2)
    -104.0
    """
    bandwidth_hz = validate("bandwidth_hz", bandwidth_hz, Real(0, None, closed="neither"))
    noise_psd_dbm_per_hz = validate("noise_psd_dbm_per_hz", noise_psd_dbm_per_hz, Real())
    noise_figure_db = validate("noise_figure_db", noise_figure_db, Real())
    return float(noise_psd_dbm_per_hz + 10.0 * np.log10(bandwidth_hz) + noise_figure_db)
