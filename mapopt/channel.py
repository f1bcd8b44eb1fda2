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

The element-wise laws are hot-path kernels: they are evaluated over numpy arrays and
CasADi symbols alike, so they cannot check values. They are public (the environment,
:class:`mapopt.network.NetworkModel` and ``baselines.surrogate`` call them) but left out
of ``__all__``; their inputs are validated where they enter the library
(:class:`~mapopt.config.ScenarioConfig` for every model constant and carrier,
:func:`mapopt.snapshot.evaluate_snapshot` and :class:`~mapopt.env.VectorEnv` for
positions). ``tests/test_kernels.py`` checks that they map finite in-range inputs (the
bounds of ``docs/model.md`` section 2.1) to finite outputs. ``__all__`` lists the
validated, user-facing names.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Sequence
from types import ModuleType
from typing import Any

import numpy as np
from scipy.optimize import brentq

from mapopt.config import CARRIER_RANGE_HZ, ENVIRONMENT_PRESETS
from mapopt.units import SPEED_OF_LIGHT_MPS
from mapopt.validation import (
    MAX_COORDINATE_M,
    Options,
    Real,
    as_float_array,
    invalid,
    invalid_type,
    validate,
)

__all__ = [
    "APERTURE_EDGE_TOLERANCE_DEG",
    "APERTURE_RANGE_DEG",
    "UMI_LOS_BREAKPOINT_M",
    "UMI_LOS_DECAY_M",
    "aperture_min_elevation_deg",
    "coverage_radius_m",
    "covering_altitude_m",
    "evaluate_law",
    "optimal_altitude_m",
    "optimal_elevation_deg",
]

#: TR 38.901 Table 7.4.2-1, UMi street canyon: LoS for sure up to this 2D distance (d1).
UMI_LOS_BREAKPOINT_M = 18.0
#: TR 38.901 Table 7.4.2-1, UMi street canyon: decay length of the LoS probability (d2).
UMI_LOS_DECAY_M = 36.0
#: Floor under the 2D distance of the UMi law, only so that ``d1 / d`` is finite at d = 0.
_UMI_MIN_DISTANCE_M = 1e-9
#: Slack of the aperture test: a UE exactly on the cone's edge is inside despite rounding.
APERTURE_EDGE_TOLERANCE_DEG = 1e-9
#: Aperture angles the cone helpers accept, as ``MAPRadioConfig.aperture_deg`` (a 0 deg cone
#: covers nothing, beyond 180 deg it is no longer a downward cone).
APERTURE_RANGE_DEG = (0.1, 180.0)
_APERTURE = Real(*APERTURE_RANGE_DEG)
#: Heights and radii (m) of the cone helpers: the coordinate bound of the validation idiom.
_LENGTH = Real(0, 1e7)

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


# -- 3GPP TR 36.777 Annex B: aerial-node models (UMa-AV, UMi-AV) ---------------------------
#: Per scenario of TR 36.777 Annex B, the coefficients of its laws (the aerial node at height
#: h in metres, distances in metres, the carrier in GHz):
#: ``d1``, ``p1``: (slope, offset) of ``max(slope log10 h + offset, 18)`` and of
#: ``slope log10 h + offset`` (Table B-1); ``los_above_m``: above this height P_LoS = 1
#: (Table B-1; None: the formula holds up to 300 m); ``sigma_los``: (scale dB, decay 1/m,
#: floor dB) of ``max(scale exp(-decay h), floor)`` and ``sigma_nlos`` in dB (Table B-3).
TR36777_SCENARIOS: dict[str, dict[str, Any]] = {
    "uma_av": {
        "d1": (460.0, -700.0),
        "p1": (4300.0, -3800.0),
        "los_above_m": 100.0,
        "sigma_los": (4.64, 0.0066, 0.0),
        "sigma_nlos": 6.0,
    },
    "umi_av": {
        "d1": (294.05, -432.94),
        "p1": (233.98, -0.95),
        "los_above_m": None,
        "sigma_los": (5.0, 0.01, 2.0),
        "sigma_nlos": 8.0,
    },
}
#: Floor of the d1 distance of TR 36.777 Table B-1 (as TR 38.901's 18 m breakpoint).
TR36777_MIN_D1_M = 18.0
#: 20 log10(40 pi / 3): the free-space constant of the TR's rows (fc in GHz, c = 3e8 m/s).
_TR_FS_DB = 20.0 * math.log10(40.0 * math.pi / 3.0)


