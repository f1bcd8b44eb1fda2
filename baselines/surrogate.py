"""A smooth surrogate of the sum-rate R(t) (Eq. (6)) for gradient-based planners.

:class:`mapopt.network.NetworkModel` is exact but piecewise constant in the MAP
positions: the aperture test, the max-SNR association, the capacity cut and
``min(D, R)`` are all hard switches. The surrogate keeps the same formulas and
constants on the *mean* channel (no shadowing, no fading) and replaces each
switch by a smooth stand-in, so IPOPT gets useful first and second derivatives:

* **path loss**: FSPL + the Al-Hourani LoS-probability mix of eta_LoS/eta_NLoS
  (elevation in degrees), or with ``map_radio.air_to_ground_model`` a TR 36.777
  model the p-weighted mix of its LoS and NLoS losses, the laws of
  :mod:`mapopt.channel` that ``NetworkModel.map_links`` calls (mean channel), built
  as CasADi expressions through the namespace :mod:`baselines.casadi_ops`. A small ``_HORIZ_EPS_M2``
  added to the squared horizontal distance keeps the gradient defined above a UE.
  Distances are not floored at ``link.min_distance_m``: in the zone every MAP
  flies above ``min_altitude_m > ue_height_m``, so they never fall below it
  unless ``min_altitude_m - ue_height_m < min_distance_m``.
* **LoS on the map** (``map_aware=True``, a scenario with a city): the LoS probability
  of the mixture above is read from the buildings instead of the S-curve (or the TR's
  law): per UE a *skyline*, the lowest elevation at which a ray from the UE clears every
  roof, sampled at :data:`MAP_LOS_AZIMUTHS` azimuths by bisection on
  :func:`mapopt.city.los_mask`, blurred over the azimuth by a Gaussian of width
  :data:`MAP_LOS_AZIMUTH_WIDTH_DEG` and kept as its first :data:`MAP_LOS_HARMONICS`
  Fourier harmonics (cheap and smooth in CasADi: ``cos(n az)`` and ``sin(n az)`` follow
  from the link's ``dx / h`` and ``dy / h`` by a recursion); the link is LoS with
  probability ``sigmoid((elev - skyline(azimuth)) / MAP_LOS_ELEVATION_WIDTH_DEG)``. The
  coefficients are inputs (NLP parameters), recomputed as the UEs move. A surrogate: the
  network model keeps the exact segment test (the skyline ignores that a building beyond
  a MAP below its roof does not block it); see docs/city.md.
* **aperture**: the indicator :func:`mapopt.channel.in_aperture`,
  ``elev >= elev_min = 90 - aperture / 2``, becomes
  ``c = sigmoid((elev - elev_min) / w)`` with a width ``w`` in degrees; the
  antenna gain is ``side + (main - side) c``.
* **association** (``coverage_max_snr``): a UE is covered with probability
  ``q = 1 - prod_i (1 - c_i)``; given coverage it picks MAP i with softmax
  weight ``c_i exp(snr_db_i / T)`` (temperature ``T`` in dB); with ``1 - q``
  it goes to the MBS. ``max_snr`` / ``max_rate``: a softmax over the M MAPs
  and the MBS of SNR in dB (or of the rate in dB-bps) over ``T``.
* **interference** from the other MAPs, each weighted by a smooth
  "transmitting" factor ``n / sqrt(n^2 + 0.01)`` of its expected load ``n``
  (or 1 with ``link.interference_from_idle_maps``); intra-cell leakage and the
  shared-band split use the expected number of *other* UEs on the AP; the MAP and
  MBS tiers follow their own bandwidth mode (``ScenarioConfig.bandwidth_modes``).
* **capacity** (C3) is penalised softly: a MAP with expected load ``n > P``
  keeps the fraction ``smin(1, P / n)`` of its UEs, the rest fall back to the
  MBS (the exact model drops its lowest-SNR UEs instead).
* **demand cap**: ``min(D, R)`` becomes ``D - s softplus((D - R) / s)``, a
  smooth lower bound with a scale ``s`` in bps (``min_scale`` x mean demand).

The MBS link does not depend on the MAPs: its SNR, spectral efficiency and
served rate are fixed per-UE constants (:meth:`SurrogateModel.mbs_terms`, from
``NetworkModel.mbs_links``).

``SurrogateModel(config, fading=True)`` targets the *expected* sum-rate under
the model's Rayleigh fading instead of the mean channel's: the smooth min is
replaced by ``E[min(D, B log2(1 + SINR g))] = int_0^D P(SINR g > 2^(r/B) - 1) dr``
with ``P = exp(-gamma / mean SINR)`` (exact for a Rayleigh signal without
interference, a lower bound with Rayleigh interferers; shadowing is ignored),
by 5-node Gauss-Legendre quadrature. The mean-channel rate saturates at the
demand as soon as the SINR clears it, so it is blind to the fading margin;
this form rewards the margin (lower, closer MAPs), which is what the
realised sum-rate of the environment pays for.

One implementation: :meth:`SurrogateModel.casadi_function` builds the CasADi SX
expression IPOPT optimises, and :meth:`SurrogateModel.sum_rate` evaluates that
same function numerically over a batch (``Function.map``), so what
``tests/test_snapshot_solver.py`` checks against :func:`mapopt.evaluate_snapshot`
is the code the planners run.

>>> import numpy as np
>>> from mapopt import ScenarioConfig, evaluate_snapshot
>>> sur = SurrogateModel(ScenarioConfig())
>>> maps = np.array([[50.0, 50.0, 30.0]])
>>> ues = np.array([[50.0, 50.0, 1.5], [55.0, 45.0, 1.5], [180.0, 20.0, 1.5]])
>>> demand = np.full(3, 1e9)
>>> exact = evaluate_snapshot(maps, ues, demand).sum_rate_bps
>>> smooth = float(sur.sum_rate(maps[None], ues[None], demand[None])[0])
>>> abs(smooth - exact) / exact < 0.05
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from baselines import casadi_ops
from baselines.checks import check_nlp_terms
from mapopt import channel
from mapopt.city import City, los_mask
from mapopt.config import ScenarioConfig
from mapopt.network import NetworkModel
from mapopt.units import thermal_noise_dbm
from mapopt.validation import (
    MAX_COORDINATE_M,
    MAX_DEMAND_BPS,
    InstanceOf,
    Integer,
    Optional,
    Real,
    Validated,
    as_float_array,
    validate,
)

#: Smoothing floor (m^2) under the horizontal distance, so its gradient exists right above a UE.
_HORIZ_EPS_M2 = 1e-4
#: Softness of the "MAP transmits" factor n / sqrt(n^2 + eps^2) of the expected load n.
_TX_EPS = 0.1
#: Softness of smin(1, P / n), the fraction of its UEs a MAP keeps under C3.
_CAP_EPS = 0.05
_LN10_OVER_10 = math.log(10.0) / 10.0
#: Gauss-Legendre nodes of the expected served rate under fading (``fading=True``).
_GL_X, _GL_W = (tuple(float(v) for v in a) for a in np.polynomial.legendre.leggauss(5))
#: Azimuths (evenly spaced from 0, east, counter-clockwise) at which ``map_aware``
#: samples each UE's skyline: 5 degrees apart.
MAP_LOS_AZIMUTHS = 72
#: Standard deviation (degrees of azimuth) of the Gaussian blur of a skyline: one sample
#: spacing, so a street's opening a few degrees wide is kept while the field stays smooth
#: for IPOPT (7.5 degrees agreed less with the geometry, 0.94-0.96 of the links against
#: 0.96-0.97 thresholded at 0.5 in the urban and dense urban presets; a development
#: measurement, docs/city.md).
MAP_LOS_AZIMUTH_WIDTH_DEG = 5.0
#: Fourier harmonics kept of a blurred skyline: the blur leaves 0.38 of the 16th (the
#: truncation cost 0.004 of agreement against all 36; 12 harmonics 0.008), and the NLP's
#: cost grows with them.
MAP_LOS_HARMONICS = 16
#: Width (degrees of elevation) of the sigmoid from a blocked to a clear link at the skyline.
MAP_LOS_ELEVATION_WIDTH_DEG = 3.0
#: Bisection rounds of a skyline sample in [0, 90] degrees: 90 / 2^9 = 0.18 degrees.
_SKYLINE_BISECTIONS = 9


@dataclass(frozen=True)
class SurrogateSettings(Validated):
    """Smoothing scales of the surrogate; smaller tracks the exact model closer.

    Each a finite number > 0 (checked when built, as every settings section).

    >>> SurrogateSettings().as_vector().tolist()
    [1.5, 1.0, 0.05]
    """

    aperture_width_deg: float = 1.5
    """Sigmoid width of the aperture edge, degrees of elevation."""
    snr_temperature_db: float = 1.0
    """Softmax temperature of the association, dB."""
    min_scale: float = 0.05
    """Scale of the smooth ``min(D, R)``, as a fraction of the mean demand."""

    _parameter_constraints = {
        "aperture_width_deg": Real(0, closed="neither"),
        "snr_temperature_db": Real(0, closed="neither"),
        "min_scale": Real(0, closed="neither"),
    }

    def as_vector(self) -> np.ndarray:
        """(3,) ``[aperture_width_deg, snr_temperature_db, min_scale]`` (the CasADi input)."""
        return np.array([self.aperture_width_deg, self.snr_temperature_db, self.min_scale])


_SETTINGS = Optional(InstanceOf(SurrogateSettings))


def _log2_ca(x):
    return ca.log(x) * (1.0 / math.log(2.0))


def _softplus_ca(x):
    # overflow-free log(1 + e^x); the kinks of fmax/fabs cancel (the sum is smooth)
    return ca.fmax(x, 0) + ca.log1p(ca.exp(-ca.fabs(x)))


def _batch_positions(name: str, value: Any, batch: int | None = None) -> np.ndarray:
    """(B, N, 3) finite positions within +-MAX_COORDINATE_M (B fixed when ``batch`` is given)."""
    arr = as_float_array(name, value, shape_tail=(3,))
    if arr.ndim != 3 or (batch is not None and arr.shape[0] != batch):
        b = "B" if batch is None else str(batch)
        raise ValueError(f"{name} must have shape ({b}, N, 3), got {arr.shape}")
    if np.any(np.abs(arr) > MAX_COORDINATE_M):
        raise ValueError(f"{name} must lie within +-{MAX_COORDINATE_M:g} m (MAX_COORDINATE_M)")
    return arr


def _city_skyline_deg(city: City, ue_pos: Any, n_azimuths: int = MAP_LOS_AZIMUTHS) -> np.ndarray:
    """(..., A) skyline of each ground point ``ue_pos`` (..., 3): per azimuth ``2 pi j / A``
    (from the x axis, counter-clockwise), the lowest elevation in degrees at which a ray
    from the point clears every building (:func:`mapopt.city.los_mask`), to 0.18 degrees.

    A ray rising higher is higher over every point of the ground, so clearance is monotone
    in the elevation and a bisection finds the edge (each round one ``los_mask`` call over
    every point and azimuth). A ray is followed up to the tallest roof or out of the area,
    which is what decides it. A point inside a building has the skyline 90 (never clear).

    >>> from mapopt.city import generate_city
    >>> city = generate_city("urban", 200.0, 0)
    >>> sky = _city_skyline_deg(city, [[100.0, 100.0, 1.5]])
    >>> sky.shape, bool(0.0 < sky.min() <= sky.max() <= 90.0)
    ((1, 72), True)
    """
    if not isinstance(city, City):
        raise ValueError(f"city={city!r} is invalid: must be a City (mapopt.city)")
    a = validate("n_azimuths", n_azimuths, Integer(1, 3600))
    pts = as_float_array("ue_pos", ue_pos, shape_tail=(3,))
    if pts.ndim < 1 or np.any(np.abs(pts) > MAX_COORDINATE_M):
        raise ValueError(f"ue_pos must have shape (..., 3) within +-{MAX_COORDINATE_M:g} m")
    az = 2.0 * math.pi * np.arange(a) / a
    roof = float(city.heights_m.max()) if city.heights_m.size else 0.0
    top = max(roof, float(pts[..., 2].max(initial=0.0))) + 1.0
    diagonal = math.sqrt(2.0) * city.area_size_m  # past it a ray has left the area
    start = np.broadcast_to(pts[..., None, :], (*pts.shape[:-1], a, 3))
    lo = np.zeros(start.shape[:-1])
    hi = np.full(start.shape[:-1], 90.0)
    rise = top - start[..., 2]
    for _ in range(_SKYLINE_BISECTIONS):
        mid = 0.5 * (lo + hi)
        slope = np.tan(np.radians(mid))
        run = np.minimum(rise / np.maximum(slope, 1e-12), diagonal)
        end = np.stack(
            [
                start[..., 0] + run * np.cos(az),
                start[..., 1] + run * np.sin(az),
                start[..., 2] + np.minimum(run * slope, rise),
            ],
            axis=-1,
        )
        clear = los_mask(city, start, end)
        hi = np.where(clear, mid, hi)
        lo = np.where(clear, lo, mid)
    return hi


def _skyline_coefficients(skyline_deg: Any) -> np.ndarray:
    """(..., 2N + 1) Fourier coefficients of skylines ``skyline_deg`` (..., A) sampled at
    the azimuths ``2 pi j / A``, blurred by a Gaussian of :data:`MAP_LOS_AZIMUTH_WIDTH_DEG`
    and cut at N = :data:`MAP_LOS_HARMONICS`: ``[a_0, a_1..a_N, b_1..b_N]`` with
    ``skyline(az) = a_0 + sum_n a_n cos(n az) + b_n sin(n az)`` (degrees).

    >>> c = _skyline_coefficients(np.full(72, 30.0))
    >>> c.shape, round(float(c[0]), 6), float(np.abs(c[1:]).max()) < 1e-12
    ((33,), 30.0, True)
    """
    sky = np.asarray(skyline_deg, float)
    a, n = sky.shape[-1], MAP_LOS_HARMONICS
    if a < 2 * n + 1:
        raise ValueError(f"skyline_deg must have at least {2 * n + 1} azimuths, got {a}")
    spec = np.fft.rfft(sky, axis=-1)[..., : n + 1] / a
    blur = np.exp(-0.5 * (np.arange(n + 1) * math.radians(MAP_LOS_AZIMUTH_WIDTH_DEG)) ** 2)
    cos_c = 2.0 * spec.real * blur
    cos_c[..., 0] /= 2.0
    sin_c = -2.0 * spec.imag[..., 1:] * blur[1:]
    return np.concatenate([cos_c, sin_c], axis=-1)


def _map_los_sx(dx: Any, dy: Any, horiz: Any, elev: Any, coef: Any) -> Any:
    """(K, M) smoothed LoS probability of the links: ``dx``, ``dy``, ``horiz`` (K, M) the
    MAP minus UE offsets and their horizontal distance (m), ``elev`` (K, M) degrees,
    ``coef`` (2N + 1, K) each UE's skyline coefficients (:func:`_skyline_coefficients`).
    The skyline at the link's azimuth is their series (``cos(n az)``, ``sin(n az)`` by the
    angle-addition recursion from ``dx / horiz``, ``dy / horiz``), then a sigmoid of the
    elevation above it."""
    k, m = dx.shape
    n = MAP_LOS_HARMONICS
    if k == 0:
        return ca.SX(0, m)
    c1, s1 = dx / horiz, dy / horiz
    edge = ca.repmat(coef[0, :].T, 1, m)
    c, s_ = c1, s1
    for j in range(1, n + 1):
        edge = edge + ca.repmat(coef[j, :].T, 1, m) * c + ca.repmat(coef[n + j, :].T, 1, m) * s_
        if j < n:
            c, s_ = c * c1 - s_ * s1, s_ * c1 + c * s1
    x = (elev - edge) / MAP_LOS_ELEVATION_WIDTH_DEG
    return ca.exp(x - _softplus_ca(x))  # the sigmoid, overflow-free


class SurrogateModel:
    """Smooth sum-rate of one :class:`ScenarioConfig`: a CasADi function, evaluated or optimised.

    ``fading=False``: the mean channel's rate; ``True``: its expectation under
    Rayleigh fading (only ``link.nakagami_m == 1``; no effect when
    ``link.fading`` is False).

    Constants (S-curve, gains, noise, powers) are those of :class:`NetworkModel`,
    the laws those of :mod:`mapopt.channel`; :meth:`mbs_terms` calls
    ``NetworkModel.mbs_links``.

    ``map_aware=True`` (a config with a city only): the LoS probability of each MAP link
    follows the buildings (the UEs' skylines, :meth:`skyline_deg`, an extra input of
    :meth:`casadi_function`) instead of the S-curve; the mixture law is unchanged.
    """

    def __init__(
        self, config: ScenarioConfig | None = None, *, fading: bool = False, map_aware: bool = False
    ) -> None:
        cfg = ScenarioConfig() if config is None else config
        if not isinstance(cfg, ScenarioConfig):
            raise ValueError(f"config={cfg!r} is invalid: must be a ScenarioConfig")
        if not isinstance(fading, bool):
            raise ValueError(f"fading={fading!r} is invalid: must be True or False")
        if fading and cfg.link.fading and cfg.link.nakagami_m != 1.0:
            raise ValueError(
                f"link.nakagami_m={cfg.link.nakagami_m} is not supported with fading=True "
                "(the closed form is Rayleigh's, m = 1)"
            )
        if not isinstance(map_aware, bool):
            raise ValueError(f"map_aware={map_aware!r} is invalid: must be True or False")
        self.config = cfg
        #: expected rate under Rayleigh fading (True) or the mean channel's rate (False)
        self.fading = fading and cfg.link.fading
        radio, mbs, link = cfg.map_radio, cfg.mbs, cfg.link
        self.network = NetworkModel(cfg)
        self.a, self.b, self.eta_los, self.eta_nlos = radio.s_curve()
        self.carrier_hz = radio.carrier_hz
        self.aperture_deg = radio.aperture_deg
        self.main_dbi = radio.mainlobe_gain()
        self.side_dbi = radio.sidelobe_gain_dbi
        self.tx_dbm = radio.tx_power_dbm
        self.noise_map_dbm = thermal_noise_dbm(
            radio.bandwidth_hz, link.noise_psd_dbm_per_hz, link.noise_figure_db
        )
        self.noise_mbs_dbm = thermal_noise_dbm(
            mbs.bandwidth_hz, link.noise_psd_dbm_per_hz, link.noise_figure_db
        )
        self.band_map = radio.bandwidth_hz
        self.band_mbs = mbs.bandwidth_hz
        self.capacity = float(radio.capacity_ues)
        self.rule = link.association_rule
        map_mode, mbs_mode = cfg.bandwidth_modes
        self.shared = map_mode == "shared"
        #: the MBS band split among its UEs (``mbs.bandwidth_mode``, or ``link``'s)
        self.mbs_shared = mbs_mode == "shared"
        #: TR 36.777 scenario of the MAP links (``map_radio.air_to_ground_model``), or None
        self.tr36777 = self.network._tr36777
        self.xi = link.intra_cell_interference_factor
        self.idle_interferes = link.interference_from_idle_maps
        self.demand_mean = cfg.traffic.demand_mean_bps
        #: the scenario's buildings (:func:`mapopt.city.scenario_city`), or None
        self.city = self.network.city
        if map_aware and self.city is None:
            raise ValueError(
                "map_aware=True is invalid: the LoS on the map needs a city in the config "
                f"(city.model={cfg.city.model!r}; 'generated' or 'footprints')"
            )
        #: the LoS probability read from the city's skylines rather than the S-curve
        self.map_aware = map_aware
        self._functions: dict[tuple[int, int], ca.Function] = {}

    # -- LoS on the map ------------------------------------------------------------------
    def skyline_deg(self, ue_pos: np.ndarray) -> np.ndarray:
        """(..., K, A) skylines (degrees) of UEs ``ue_pos`` (..., K, 3) in this scenario's
        city (:func:`_city_skyline_deg`, A = :data:`MAP_LOS_AZIMUTHS`); needs a city."""
        if self.city is None:
            raise ValueError("skyline_deg needs a city in the config (city.model)")
        return _city_skyline_deg(self.city, ue_pos)

    def skyline_inputs(self, ue_pos: np.ndarray) -> np.ndarray:
        """(..., K, 2N + 1) what ``map_aware`` takes of UEs ``ue_pos`` (..., K, 3): the
        :func:`_skyline_coefficients` of their :meth:`skyline_deg`."""
        return _skyline_coefficients(self.skyline_deg(ue_pos))

    def map_los_function(self, n_maps: int, n_ues: int) -> ca.Function:
        """SX function ``(P (3, M), U (3, K), skyline (2N + 1, K)) -> p_los (K, M)``: the
        smoothed LoS probability that ``map_aware`` puts in the mixture (``skyline``: the
        transposed :meth:`skyline_inputs`; for checks and figures)."""
        m = validate("n_maps", n_maps, Integer(1))
        k = validate("n_ues", n_ues, Integer(0))
        P, U = ca.SX.sym("P", 3, m), ca.SX.sym("U", 3, k)
        sky = ca.SX.sym("skyline", 2 * MAP_LOS_HARMONICS + 1, k)
        dx = ca.repmat(P[0, :], k, 1) - ca.repmat(U[0, :].T, 1, m)
        dy = ca.repmat(P[1, :], k, 1) - ca.repmat(U[1, :].T, 1, m)
        dz = ca.repmat(P[2, :], k, 1) - ca.repmat(U[2, :].T, 1, m)
        horiz = ca.sqrt(dx * dx + dy * dy + _HORIZ_EPS_M2)
        elev = channel.elevation_deg(horiz, dz, xp=casadi_ops)
        p = _map_los_sx(dx, dy, horiz, elev, sky)
        return ca.Function("map_los", [P, U, sky], [p], ["P", "U", "skyline"], ["p_los"])

    # -- MBS constants -----------------------------------------------------------
    def mbs_terms(
        self, ue_pos: np.ndarray, demand_bps: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """MBS constants of each UE: SNR (dB), spectral efficiency, served rate (full band).

        ``ue_pos`` (..., K, 3), ``demand_bps`` (..., K) -> three (..., K) arrays:
        the mean-channel SNR, ``log2(1 + SNR)``, and ``min(D, B log2(1 + SNR))``,
        or with ``fading`` its expectation under Rayleigh fading,
        ``int_0^D exp(-(2^(r/B) - 1) / SNR) dr`` (64-node Gauss-Legendre).
        """
        pos = np.asarray(ue_pos, dtype=float)
        flat = pos.reshape((-1,) + pos.shape[-2:])
        rx = self.network.mbs_links(flat).reshape(pos.shape[:-1])
        snr_db = rx - self.noise_mbs_dbm
        snr = 10.0 ** (snr_db / 10.0)
        se = np.log2(1.0 + snr)
        demand = np.broadcast_to(np.asarray(demand_bps, float), se.shape)
        if not self.fading:
            return snr_db, se, np.minimum(demand, self.band_mbs * se)
        # P(R > r) vanishes beyond B log2(1 + 50 SNR) (P(g > 50) = e^-50): integrate to there
        top = np.minimum(demand, self.band_mbs * np.log2(1.0 + 50.0 * snr))
        x, w = np.polynomial.legendre.leggauss(64)
        r = top[..., None] * (1.0 + x) / 2.0
        p = np.exp(-(np.exp2(r / self.band_mbs) - 1.0) / snr[..., None])
        return snr_db, se, top * (p @ (w / 2.0))

    # -- numerical evaluation ---------------------------------------------------------
    def sum_rate(
        self,
        map_pos: np.ndarray,
        ue_pos: np.ndarray,
        demand_bps: np.ndarray,
        ue_mask: np.ndarray | None = None,
        settings: SurrogateSettings | None = None,
    ) -> np.ndarray:
        """(B,) smooth sum-rate in bps: :meth:`casadi_function` evaluated at each scenario.

        ``map_pos`` (B, M, 3), ``ue_pos`` (B, K, 3), ``demand_bps`` (B, K),
        ``ue_mask`` (B, K) bool or None (all active); shapes as in
        :meth:`NetworkModel.evaluate`. The function of each (M, K) is built once.
        """
        s = validate("settings", settings, _SETTINGS)
        s = SurrogateSettings() if s is None else s
        map_pos = _batch_positions("map_pos", map_pos)
        bsz, m = map_pos.shape[:2]
        ue_pos = _batch_positions("ue_pos", ue_pos, bsz)
        k = ue_pos.shape[1]
        if m < 1:
            raise ValueError(f"map_pos must have shape (B, M, 3) with M >= 1, got {map_pos.shape}")
        demand = as_float_array("demand_bps", demand_bps)
        if demand.shape != (bsz, k):
            raise ValueError(f"demand_bps must have shape ({bsz}, {k}), got {demand.shape}")
        if np.any(demand < 0) or np.any(demand > MAX_DEMAND_BPS):
            raise ValueError(f"demand_bps must lie in [0, {MAX_DEMAND_BPS:g}] (MAX_DEMAND_BPS)")
        if ue_mask is None:
            active = np.ones(demand.shape)
        else:
            mask = np.asarray(ue_mask)
            ok = mask.shape == (bsz, k) and (
                mask.dtype == bool
                or (mask.dtype.kind in "iuf" and bool(np.all((mask == 0) | (mask == 1))))
            )
            if not ok:
                raise ValueError(
                    f"ue_mask must be None or a bool (or 0/1) array of shape ({bsz}, {k}), got "
                    f"{mask.dtype} {mask.shape}"
                )
            active = np.asarray(mask, float)
        snr_mbs_db, se_mbs, served_mbs = self.mbs_terms(ue_pos, demand)
        # the skylines of each scenario's UEs, (A, K) a scenario, side by side
        extra = []
        if self.map_aware:
            extra = [self.skyline_inputs(ue_pos).transpose(2, 0, 1).reshape(-1, bsz * k)]
        if (m, k) not in self._functions:
            self._functions[(m, k)] = self.casadi_function(m, k)
        batched = self._functions[(m, k)].map(bsz)

        def columns(x: np.ndarray) -> np.ndarray:  # (B, N, 3) -> (3, B N): slot b's N columns
            return x.transpose(2, 0, 1).reshape(3, -1)

        out = batched(
            columns(map_pos),
            columns(ue_pos),
            active.T,
            demand.T,
            snr_mbs_db.T,
            se_mbs.T,
            served_mbs.T,
            s.as_vector(),  # inputs of the unbatched size are shared by every scenario
            1.0,
            *extra,
        )
        return np.asarray(out, float).reshape(bsz)

    # -- CasADi ---------------------------------------------------------------------
    def casadi_function(self, n_maps: int, n_ues: int, *, grouped: bool = False) -> ca.Function:
        """SX function of one slot: the smooth sum-rate (:meth:`sum_rate`) divided by ``norm``.

        ``grouped=True``: each of the K columns stands for a group of co-located
        UEs and ``active`` holds its size (a count, not 0/1): loads, served rates
        and the MBS share scale with it, and the "other UEs on the AP" that
        intra-cell leakage and the shared band see exclude one UE of the group,
        not the whole group. For 0/1 ``active`` both forms agree.

        Inputs: ``P`` (3, M) MAP positions, ``U`` (3, K) UE positions,
        ``active`` (K,) 0/1, ``demand`` (K,) bps, ``snr_mbs_db``, ``se_mbs``,
        ``served_mbs`` (K,) each (from :meth:`mbs_terms`), ``settings`` (3,)
        (:meth:`SurrogateSettings.as_vector`), ``norm`` (1,) a scale in bps
        (the objective should be O(1) for IPOPT); with ``map_aware`` one more, ``skyline``
        (2N + 1, K) (:meth:`skyline_inputs`, transposed). Output: sum-rate / norm.

        >>> import numpy as np
        >>> sur = SurrogateModel()
        >>> f = sur.casadi_function(1, 1)
        >>> u = np.array([[50.0], [50.0], [1.5]])
        >>> snr, se, served = sur.mbs_terms(u.T, 1e9)
        >>> p = np.array([[50.0], [50.0], [30.0]])
        >>> out = f(p, u, 1, 1e9, snr, se, served, np.array([1.5, 1.0, 0.05]), 1e9)
        >>> round(float(out), 3)  # one UE right below the MAP: its whole demand
        1.0
        """
        if not isinstance(grouped, bool):
            raise ValueError(f"grouped={grouped!r} is invalid: must be True or False")
        m = validate("n_maps", n_maps, Integer(1))
        k = validate("n_ues", n_ues, Integer(0))
        check_nlp_terms({"n_maps": m, "n_ues": k})
        sx = ca.SX
        P = sx.sym("P", 3, m)
        U = sx.sym("U", 3, k)
        active = sx.sym("active", k)
        demand = sx.sym("demand", k)
        snr_mbs_db = sx.sym("snr_mbs_db", k)
        se_mbs = sx.sym("se_mbs", k)
        served_mbs = sx.sym("served_mbs", k)
        settings = sx.sym("settings", 3)
        norm = sx.sym("norm", 1)
        w_ap, temp, min_scale = settings[0], settings[1], settings[2]
        ones_k, ones_m = sx.ones(k, 1), sx.ones(1, m)

        def grid(row_p, row_u):  # (K, M): MAP coordinate minus UE coordinate
            return ca.repmat(row_p, k, 1) - ca.repmat(row_u.T, 1, m)

        cx = casadi_ops  # the laws of mapopt.channel, built as SX expressions
        dx, dy, dz = grid(P[0, :], U[0, :]), grid(P[1, :], U[1, :]), grid(P[2, :], U[2, :])
        h2 = dx * dx + dy * dy + _HORIZ_EPS_M2
        elev = channel.elevation_deg(ca.sqrt(h2), dz, xp=cx)
        dist = ca.sqrt(h2 + dz * dz)
        # map_aware: the buildings give p_los, the mixture law below is channel's either way
        skyline = los_map = None
        if self.map_aware:
            skyline = sx.sym("skyline", 2 * MAP_LOS_HARMONICS + 1, k)
            los_map = _map_los_sx(dx, dy, ca.sqrt(h2), elev, skyline)
        if self.tr36777 is None:  # Al-Hourani: FSPL plus the mixed excess loss
            p_los = channel.los_probability(elev, self.a, self.b, xp=cx)
            p_los = p_los if los_map is None else los_map
            fspl = channel.free_space_path_loss_db(dist, self.carrier_hz, xp=cx)
            pl = fspl + channel.los_mixture_db(p_los, self.eta_los, self.eta_nlos, xp=cx)
        else:  # TR 36.777 Annex B, as NetworkModel.map_links: the MAP is the aerial node
            height = ca.repmat(P[2, :], k, 1)
            p_los = channel.aerial_los_probability(ca.sqrt(h2), height, self.tr36777, xp=cx)
            p_los = p_los if los_map is None else los_map
            pl_los, pl_nlos = channel.aerial_path_loss_db(
                dist, height, self.carrier_hz, self.tr36777, xp=cx
            )
            pl = channel.los_mixture_db(p_los, pl_los, pl_nlos, xp=cx)
        # the aperture's indicator (channel.in_aperture) relaxed to a sigmoid of the elevation
        x_ap = (elev - channel.aperture_min_elevation_deg(self.aperture_deg)) / w_ap
        sp = _softplus_ca(x_ap)
        cov = ca.exp(x_ap - sp)
        rx_dbm = self.tx_dbm + self.side_dbi + (self.main_dbi - self.side_dbi) * cov - pl
        snr_db = rx_dbm - self.noise_map_dbm
        rx_mw = ca.exp(rx_dbm * _LN10_OVER_10)

        if self.rule == "coverage_max_snr":
            logit = snr_db / temp + (x_ap - sp)
            logit = logit - ca.repmat(ca.sum2(logit) / m, 1, m)
            ex = ca.exp(logit)
            share = ex / ca.repmat(ca.sum2(ex), 1, m)
            q = 1.0 - ca.exp(-ca.sum2(sp))  # (K, 1)
            w_map = ca.repmat(q * active, 1, m) * share
            w_mbs = (1.0 - q) * active
        else:
            if self.rule == "max_snr":
                pref_map, pref_mbs = snr_db, snr_mbs_db
            else:
                pref_map = 10.0 * ca.log10(self.band_map * _log2_ca(1.0 + 10.0 ** (snr_db / 10)))
                pref_mbs = 10.0 * ca.log10(self.band_mbs * se_mbs)
            logit = ca.horzcat(pref_map, pref_mbs) / temp
            logit = logit - ca.repmat(ca.sum2(logit) / (m + 1), 1, m + 1)
            ex = ca.exp(logit)
            share = ex / ca.repmat(ca.sum2(ex), 1, m + 1)
            w_map = ca.repmat(active, 1, m) * share[:, :m]
            w_mbs = active * share[:, m]
        n_map = ca.sum1(w_map)  # (1, M)
        tx = ones_m if self.idle_interferes else n_map / ca.sqrt(n_map**2 + _TX_EPS**2)
        ratio = self.capacity / (n_map + 1e-9)
        keep = 0.5 * (1.0 + ratio - ca.sqrt((1.0 - ratio) ** 2 + _CAP_EPS**2))
        w_kept = w_map * ca.repmat(keep, k, 1)
        w_mbs = w_mbs + ca.sum2(w_map - w_kept)
        w_map = w_kept
        n_map = ca.sum1(w_map)
        n_mbs = ca.sum1(w_mbs)
        power = rx_mw * ca.repmat(tx, k, 1)
        inter = ca.repmat(ca.sum2(power), 1, m) - power
        # the other UEs on the AP: a group's members see each other, not themselves
        own = w_map / ca.repmat(ca.fmax(active, 1.0), 1, m) if grouped else w_map
        others = ca.repmat(n_map, k, 1) - own
        noise = 10.0 ** (self.noise_map_dbm / 10.0)
        if self.shared:
            sinr = rx_mw / (inter + noise)
            band = self.band_map / (1.0 + others)
        else:
            sinr = rx_mw / (inter + self.xi * others * rx_mw + noise)
            band = self.band_map
        if self.mbs_shared:
            # min(D, R_mbs): exact; its kink is rarely active, the 10 MHz MBS rate
            # being far below a 1 Gbps demand
            own_mbs = w_mbs / ca.fmax(active, 1.0) if grouped else w_mbs
            mbs_served = ca.fmin(demand, self.band_mbs * se_mbs / (1.0 + n_mbs * ones_k - own_mbs))
        else:
            mbs_served = served_mbs
        dem = ca.repmat(demand, 1, m)
        if self.fading:
            served = 0
            for x, w in zip(_GL_X, _GL_W, strict=True):
                gam = 2.0 ** (dem * ((1.0 + x) / 2.0) / band) - 1.0
                served = served + (w / 2.0) * ca.exp(-gam / sinr)
            served = dem * served
        else:
            rate = band * _log2_ca(1.0 + sinr)
            scale = min_scale * self.demand_mean
            served = dem - scale * _softplus_ca((dem - rate) / scale)
        total = ca.sum1(ca.sum2(w_map * served) + w_mbs * mbs_served)
        inputs = [P, U, active, demand, snr_mbs_db, se_mbs, served_mbs, settings, norm]
        names = ["P", "U", "active", "demand", "snr_mbs_db", "se_mbs", "served_mbs"]
        names += ["settings", "norm"]
        if self.map_aware:
            inputs.append(skyline)
            names.append("skyline")
        return ca.Function("surrogate_sum_rate", inputs, [total / norm], names, ["rate"])


__all__ = [
    "MAP_LOS_AZIMUTHS",
    "MAP_LOS_AZIMUTH_WIDTH_DEG",
    "MAP_LOS_ELEVATION_WIDTH_DEG",
    "MAP_LOS_HARMONICS",
    "SurrogateModel",
    "SurrogateSettings",
]
