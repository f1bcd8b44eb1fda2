"""Path-loss, LoS-probability, shadowing and antenna laws (Section II, Table I).

The one implementation of each law: :class:`mapopt.network.NetworkModel` and the
smooth surrogate of ``baselines`` both call these functions. Each is element-wise
over arrays of any shape (a leading batch axis included) and written over an array
namespace ``xp``: numpy by default, or any module offering the few functions a law
uses (``asarray``, ``exp``, ``log10``, ``sqrt``, ``arctan2``, ``degrees``,
``where``, ``minimum``, ``maximum``), such as the CasADi one in ``baselines``
that builds symbolic expressions. Distances in metres, frequencies in hertz,
angles in degrees, losses and gains in dB. The formulas and their sources are
listed in ``docs/model.md``.
"""

from __future__ import annotations

import math
from types import ModuleType
from typing import Any

import numpy as np
from scipy.optimize import brentq

from mapopt.config import ENVIRONMENT_PRESETS
from mapopt.units import SPEED_OF_LIGHT_MPS

#: TR 38.901 Table 7.4.2-1, UMi street canyon: LoS for sure up to this 2D distance (d1).
UMI_LOS_BREAKPOINT_M = 18.0
#: TR 38.901 Table 7.4.2-1, UMi street canyon: decay length of the LoS probability (d2).
UMI_LOS_DECAY_M = 36.0
#: Floor under the 2D distance of the UMi law, only so that ``d1 / d`` is finite at d = 0.
_UMI_MIN_DISTANCE_M = 1e-9
#: Slack of the aperture test: a UE exactly on the cone's edge is inside despite rounding.
APERTURE_EDGE_TOLERANCE_DEG = 1e-9

# ``xp`` is numpy or a module with the same names (duck-typed: CasADi has no array API).
Namespace = ModuleType
Array = Any


def free_space_path_loss_db(distance_m: Array, carrier_hz: float, *, xp: Namespace = np) -> Array:
    """Free-space loss ``20 log10(4 pi f d / c)`` (the first term of Eq. (3)).

    >>> round(float(free_space_path_loss_db(100.0, 28e9)), 2)
    101.39
    """
    d = xp.asarray(distance_m, dtype=float)
    return 20.0 * xp.log10(d) + 20.0 * math.log10(4.0 * math.pi * carrier_hz / SPEED_OF_LIGHT_MPS)


def los_probability(elevation_deg: Array, a: float, b: float, *, xp: Namespace = np) -> Array:
    """Al-Hourani S-curve ``1 / (1 + a exp(-b (theta - a)))``, theta in degrees (Eq. (4)).

    The paper writes the angle in radians; with the cited parameters that gives
    about 0.02 at every angle, so degrees are used as in the cited reference.

    >>> round(float(los_probability(90.0, 9.61, 0.16)), 4)
    1.0
    """
    theta = xp.asarray(elevation_deg, dtype=float)
    return 1.0 / (1.0 + a * xp.exp(-b * (theta - a)))


def los_mixture_db(p_los: Array, los_db: Array, nlos_db: Array, *, xp: Namespace = np) -> Array:
    """Loss of a link in LoS with probability ``p``: ``p L_LoS + (1 - p) L_NLoS`` (Eq. (2)).

    Written ``L_NLoS + p (L_LoS - L_NLoS)``: one product fewer on the hot path.

    >>> round(float(los_mixture_db(0.25, 1.0, 20.0)), 2)
    15.25
    """
    p = xp.asarray(p_los, dtype=float)
    return nlos_db + p * (los_db - nlos_db)


def abg_path_loss_db(
    distance_m: Array,
    carrier_hz: float,
    alpha: float,
    beta: float,
    gamma: float,
    *,
    xp: Namespace = np,
) -> Array:
    """ABG model ``10 alpha log10(d / 1 m) + beta + 10 gamma log10(f / 1 GHz)`` (Eq. (5)).

    >>> round(float(abg_path_loss_db(100.0, 2e9, 2.0, 31.4, 2.1)), 2)
    77.72
    """
    d = xp.asarray(distance_m, dtype=float)
    return 10.0 * alpha * xp.log10(d) + (beta + 10.0 * gamma * math.log10(carrier_hz / 1e9))