def _tr36777(scenario: str) -> dict[str, Any]:
    if scenario not in TR36777_SCENARIOS:
        raise ValueError(
            f"scenario={scenario!r} is invalid: must be one of " + ", ".join(TR36777_SCENARIOS)
        )
    return TR36777_SCENARIOS[scenario]


def aerial_los_probability(
    distance_2d_m: Array, height_m: Array, scenario: str, *, xp: Namespace = np
) -> Array:
    """TR 36.777 Table B-1 LoS probability of an aerial node at height ``h`` (22.5-300 m).

    ``d1 = max(a log10 h + b, 18)``, ``p1 = c log10 h + e`` (per ``scenario``,
    :data:`TR36777_SCENARIOS`); ``P = 1`` for ``d2 <= d1``, else
    ``d1 / d2 + exp(-d2 / p1) (1 - d1 / d2)``; UMa-AV: ``P = 1`` above 100 m.
    Element-wise over broadcastable ``distance_2d_m`` and ``height_m``.

    >>> round(float(aerial_los_probability(100.0, 30.0, "umi_av")), 4)
    0.7935
    """
    law = _tr36777(scenario)
    d = xp.maximum(xp.asarray(distance_2d_m, dtype=float), _UMI_MIN_DISTANCE_M)
    log_h = xp.log10(xp.asarray(height_m, dtype=float))
    d1 = xp.maximum(law["d1"][0] * log_h + law["d1"][1], TR36777_MIN_D1_M)
    p1 = law["p1"][0] * log_h + law["p1"][1]
    ratio = xp.minimum(d1 / d, 1.0)
    p = ratio + xp.exp(-d / p1) * (1.0 - ratio)
    if law["los_above_m"] is None:
        return p
    return xp.where(xp.asarray(height_m, dtype=float) > law["los_above_m"], 1.0, p)


def aerial_path_loss_db(
    distance_3d_m: Array, height_m: Array, carrier_hz: float, scenario: str, *, xp: Namespace = np
) -> tuple[Array, Array]:
    """TR 36.777 Table B-2 path losses ``(PL_LoS, PL_NLoS)`` in dB of an aerial node at height
    ``h`` (fc = ``carrier_hz`` in GHz; both rows at once, sharing their ``log10 d3``).

    UMa-AV: ``PL_LoS = 28.0 + 22 log10 d3 + 20 log10 fc``,
    ``PL_NLoS = -17.5 + (46 - 7 log10 h) log10 d3 + 20 log10(40 pi fc / 3)``.
    UMi-AV: ``PL_LoS = max(PL_FS, 30.9 + (22.25 - 0.5 log10 h) log10 d3 + 20 log10 fc)`` with
    the free-space ``PL_FS = 20 log10(40 pi d3 fc / 3)``, and
    ``PL_NLoS = max(PL_LoS, 32.4 + (43.2 - 7.6 log10 h) log10 d3 + 20 log10 fc)``.

    >>> los, nlos = aerial_path_loss_db(100.0, 30.0, 2e9, "uma_av")
    >>> round(float(los), 2), round(float(nlos), 2)
    (78.02, 92.28)
    """
    _tr36777(scenario)
    log_d = xp.log10(xp.asarray(distance_3d_m, dtype=float))
    log_h = xp.log10(xp.asarray(height_m, dtype=float))
    fc_db = 20.0 * math.log10(carrier_hz / 1e9)
    if scenario == "uma_av":
        los = 28.0 + 22.0 * log_d + fc_db
        return los, -17.5 + (46.0 - 7.0 * log_h) * log_d + (_TR_FS_DB + fc_db)
    free = (_TR_FS_DB + fc_db) + 20.0 * log_d
    los = xp.maximum(free, 30.9 + (22.25 - 0.5 * log_h) * log_d + fc_db)
    return los, xp.maximum(los, 32.4 + (43.2 - 7.6 * log_h) * log_d + fc_db)