def elevation_deg(horizontal_m: Array, vertical_m: Array, *, xp: Namespace = np) -> Array:
    """Elevation angle of the line UE -> MAP above the horizontal, in degrees.

    >>> round(float(elevation_deg(10.0, 10.0)), 6)
    45.0
    """
    v = xp.asarray(vertical_m, dtype=float)
    return xp.degrees(xp.arctan2(v, xp.asarray(horizontal_m, dtype=float)))


def elevation_shadowing_std_db(
    elevation_deg_: Array, alpha_db: float, beta_per_deg: float, *, xp: Namespace = np
) -> Array:
    """Elevation-dependent shadowing ``sigma(theta) = alpha exp(-beta theta)`` in dB.

    Al-Hourani, Kandeepan, Jamalipour, Globecom 2014; Table I's MAP pairs
    (10.37, 0.05) for LoS and (35.85, 0.04) for NLoS fit this law.
    """
    return alpha_db * xp.exp(-beta_per_deg * xp.asarray(elevation_deg_, dtype=float))


def los_mixture_shadowing_std_db(
    p_los: Array, sigma_los_db: Array, sigma_nlos_db: Array, *, xp: Namespace = np
) -> Array:
    """Standard deviation of ``p chi_LoS + (1 - p) chi_NLoS`` for independent Gaussians.

    The shadowing of the mean-channel mix of Eq. (2): one Gaussian of
    ``sqrt((p sigma_LoS)^2 + ((1 - p) sigma_NLoS)^2)``, so it is drawn once.

    >>> round(float(los_mixture_shadowing_std_db(0.5, 6.0, 8.0)), 6)
    5.0
    """
    p = xp.asarray(p_los, dtype=float)
    return xp.sqrt((p * sigma_los_db) ** 2 + ((1.0 - p) * sigma_nlos_db) ** 2)


def air_to_ground_mean_path_loss_db(
    distance_m: Array,
    elevation_deg_: Array,
    carrier_hz: float,
    a: float,
    b: float,
    eta_los_db: float,
    eta_nlos_db: float,
    *,
    xp: Namespace = np,
) -> Array:
    """Mean air-to-ground loss ``FSPL + p eta_LoS + (1 - p) eta_NLoS`` (Eq. (2), cited form)."""
    p = los_probability(elevation_deg_, a, b, xp=xp)
    fspl = free_space_path_loss_db(distance_m, carrier_hz, xp=xp)
    return fspl + los_mixture_db(p, eta_los_db, eta_nlos_db, xp=xp)


def umi_street_canyon_los_probability(distance_2d_m: Array, *, xp: Namespace = np) -> Array:
    """3GPP TR 38.901 Table 7.4.2-1, UMi street canyon LoS probability.

    ``1`` up to d1 = 18 m, then ``d1/d + exp(-d/d2) (1 - d1/d)`` with d2 = 36 m.

    >>> round(float(umi_street_canyon_los_probability(100.0)), 4)
    0.231
    """
    d = xp.maximum(xp.asarray(distance_2d_m, dtype=float), _UMI_MIN_DISTANCE_M)
    ratio = xp.minimum(UMI_LOS_BREAKPOINT_M / d, 1.0)
    return ratio + xp.exp(-d / UMI_LOS_DECAY_M) * (1.0 - ratio)


def covering_altitude_m(radius_m: Array, aperture_deg: float, ue_height_m: float) -> np.ndarray:
    """Lowest altitude at which a downward cone of ``aperture_deg`` covers a disc.

    A MAP at height h above the UEs covers the disc of radius h tan(aperture/2),
    so a cluster of radius r needs h = r / tan(aperture/2) above the UE plane.

    >>> round(float(covering_altitude_m(25.0, 90.0, 1.5)), 6)
    26.5
    """
    half = math.radians(aperture_deg / 2.0)
    return np.asarray(radius_m, dtype=float) / math.tan(half) + ue_height_m


def coverage_radius_m(height_above_ue_m: Array, aperture_deg: float) -> np.ndarray:
    """Radius of the disc inside the aperture of a MAP at this height above the UEs."""
    return np.asarray(height_above_ue_m, dtype=float) * math.tan(math.radians(aperture_deg / 2.0))


def aperture_min_elevation_deg(aperture_deg: float) -> float:
    """Lowest elevation inside a nadir-pointing cone: off-nadir ``90 - theta <= aperture / 2``.

    >>> aperture_min_elevation_deg(90.0)
    45.0
    """
    return 90.0 - aperture_deg / 2.0


def in_aperture(elevation_deg_: Array, aperture_deg: float, *, xp: Namespace = np) -> Array:
    """Whether a UE at this elevation is inside the MAP antenna's aperture (bool).

    >>> in_aperture(np.array([45.0, 44.9]), 90.0).tolist()
    [True, False]
    """
    elev = xp.asarray(elevation_deg_, dtype=float)
    return elev >= aperture_min_elevation_deg(aperture_deg) - APERTURE_EDGE_TOLERANCE_DEG


def map_antenna_gain_dbi(
    elevation_deg_: Array,
    aperture_deg: float,
    mainlobe_dbi: float,
    sidelobe_dbi: float,
    *,
    xp: Namespace = np,
) -> Array:
    """Flat-top directive antenna pointing at nadir: main lobe inside the aperture.

    A UE is inside when its off-nadir angle ``90 - elevation`` is at most half
    the aperture (:func:`in_aperture`).
    """
    return xp.where(in_aperture(elevation_deg_, aperture_deg, xp=xp), mainlobe_dbi, sidelobe_dbi)


def _environment(environment: str) -> dict[str, float]:
    if environment not in ENVIRONMENT_PRESETS:
        raise ValueError(
            f"environment={environment!r} is invalid: must be one of "
            + ", ".join(ENVIRONMENT_PRESETS)
        )
    return ENVIRONMENT_PRESETS[environment]


def optimal_elevation_deg(environment: str) -> float:
    """Elevation angle that maximises the coverage radius (Al-Hourani 2014, Eq. (7)).

    For a fixed maximum path loss the coverage radius R(theta) of the mean
    air-to-ground loss is largest where
    ``pi tan(theta) / (9 ln 10) + a b A exp(-b (theta - a)) / (a exp(-b (theta - a)) + 1)^2 = 0``
    with ``A = eta_LoS - eta_NLoS``. The root does not depend on the carrier or
    the loss budget.

    >>> round(optimal_elevation_deg("urban"), 2)
    42.44
    """
    env = _environment(environment)
    a, b = env["los_a"], env["los_b"]
    excess = env["eta_los_db"] - env["eta_nlos_db"]

    def stationarity(theta_deg: float) -> float:
        e = math.exp(-b * (theta_deg - a))
        return math.pi * math.tan(math.radians(theta_deg)) / (9.0 * math.log(10.0)) + (
            a * b * excess * e / (a * e + 1.0) ** 2
        )

    return float(brentq(stationarity, 1e-6, 90.0 - 1e-6, xtol=1e-12))


def optimal_altitude_m(
    max_path_loss_db: float, environment: str, carrier_hz: float
) -> tuple[float, float]:
    """Altitude above the UEs and coverage radius at the optimal elevation.

    Solves the mean air-to-ground loss at the optimal elevation for the
    distance that spends the whole budget ``max_path_loss_db`` (Al-Hourani 2014).
    Returns ``(altitude_m, radius_m)``.
    """
    env = _environment(environment)
    theta = optimal_elevation_deg(environment)
    p = float(los_probability(theta, env["los_a"], env["los_b"]))
    excess = float(los_mixture_db(p, env["eta_los_db"], env["eta_nlos_db"]))
    fspl_1m = float(free_space_path_loss_db(1.0, carrier_hz))
    distance = 10.0 ** ((max_path_loss_db - fspl_1m - excess) / 20.0)
    rad = math.radians(theta)
    return distance * math.sin(rad), distance * math.cos(rad)