def aerial_los_shadowing_std_db(height_m: Array, scenario: str, *, xp: Namespace = np) -> Array:
    """TR 36.777 Table B-3 LoS shadowing sigma in dB: UMa-AV ``4.64 exp(-0.0066 h)``,
    UMi-AV ``max(5 exp(-0.01 h), 2)``.

    >>> round(float(aerial_los_shadowing_std_db(100.0, "umi_av")), 4)
    2.0
    """
    scale, decay, floor = _tr36777(scenario)["sigma_los"]
    sigma = scale * xp.exp(-decay * xp.asarray(height_m, dtype=float))
    return xp.maximum(sigma, floor) if floor > 0 else sigma


def aerial_nlos_shadowing_std_db(height_m: Array, scenario: str, *, xp: Namespace = np) -> Array:
    """TR 36.777 Table B-3 NLoS shadowing sigma in dB (UMa-AV 6, UMi-AV 8), shaped as ``h``.

    >>> aerial_nlos_shadowing_std_db(np.array([30.0, 60.0]), "uma_av").tolist()
    [6.0, 6.0]
    """
    sigma = _tr36777(scenario)["sigma_nlos"]
    return 0.0 * xp.asarray(height_m, dtype=float) + sigma


def covering_altitude_m(radius_m: Array, aperture_deg: float, ue_height_m: float) -> np.ndarray:
    """Lowest altitude at which a downward cone of ``aperture_deg`` covers a disc.

    A MAP at height h above the UEs covers the disc of radius h tan(aperture/2),
    so a cluster of radius r needs h = r / tan(aperture/2) above the UE plane.

    >>> round(float(covering_altitude_m(25.0, 90.0, 1.5)), 6)
    26.5
    """
    aperture_deg = validate("aperture_deg", aperture_deg, _APERTURE)
    ue_height_m = validate("ue_height_m", ue_height_m, Real(-1e7, 1e7))
    radius = _lengths("radius_m", radius_m)
    half = math.radians(aperture_deg / 2.0)
    return radius / math.tan(half) + ue_height_m


def coverage_radius_m(height_above_ue_m: Array, aperture_deg: float) -> np.ndarray:
    """Radius of the disc inside the aperture of a MAP at this height above the UEs.

    ``aperture_deg`` in :data:`APERTURE_RANGE_DEG` (at 180 deg the cone is the half-space: an
    infinite radius for a positive height, the model's own).
    """
    aperture_deg = validate("aperture_deg", aperture_deg, _APERTURE)
    height = _lengths("height_above_ue_m", height_above_ue_m)
    return height * math.tan(math.radians(aperture_deg / 2.0))


def _lengths(name: str, value: Array) -> np.ndarray:
    """A finite float array of lengths in [0, 1e7] m, or a ValueError naming ``name``."""
    arr = as_float_array(name, value)
    bad = np.flatnonzero((arr < _LENGTH.lo) | (arr > _LENGTH.hi))
    if bad.size:
        raise ValueError(
            f"{name}={float(arr.ravel()[bad[0]])!r} is invalid: must be {_LENGTH.describe()} m"
        )
    return arr


def aperture_min_elevation_deg(aperture_deg: float) -> float:
    """Lowest elevation inside a nadir-pointing cone: off-nadir ``90 - theta <= aperture / 2``.

    >>> aperture_min_elevation_deg(90.0)
    45.0
    """
    aperture_deg = validate("aperture_deg", aperture_deg, _APERTURE)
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
    Returns ``(altitude_m, radius_m)``. ``max_path_loss_db`` lies in [-1000, 1000] dB
    (beyond, the distance overflows) and ``carrier_hz`` in ``config.CARRIER_RANGE_HZ``.
    """
    max_path_loss_db = validate("max_path_loss_db", max_path_loss_db, Real(-1000, 1000))
    carrier_hz = validate("carrier_hz", carrier_hz, Real(*CARRIER_RANGE_HZ))
    env = _environment(environment)
    theta = optimal_elevation_deg(environment)
    p = float(los_probability(theta, env["los_a"], env["los_b"]))
    excess = float(los_mixture_db(p, env["eta_los_db"], env["eta_nlos_db"]))
    fspl_1m = float(free_space_path_loss_db(1.0, carrier_hz))
    distance = 10.0 ** ((max_path_loss_db - fspl_1m - excess) / 20.0)
    rad = math.radians(theta)
    return distance * math.sin(rad), distance * math.cos(rad)


# -- the laws on numbers, validated ----------------------------------------------------------
#: The element-wise laws :func:`evaluate_law` evaluates (the kernels above, by name).
LAWS = (
    "free_space_path_loss_db",
    "los_probability",
    "los_mixture_db",
    "abg_path_loss_db",
    "elevation_deg",
    "elevation_shadowing_std_db",
    "los_mixture_shadowing_std_db",
    "air_to_ground_mean_path_loss_db",
    "umi_street_canyon_los_probability",
    "aerial_los_probability",
    "aerial_path_loss_db",
    "aerial_los_shadowing_std_db",
    "aerial_nlos_shadowing_std_db",
    "map_antenna_gain_dbi",
)
_FARTHEST_M = 2.0 * math.sqrt(3.0) * MAX_COORDINATE_M  # two points within the coordinate bound
#: The values each argument of a law may take (docs/model.md section 2.1); any other
#: argument is a model constant: any finite real.
_LAW_ARGUMENTS = {
    "distance_m": Real(1e-3, _FARTHEST_M),  # log10(d): a distance of 0 has no loss
    "distance_2d_m": Real(0.0, _FARTHEST_M),
    "horizontal_m": Real(0.0, _FARTHEST_M),
    "vertical_m": Real(0.0, _FARTHEST_M),
    "height_m": Real(0.0, _FARTHEST_M),
    "elevation_deg": Real(0.0, 90.0),
    "elevation_deg_": Real(0.0, 90.0),
    "carrier_hz": Real(*CARRIER_RANGE_HZ),
    "p_los": Real(0.0, 1.0),
    "aperture_deg": _APERTURE,
}


def evaluate_law(name: str, args: Sequence[Any]) -> np.ndarray:
    """The law ``name`` of :data:`LAWS` on numbers (numpy), ``args`` its positional arguments
    (a tuple), every one checked first.

    The kernels check nothing (they run over CasADi symbols too); this is their entry point
    for a user's numbers: each argument must be finite and, for a distance, height, angle,
    carrier or probability, within the bounds of docs/model.md section 2.1.

    >>> round(float(evaluate_law("free_space_path_loss_db", (100.0, 28e9))), 2)
    101.39
    >>> evaluate_law("free_space_path_loss_db", (-1.0, 28e9))
    Traceback (most recent call last):
    ...
    ValueError: args[0] distance_m=-1.0 is invalid: must be a finite number in [0.001, ...]
    """
    law_name = validate("name", name, Options(LAWS))
    law = globals()[law_name]
    params = [
        p for p in inspect.signature(law).parameters.values() if p.kind is p.POSITIONAL_OR_KEYWORD
    ]
    if isinstance(args, (str, bytes)) or not isinstance(args, (tuple, list)):
        raise invalid_type("args", args, "a tuple of the law's arguments")
    if len(args) != len(params):
        raise invalid("args", args, f"{len(params)} values: {', '.join(p.name for p in params)}")
    checked = []
    for i, (param, value) in enumerate(zip(params, args, strict=True)):
        where = f"args[{i}] {param.name}"  # the law's own name of it
        if param.name == "scenario":
            checked.append(validate(where, value, Options(tuple(TR36777_SCENARIOS))))
            continue
        values = as_float_array(where, value)
        rule = _LAW_ARGUMENTS.get(param.name)
        if rule is not None and values.size:  # an interval: its extremes decide
            for extreme in (values.min(), values.max()):
                validate(where, float(extreme), rule)
        checked.append(values)
    return np.asarray(law(*checked), dtype=float)
