"""Frozen, validated configuration of the scenario and the network model.

``ScenarioConfig()`` is the paper's scenario (Table I and Section IV). Every
value the paper leaves open is a field here, with its default and the reason
for it in ``docs/model.md``. Variants are made with :func:`dataclasses.replace`
or, for nested fields, :meth:`ScenarioConfig.replace` with dotted names::

    >>> from mapopt import ScenarioConfig
    >>> cfg = ScenarioConfig().replace(**{"mobility.ue_speed_mps": 0.8, "n_maps": 4})
    >>> cfg.n_maps, cfg.mobility.ue_speed_mps
    (4, 0.8)

Construction validates every field against its section's table of constraints
(``_parameter_constraints``, see :mod:`mapopt.validation`), stores it as a plain
Python value (numpy scalars and lists are accepted), and raises ``ValueError``
naming the field, the value and what is allowed. Values that would make a later
step impossible (a Poisson mean numpy cannot draw, a zone lattice too large to
allocate) are refused here, not at the first step.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mapopt.city import CITY_ENVIRONMENTS, scenario_city
from mapopt.validation import (
    MAX_COORDINATE_M,
    MAX_DEMAND_BPS,
    Boolean,
    InstanceOf,
    Integer,
    Optional,
    Options,
    Real,
    Validated,
    Vector,
    invalid,
    validate,
)

# Al-Hourani, Kandeepan, Lardner, IEEE WCL 2014, Table I: S-curve parameters
# (a, b) of the LoS probability (elevation in degrees) and the mean excess
# losses (eta_LoS, eta_NLoS) in dB, for four environments.
ENVIRONMENT_PRESETS: dict[str, dict[str, float]] = {
    "suburban": {"los_a": 4.88, "los_b": 0.43, "eta_los_db": 0.1, "eta_nlos_db": 21.0},
    "urban": {"los_a": 9.61, "los_b": 0.16, "eta_los_db": 1.0, "eta_nlos_db": 20.0},
    "dense_urban": {"los_a": 12.08, "los_b": 0.11, "eta_los_db": 1.6, "eta_nlos_db": 23.0},
    "highrise": {"los_a": 27.23, "los_b": 0.08, "eta_los_db": 2.3, "eta_nlos_db": 34.0},
}

ASSOCIATION_RULES = ("coverage_max_snr", "max_snr", "max_rate")
BANDWIDTH_MODES = ("full", "shared")
LOS_MODES = ("mean", "random", "geometry")
SHADOWING_MODES = ("elevation", "constant", "none")
G2G_LOS_MODELS = ("3gpp_umi", "los", "nlos")
MOBILITY_MODELS = ("static", "group_random_waypoint")
CLUSTER_SPLITS = ("even", "random")
DEMAND_DISTRIBUTIONS = ("poisson", "constant")
DELTA_MODES = ("gompertz", "step", "none")
RATE_NORMALISATIONS = ("total_demand", "fixed")
TARGET_REFRESHES = ("warm", "full")
SHADOWING_CORRELATIONS = ("independent", "distance", "field")
AIR_TO_GROUND_MODELS = ("al_hourani", "tr36777_uma_av", "tr36777_umi_av")
#: Lowest aerial-node height of the TR 36.777 Annex B aerial models (Tables B-1 to B-3:
#: 22.5 m < h <= 300 m); below it the TR hands over to TR 38.901's terrestrial models.
TR36777_MIN_HEIGHT_M = 22.5
#: Highest aerial-node height of the TR 36.777 Annex B aerial models.
TR36777_MAX_HEIGHT_M = 300.0
CITY_MODELS = ("none", "generated", "footprints")
#: Names accepted by :meth:`ScenarioConfig.preset`.
PRESETS = ("paper", "realistic", "city")


# Every reset deploys the MAPs on the zone's step_m lattice (kinematics.lattice_axes), which
# allocates span / step_m + 1 nodes per axis: 8 MB at this bound, and far beyond it memory
# runs out before the first step (and a step vanishes in the rounding of the coordinates).
MAX_LATTICE_STEPS = 10**6
# Generator.poisson raises "lam value too large" above C long max - 10 sqrt(C long max), the
# bound numpy computes; scenario.draw_demands calls it with demand_mean_bps / demand_unit_bps.
_C_LONG_MAX = float(np.iinfo("l").max)
POISSON_LAM_MAX = float(_C_LONG_MAX - np.sqrt(_C_LONG_MAX) * 10)
#: Largest count of things a scenario holds (MAPs, UEs, clusters, capacity, neighbours,
#: k-means restarts and iterations): a million drones, or users in one cell, is far beyond
#: any deployment, and every array stays far inside numpy's index range (a count of 10**30
#: reached numpy's "maximum allowed dimension exceeded"); whether the arrays of a count
#: below it fit in memory is checked where they are made (VectorEnv, rollout).
MAX_COUNT = 10**6
#: Largest count of slots (episode length, pauses, refresh periods): 10**12 slots of 1 s
#: are 31 700 years; slot counters are int64 and the count stays exact in a float (a
#: Python int beyond int64 made numpy's slot arithmetic raise OverflowError).
MAX_SLOTS = 10**12
#: Carrier frequencies, Hz: 1 MHz to 1 THz, every radio band. The laws are fitted between
#: 0.5 and 100 GHz; outside this range the free-space term goes so negative (1e-150 Hz:
#: -3000 dB) that received powers overflow and the sum-rate becomes NaN.
CARRIER_RANGE_HZ = (1e6, 1e12)
#: Bandwidths, Hz: 1 Hz to 1 THz. Beyond, the noise power is so large (or so small) that
#: log2(1 + SNR) rounds to 0 (1e30 Hz gave a sum-rate of 0 where ~1.8e11 bit/s is right)
#: or the SNR overflows.
BANDWIDTH_RANGE_HZ = (1.0, 1e12)
#: Slot durations, s: 1 ms to about 11.6 days. Speeds are displacement / duration; at the
#: shortest slot any displacement inside the coordinate bound stays below
#: ``mapopt.energy.MAX_SPEED_MPS``, so a scenario's propulsion energy is finite.
SLOT_DURATION_RANGE_S = (1e-3, 1e6)

_POSITIVE = Real(0, None, closed="neither")
_NON_NEGATIVE = Real(0, None)
_COUNT = Integer(1, MAX_COUNT)
_SLOTS = Integer(1, MAX_SLOTS)
_CARRIER = Real(*CARRIER_RANGE_HZ)
_BANDWIDTH = Real(*BANDWIDTH_RANGE_HZ)
# A length or coordinate of the geometry: within the API's bound on positions, so that
# every position a scenario makes is one that evaluate_snapshot and the planners accept.
_COORDINATE = Real(-MAX_COORDINATE_M, MAX_COORDINATE_M)
# A demand: positive and at most the API's bound, so that K(t) times it stays finite.
_DEMAND = Real(0, MAX_DEMAND_BPS, closed="right")


class _Section(Validated):
    """A config section: the class's constraint table is checked on construction."""

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (JSON-serialisable) of every field."""
        return dataclasses.asdict(self)  # type: ignore[call-overload]


@dataclass(frozen=True)
class MBSConfig(_Section):
    """The sub-6 GHz macro base station and its ground-to-ground link (Table I, MBS column)."""

    carrier_hz: float = 2e9
    """Carrier frequency f_c (Table I)."""
    bandwidth_hz: float = 10e6
    """System bandwidth B (Table I)."""
    tx_power_dbm: float = 43.0
    """Transmit power; not in the paper (assumption: a 10 MHz macro cell, 43 dBm)."""
    antenna_gain_dbi: float = 17.0
    """Antenna gain (Table I). The 180 deg aperture covers every ground UE."""
    height_m: float = 25.0
    """Mast height; not in the paper (assumption: a typical urban macro mast)."""
    position_xy_m: tuple[float, float] | None = None
    """Horizontal position; None puts the MBS at the centre of the area."""
    los_alpha: float = 2.0
    """ABG distance exponent alpha, LoS row (Table I; Sun et al. 2016 UMi)."""
    los_beta_db: float = 31.4
    """ABG offset beta in dB, LoS row (Table I)."""
    los_gamma: float = 2.1
    """ABG frequency exponent gamma (eta in the paper), LoS row (Table I)."""
    nlos_alpha: float = 3.5
    """ABG distance exponent alpha, NLoS row (Table I)."""
    nlos_beta_db: float = 24.4
    """ABG offset beta in dB, NLoS row (Table I)."""
    nlos_gamma: float = 1.9
    """ABG frequency exponent gamma, NLoS row (Table I)."""
    los_probability_model: str = "3gpp_umi"
    """LoS probability of the ground link: ``3gpp_umi`` (TR 38.901 UMi street
    canyon), or ``los`` / ``nlos`` to force one row. The paper gives none."""
    shadowing_std_db: float = math.sqrt(3.0)
    """Log-normal shadowing standard deviation. Table I gives a 'variance' of
    3 dB; read as sigma^2 = 3 dB^2, so sigma = sqrt(3) dB."""
    shadowing_decorrelation_m: float = 13.0
    """d_corr of the MBS links' shadowing in ``link.shadowing_correlation='distance'``
    (rho = exp(-delta_d / d_corr) per slot) and ``'field'`` (the field's correlation
    length). 13 m: TR 38.901 Table 7.5-6, UMi street canyon, SF correlation distance,
    NLoS (the UMi law of ``los_probability_model``;
    most MBS links of the area are NLoS)."""
    bandwidth_mode: str | None = None
    """How the MBS band is used: ``full`` (every MBS link gets the whole band B),
    ``shared`` (B split equally among the UEs the MBS serves), or None to follow
    ``link.bandwidth_mode`` (the paper's single choice for both tiers)."""

    _parameter_constraints = {
        "carrier_hz": _CARRIER,
        "bandwidth_hz": _BANDWIDTH,
        "tx_power_dbm": Real(-50, 90),
        "antenna_gain_dbi": Real(-50, 60),
        "height_m": Real(0, 1000),
        "position_xy_m": Optional(Vector(2, _COORDINATE)),
        "los_alpha": Real(0, 10),
        "los_beta_db": Real(-100, 200),
        "los_gamma": Real(0, 10),
        "nlos_alpha": Real(0, 10),
        "nlos_beta_db": Real(-100, 200),
        "nlos_gamma": Real(0, 10),
        "los_probability_model": Options(G2G_LOS_MODELS),
        "shadowing_std_db": Real(0, 30),
        "shadowing_decorrelation_m": Real(0, MAX_COORDINATE_M, closed="right"),
        "bandwidth_mode": Optional(Options(BANDWIDTH_MODES)),
    }


@dataclass(frozen=True)
class MAPRadioConfig(_Section):
    """The mmWave MAPs and their air-to-ground link (Table I, MAP column)."""

    carrier_hz: float = 28e9
    """Carrier frequency f_c (Table I)."""
    bandwidth_hz: float = 500e6
    """System bandwidth B (Table I)."""
    tx_power_dbm: float = 30.0
    """Transmit power; not in the paper (assumption: a small mmWave cell, 30 dBm)."""
    aperture_deg: float = 90.0
    """Full antenna aperture angle vartheta, a cone around nadir (Table I)."""
    mainlobe_gain_dbi: float | None = None
    """Gain inside the aperture; None derives the ideal-cone gain
    2 / (1 - cos(aperture/2)) (8.3 dBi at 90 deg)."""
    sidelobe_gain_dbi: float = -10.0
    """Gain outside the aperture (assumption; seen only by interfered UEs)."""
    air_to_ground_model: str = "al_hourani"
    """Law of the MAP links' LoS probability, path loss and shadowing sigma:
    ``al_hourani`` (the paper: Al-Hourani 2014 S-curve, FSPL plus mean excess loss,
    the elevation law of ``shadowing_mode``), or the aerial models of 3GPP TR 36.777
    Annex B, ``tr36777_uma_av`` / ``tr36777_umi_av`` (LoS probability Table B-1, path
    loss Table B-2, height-dependent shadowing sigma Table B-3, the MAP as the aerial
    node; ``min_altitude_m`` must then exceed 22.5 m, see docs/model.md, Sec. 20.3)."""
    environment: str = "urban"
    """Al-Hourani 2014 environment preset for (a, b, eta_LoS, eta_NLoS)."""
    los_a: float | None = None
    """S-curve parameter a; None takes it from ``environment``."""
    los_b: float | None = None
    """S-curve parameter b (per degree); None takes it from ``environment``."""
    eta_los_db: float | None = None
    """Mean excess loss in LoS; None takes it from ``environment``."""
    eta_nlos_db: float | None = None
    """Mean excess loss in NLoS; None takes it from ``environment``."""
    shadowing_mode: str = "elevation"
    """``elevation``: the air-to-ground model's own sigma law, for ``al_hourani``
    sigma_l(theta) = alpha_l exp(-beta_l theta) with Table I's pairs, for the TR 36.777
    models the height law of Table B-3; ``constant``: ``constant_shadowing_std_db``;
    ``none``."""
    shadow_los_alpha_db: float = 10.37
    """alpha of the LoS shadowing law (Table I, MAP LoS row)."""
    shadow_los_beta_per_deg: float = 0.05
    """beta of the LoS shadowing law (Table I, MAP LoS row)."""
    shadow_nlos_alpha_db: float = 35.85
    """alpha of the NLoS shadowing law (Table I, MAP NLoS row)."""
    shadow_nlos_beta_per_deg: float = 0.04
    """beta of the NLoS shadowing law (Table I, MAP NLoS row)."""
    constant_shadowing_std_db: float = math.sqrt(12.0)
    """Shadowing sigma in ``constant`` mode: Table I's 'variance 12 dB' read as
    sigma^2 = 12 dB^2."""
    capacity_ues: int = 10
    """P of constraint C3: most UEs one MAP serves at once (assumption)."""
    shadowing_decorrelation_m: float = 10.0
    """d_corr of the MAP links' shadowing in ``link.shadowing_correlation='distance'``
    (rho = exp(-delta_d / d_corr) per slot) and ``'field'`` (the field's correlation
    length). 10 m: TR 38.901 Table 7.5-6, UMi street canyon, SF correlation distance,
    LoS (the MAP links are mostly LoS)."""

    _parameter_constraints = {
        "carrier_hz": _CARRIER,
        "bandwidth_hz": _BANDWIDTH,
        "tx_power_dbm": Real(-50, 90),
        # a cone narrower than 0.1 deg is no antenna (its ideal gain, 67 dBi, is beyond
        # any); at 1e-12 deg the gain's 1 - cos(aperture / 2) is 0 (ZeroDivisionError)
        "aperture_deg": Real(0.1, 180, closed="left"),
        "mainlobe_gain_dbi": Optional(Real(-50, 60)),
        "sidelobe_gain_dbi": Real(-100, 60),
        "environment": Options(tuple(ENVIRONMENT_PRESETS)),
        # Al-Hourani's fits have a in 4.9..27.2 and b in 0.08..0.43 per degree; beyond
        # a = 100 or b = 2 exp(-b (theta - a)) overflows inside the elevation range
        "los_a": Optional(Real(0, 100, closed="right")),
        "los_b": Optional(Real(0, 2, closed="right")),
        "eta_los_db": Optional(Real(0, 100)),
        "eta_nlos_db": Optional(Real(0, 100)),
        "shadowing_mode": Options(SHADOWING_MODES),
        "shadow_los_alpha_db": Real(0, 60),
        "shadow_los_beta_per_deg": Real(0, 10),
        "shadow_nlos_alpha_db": Real(0, 60),
        "shadow_nlos_beta_per_deg": Real(0, 10),
        "constant_shadowing_std_db": Real(0, 60),
        "capacity_ues": _COUNT,
        "shadowing_decorrelation_m": Real(0, MAX_COORDINATE_M, closed="right"),
        "air_to_ground_model": Options(AIR_TO_GROUND_MODELS),
    }

    def s_curve(self) -> tuple[float, float, float, float]:
        """(a, b, eta_LoS dB, eta_NLoS dB), explicit values overriding the preset."""
        preset = ENVIRONMENT_PRESETS[self.environment]
        a = preset["los_a"] if self.los_a is None else self.los_a
        b = preset["los_b"] if self.los_b is None else self.los_b
        el = preset["eta_los_db"] if self.eta_los_db is None else self.eta_los_db
        en = preset["eta_nlos_db"] if self.eta_nlos_db is None else self.eta_nlos_db
        return float(a), float(b), float(el), float(en)

    def mainlobe_gain(self) -> float:
        """Main-lobe gain in dBi (explicit, or the ideal cone of the aperture)."""
        if self.mainlobe_gain_dbi is not None:
            return float(self.mainlobe_gain_dbi)
        half = math.radians(self.aperture_deg / 2.0)
        return 10.0 * math.log10(2.0 / (1.0 - math.cos(half)))


@dataclass(frozen=True)
class LinkConfig(_Section):
    """Receiver, fading, association, interference and rate model (Section II)."""

    noise_psd_dbm_per_hz: float = -174.0
    """Thermal noise N0 (Table I)."""
    noise_figure_db: float = 9.0
    """UE receiver noise figure; not in the paper (assumption)."""
    ue_height_m: float = 1.5
    """UE antenna height; not in the paper (assumption)."""
    nakagami_m: float = 1.0
    """Nakagami-m fading on every link (Section IV); m = 1 is Rayleigh."""
    fading: bool = True
    """Draw small-scale fading when a generator is given."""
    los_mode: str = "mean"
    """``mean``: the paper's Eq. (2), PL = p PL_LoS + (1 - p) PL_NLoS with a
    shadowing draw per state; ``random``: a Bernoulli(p) LoS state per link;
    ``geometry``: each MAP link is LoS exactly when its segment clears every building of
    the city (``city.model``, required; ``mapopt.city.los_mask``), and takes the LoS or
    the NLoS excess loss and shadowing sigma of ``map_radio.air_to_ground_model``. The
    MBS links keep the ``mean`` mixture of their ground law in ``geometry``."""
    association_rule: str = "coverage_max_snr"
    """``coverage_max_snr``: a UE inside some MAP's aperture joins the max-SNR
    MAP with room, else the MBS (recommended); ``max_snr``: literal cross-tier
    max-SNR; ``max_rate``: cross-tier max Shannon rate. All respect C3."""
    association_uses_fading: bool = False
    """Associate on instantaneous SNR (True) or on large-scale SNR without
    fast fading (False: reference signals average the fading out)."""
    bandwidth_mode: str = "full"
    """``full``: every link gets the whole band B (the paper's R = B log2(1+SINR));
    ``shared``: an AP splits its band equally among its UEs."""
    intra_cell_interference_factor: float = 0.0
    """Leakage xi of an AP's other concurrent streams into a UE's signal in
    ``full`` mode: I_intra = xi (n_i - 1) S. 0 means orthogonal streams."""
    interference_from_idle_maps: bool = False
    """Whether a MAP serving no UE still transmits (and interferes)."""
    min_distance_m: float = 1.0
    """Distances are floored here so that path-loss laws stay finite (d >= 1 m)."""
    shadowing_correlation: str = "independent"
    """``independent``: a fresh shadowing draw per slot and link (the paper);
    ``distance``: each link's standardised shadowing follows the AR(1)
    s' = rho s + sqrt(1 - rho^2) n, rho = exp(-delta_d / d_corr), with delta_d the sum of
    the distances its two ends moved in the slot and d_corr the tier's
    ``shadowing_decorrelation_m`` (Gudmundson 1991; TR 38.901 Sec. 7.6.3): each link's
    memory of its own path, not a field over positions (two MAPs at one point see
    independent values); ``field``: a Gaussian random field over the link's two end
    positions, covariance exp(-|da| / d_corr) exp(-|du| / d_corr), one realisation per
    episode (``mapopt.network.SpatialShadowingField``): the same point, the same value."""
    shadowing_field_features: int = 64
    """Random Fourier features N of each tier's field in ``shadowing_correlation='field'``:
    the cost grows as N per link, the marginal's distance from normal as 1 / N (excess
    kurtosis -1.5 / N)."""

    _parameter_constraints = {
        "noise_psd_dbm_per_hz": Real(-250, 0),
        "noise_figure_db": Real(0, 30),
        "ue_height_m": Real(0, 50),
        "nakagami_m": Real(0.5, 100),
        "fading": Boolean(),
        "los_mode": Options(LOS_MODES),
        "association_rule": Options(ASSOCIATION_RULES),
        "association_uses_fading": Boolean(),
        "bandwidth_mode": Options(BANDWIDTH_MODES),
        "intra_cell_interference_factor": Real(0, 1),
        "interference_from_idle_maps": Boolean(),
        "min_distance_m": Real(0, 100, closed="right"),
        "shadowing_correlation": Options(SHADOWING_CORRELATIONS),
        "shadowing_field_features": Integer(1, 1 << 16),
    }


@dataclass(frozen=True)
class TrafficConfig(_Section):
    """Per-UE demand D_j(t), drawn afresh every slot (Section IV)."""

    demand_mean_bps: float = 1e9
    """Mean demand per UE per slot: Poisson 'k = 1000 Mbps' (Section IV); at most
    ``mapopt.validation.MAX_DEMAND_BPS`` (1e15 bit/s)."""
    demand_unit_bps: float = 1e6
    """The Poisson count is in these units (1 Mbps): D = unit * Poisson(mean/unit)."""
    distribution: str = "poisson"
    """``poisson`` (the paper) or ``constant`` (D = mean, for tests)."""

    _parameter_constraints = {
        "demand_mean_bps": _DEMAND,
        "demand_unit_bps": _DEMAND,
        "distribution": Options(DEMAND_DISTRIBUTIONS),
    }

    def _check(self) -> None:
        if self.distribution == "poisson":
            if not self.demand_mean_bps / self.demand_unit_bps <= POISSON_LAM_MAX:
                raise invalid(
                    "demand_mean_bps",
                    self.demand_mean_bps,
                    f"<= demand_unit_bps * {POISSON_LAM_MAX} (numpy's largest Poisson mean)",
                )


@dataclass(frozen=True)
class MobilityConfig(_Section):
    """UE deployment and motion (Section IV)."""

    model: str = "static"
    """``static`` (training, Algorithm 1) or ``group_random_waypoint``: cluster
    centres follow random waypoint, their UEs keep their offsets (testing)."""
    ue_speed_mps: float = 0.8
    """Speed of the cluster centres in ``group_random_waypoint`` (Section IV)."""
    pause_slots: int = 0
    """Slots a cluster centre waits at each waypoint (assumption: none)."""
    cluster_split: str = "even"
    """How the K UEs share the clusters: ``even`` (as equal as possible) or
    ``random`` (each UE picks a cluster uniformly)."""
    join_probability: float = 0.0
    """Per slot and per vacant UE slot, chance a UE joins (K(t) varies)."""
    leave_probability: float = 0.0
    """Per slot and per active UE, chance it leaves."""
    max_ues: int | None = None
    """Room for UEs when K(t) varies; None means n_ues (no joins beyond K)."""

    _parameter_constraints = {
        "model": Options(MOBILITY_MODELS),
        "ue_speed_mps": Real(0, 100),
        "pause_slots": Integer(0, MAX_SLOTS),
        "cluster_split": Options(CLUSTER_SPLITS),
        "join_probability": Real(0, 1),
        "leave_probability": Real(0, 1),
        "max_ues": Optional(_COUNT),
    }


@dataclass(frozen=True)
class ObservationConfig(_Section):
    """What each agent observes (Section III-B, Section IV)."""

    max_neighbour_ues: int = 15
    """Largest UE neighbourhood N_i^(UE): the nearest UEs (Section IV)."""
    max_neighbour_maps: int = 3
    """Largest MAP neighbourhood N_i^(MAP): the nearest other MAPs (Section IV)."""
    sensing_range_m: float = math.inf
    """Neighbours farther than this are masked out (the paper sets no range)."""

    _parameter_constraints = {
        "max_neighbour_ues": Integer(0, MAX_COUNT),
        "max_neighbour_maps": Integer(0, MAX_COUNT),
        "sensing_range_m": Real(0, None, closed="neither", allow_inf=True),
    }


@dataclass(frozen=True)
class RewardConfig(_Section):
    """The training reward, Eq. (reward) and Remark 1."""

    d0_m: float = 10.0
    """Reference distance d_0 to the assigned centroid (not in the paper; two steps)."""
    delta_mode: str = "gompertz"
    """``gompertz`` (Remark 1), ``step`` (delta = 1(d <= d_0), Eq. reward) or ``none``: no
    distance shaping, delta = 1 and no d_0 term, so r_i = R(t) / R_scale, the P1 objective
    alone (not in the paper; the shaping ties a MAP to its clustering target)."""
    gompertz_drop: float = 0.9
    """c in delta = 1 - c exp(-exp(-s (d - d_0))) (Remark 1: 0.9)."""
    gompertz_slope_per_m: float = 0.06
    """s in the Gompertz step, per metre (Remark 1: 0.06)."""
    max_distance_m: float | None = None
    """Normaliser of d_i and d_0; None uses the diagonal of the operating zone."""
    rate_normalisation: str = "total_demand"
    """``total_demand``: R(t) / (K(t) mean demand), its average scale under full
    service; ``fixed``: R(t) / ``rate_scale_bps``."""
    rate_scale_bps: float = 25e9
    """Divisor of R(t) in ``fixed`` normalisation."""
    target_update_period_slots: int = 1
    """Re-cluster the UEs for the centroid targets every this many slots
    (only when UEs move; static UEs are clustered once per episode)."""
    kmeans_restarts: int = 10
    """k-means++ restarts of the batched KMeans (10, as scikit-learn's n_init)."""
    kmeans_restart_budget_pairs: int | None = 50_000
    """Caps the restarts of a full clustering at this many UE-centroid pairs per
    scenario, ``budget // (K C)`` restarts (at least 1): 10 up to K C = 5 000
    (the paper's 75, (6, 100)'s 600), 2 at (20, 1000). None: no cap."""
    target_refresh: str = "warm"
    """How moving UEs' targets are refreshed: ``full`` re-clusters every slot
    (k-means++ restarts); ``warm`` runs Lloyd iterations from the previous
    centroids and re-clusters fully only when a UE joined or left, a cluster
    emptied, or the full-refresh period came (docs/model.md)."""
    target_warm_iterations: int = 10
    """Most Lloyd iterations of a ``warm`` refresh."""
    target_full_refresh_period_slots: int | None = 10
    """``warm``: re-cluster fully also every this many slots, so that the targets
    leave a local optimum of Lloyd (clusters that crossed); None: only when needed."""

    _parameter_constraints = {
        "d0_m": Real(0, MAX_COORDINATE_M),
        "delta_mode": Options(DELTA_MODES),
        "gompertz_drop": Real(0, 1),
        "gompertz_slope_per_m": _POSITIVE,
        # normalisers: distances are at most a few MAX_COORDINATE_M and rates at most
        # MAX_COUNT * MAX_DEMAND_BPS, so the normalised values stay finite (a normaliser
        # of 5e-324 gave an infinite reward)
        "max_distance_m": Optional(Real(1e-3, 10 * MAX_COORDINATE_M)),
        "rate_normalisation": Options(RATE_NORMALISATIONS),
        "rate_scale_bps": Real(1.0, None),
        "target_update_period_slots": _SLOTS,
        "kmeans_restarts": _COUNT,
        "kmeans_restart_budget_pairs": Optional(Integer(1, MAX_COUNT**2)),
        "target_refresh": Options(TARGET_REFRESHES),
        "target_warm_iterations": _COUNT,
        "target_full_refresh_period_slots": Optional(_SLOTS),
    }


@dataclass(frozen=True)
class CityConfig(_Section):
    """The buildings of the area (issue 26, ``docs/city.md``): none unless configured.

    With a city, UEs are deployed and walk in its streets only and MAPs keep out of its
    buildings (a move into one is held, a violation as under C4/C5); with
    ``link.los_mode='geometry'`` it also decides each MAP link's LoS state.
    """

    model: str = "none"
    """``none``: open ground, the paper; ``generated``: ITU-R P.1410's standard city of
    ``environment`` (``mapopt.city.generate_city``: square buildings on a lattice,
    Rayleigh heights); ``footprints``: the GeoJSON of ``footprints_path``
    (``mapopt.city.read_footprints``)."""
    environment: str | None = None
    """ITU-R P.1410 environment of a generated city, one of
    ``mapopt.city.CITY_ENVIRONMENTS`` (its alpha, beta, gamma); None takes
    ``map_radio.environment``, so that the buildings and the LoS / NLoS excess losses
    describe one kind of place."""
    seed: int = 0
    """Seed of a generated city's building heights. The city's own, apart from the run
    seed: every run of a study flies over the same district, as over the same area (vary
    it to average over cities)."""
    footprints_path: str | None = None
    """GeoJSON FeatureCollection of building footprints for ``model='footprints'``:
    Polygons in metres in the area's frame ``[0, area_size_m]^2``, a ``height_m``
    property each; a relative path is read from the working directory."""

    _parameter_constraints = {
        "model": Options(CITY_MODELS),
        "environment": Optional(Options(tuple(CITY_ENVIRONMENTS))),
        "seed": Integer(0, None),
        "footprints_path": Optional(InstanceOf(str, "a path (a string)")),
    }

    def _check(self) -> None:
        if self.model == "footprints" and self.footprints_path is None:
            raise invalid("footprints_path", None, "a GeoJSON path with model='footprints'")
        if self.model != "footprints" and self.footprints_path is not None:
            raise invalid(
                "footprints_path",
                self.footprints_path,
                f"None with model={self.model!r} (only model='footprints' reads it)",
            )


_SECTIONS: dict[str, type[_Section]] = {
    "mbs": MBSConfig,
    "map_radio": MAPRadioConfig,
    "link": LinkConfig,
    "traffic": TrafficConfig,
    "mobility": MobilityConfig,
    "observation": ObservationConfig,
    "reward": RewardConfig,
    "city": CityConfig,
}
"""The nested sections of :class:`ScenarioConfig`, by field name."""


@dataclass(frozen=True)
class ScenarioConfig(_Section):
    """The whole scenario: geometry, kinematics and every model setting.

    The defaults are the paper's training scenario (Section IV): M = 3 MAPs,
    K = 25 static UEs in M clusters of radius 25 m in a 200 m x 200 m area,
    5 m steps, episodes of 300 slots.

    >>> cfg = ScenarioConfig()
    >>> cfg.n_maps, cfg.n_ues, cfg.area_size_m
    (3, 25, 200.0)
    >>> ScenarioConfig(n_maps=0)
    Traceback (most recent call last):
    ...
    ValueError: n_maps=0 is invalid: must be an integer in [1, 1000000]
    """

    n_maps: int = 3
    """M, the number of MAPs (Section IV)."""
    n_ues: int = 25
    """K, the number of UEs at the start of an episode (Section IV)."""
    n_clusters: int | None = None
    """Number of UE clusters; None means M (Section IV)."""
    cluster_radius_m: float = 25.0
    """Radius of each UE cluster (Section IV)."""
    area_size_m: float = 200.0
    """Side of the square area [0, W] x [0, W] (Section IV); at most
    ``mapopt.validation.MAX_COORDINATE_M`` (1e6 m), the API's bound on coordinates."""
    min_altitude_m: float = 10.0
    """Lowest MAP altitude of the operating zone (C4; assumption)."""
    max_altitude_m: float = 120.0
    """Highest MAP altitude of the operating zone (C4; assumption: drone rules)."""
    step_m: float = 5.0
    """Delta l of C5: the move per slot (Section IV)."""
    slot_duration_s: float = 1.0
    """Length of a slot (not in the paper: 5 m steps and 0.8 m/s UEs suggest 1 s)."""
    episode_length_slots: int = 300
    """T_e, slots per episode (Section IV)."""
    mbs: MBSConfig = field(default_factory=MBSConfig)
    """Macro base station."""
    map_radio: MAPRadioConfig = field(default_factory=MAPRadioConfig)
    """MAP radios."""
    link: LinkConfig = field(default_factory=LinkConfig)
    """Receiver, fading, association and rate model."""
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    """UE demand."""
    mobility: MobilityConfig = field(default_factory=MobilityConfig)
    """UE deployment and motion."""
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    """Agent observations."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Training reward."""
    city: CityConfig = field(default_factory=CityConfig)
    """Buildings of the area (none by default: the paper's open ground)."""

    _parameter_constraints = {
        # the sections first: the checks across fields below read them
        **{name: InstanceOf(cls) for name, cls in _SECTIONS.items()},
        "n_maps": _COUNT,
        "n_ues": Integer(0, MAX_COUNT),
        "n_clusters": Optional(_COUNT),
        "cluster_radius_m": _NON_NEGATIVE,
        "area_size_m": Real(0, MAX_COORDINATE_M, closed="right"),
        "min_altitude_m": Real(0, MAX_COORDINATE_M),
        "max_altitude_m": Real(0, MAX_COORDINATE_M),
        "step_m": Real(0, MAX_COORDINATE_M, closed="right"),
        "slot_duration_s": Real(*SLOT_DURATION_RANGE_S),
        "episode_length_slots": _SLOTS,
    }

    def _check(self) -> None:
        if self.max_altitude_m < self.min_altitude_m:
            raise invalid(
                "max_altitude_m", self.max_altitude_m, f">= min_altitude_m={self.min_altitude_m}"
            )
        if self.min_altitude_m <= self.link.ue_height_m:
            raise invalid(
                "min_altitude_m",
                self.min_altitude_m,
                f"> link.ue_height_m={self.link.ue_height_m} (MAPs fly above the UEs)",
            )
        if 2 * self.cluster_radius_m >= self.area_size_m:
            raise invalid(
                "cluster_radius_m",
                self.cluster_radius_m,
                f"< area_size_m / 2 = {self.area_size_m / 2}",
            )
        most = MAX_LATTICE_STEPS * self.step_m
        if self.area_size_m > most:
            raise invalid(
                "area_size_m",
                self.area_size_m,
                f"<= {MAX_LATTICE_STEPS} steps of step_m={self.step_m}, i.e. <= {most:g} "
                "(the MAPs are deployed on the zone's step lattice)",
            )
        if self.max_altitude_m - self.min_altitude_m > most:
            raise invalid(
                "max_altitude_m",
                self.max_altitude_m,
                f"<= min_altitude_m + {MAX_LATTICE_STEPS} steps of step_m={self.step_m}, "
                f"i.e. <= {self.min_altitude_m + most:g} (the zone's step lattice)",
            )
        if self.mobility.max_ues is not None and self.mobility.max_ues < self.n_ues:
            raise invalid("mobility.max_ues", self.mobility.max_ues, f">= n_ues={self.n_ues}")
        model = self.map_radio.air_to_ground_model
        if model != "al_hourani":
            if not self.min_altitude_m > TR36777_MIN_HEIGHT_M:
                raise invalid(
                    "min_altitude_m",
                    self.min_altitude_m,
                    f"> {TR36777_MIN_HEIGHT_M} with map_radio.air_to_ground_model={model!r} "
                    "(TR 36.777 Annex B aerial models hold for 22.5 m < h <= 300 m)",
                )
            if self.max_altitude_m > TR36777_MAX_HEIGHT_M:
                raise invalid(
                    "max_altitude_m",
                    self.max_altitude_m,
                    f"<= {TR36777_MAX_HEIGHT_M} with map_radio.air_to_ground_model={model!r} "
                    "(TR 36.777 Annex B aerial models hold for 22.5 m < h <= 300 m)",
                )

        if self.link.los_mode == "geometry" and self.city.model == "none":
            raise invalid(
                "link.los_mode",
                "geometry",
                "'mean' or 'random' with city.model='none' (the geometry needs a city)",
            )
        # builds the city once (cached) and refuses one whose streets leave no room
        scenario_city(self)

    # -- named presets -------------------------------------------------------
    @classmethod
    def preset(cls, name: str) -> ScenarioConfig:
        """The named scenario: one of :data:`PRESETS`.

        ``paper`` is ``ScenarioConfig()``, the paper's scenario. ``realistic`` adds
        distance-correlated shadowing (``link.shadowing_correlation='distance'``), an
        MBS band shared among its UEs (``mbs.bandwidth_mode='shared'``) and the
        TR 36.777 UMi-AV air-to-ground model, with the MAPs' lowest altitude raised to
        25 m (the TR's aerial models start above 22.5 m); see docs/model.md. ``city`` is
        the paper's model over ITU-R P.1410's generated city of its own environment
        (``urban``, city seed 0) with each MAP link's LoS state decided by the buildings
        (``link.los_mode='geometry'``; docs/city.md).

        >>> ScenarioConfig.preset("paper") == ScenarioConfig()
        True
        >>> ScenarioConfig.preset("realistic").map_radio.air_to_ground_model
        'tr36777_umi_av'
        >>> ScenarioConfig.preset("city").city.model
        'generated'
        """
        name = validate("preset", name, Options(PRESETS))
        paper = cls()
        if name == "paper":
            return paper
        if name == "city":
            return paper.replace(**{"city.model": "generated", "link.los_mode": "geometry"})
        return paper.replace(
            **{
                "min_altitude_m": 25.0,
                "link.shadowing_correlation": "distance",
                "mbs.bandwidth_mode": "shared",
                "map_radio.air_to_ground_model": "tr36777_umi_av",
            }
        )

    @property
    def bandwidth_modes(self) -> tuple[str, str]:
        """(MAP tier, MBS tier) bandwidth mode: ``link.bandwidth_mode``, the MBS's own
        ``mbs.bandwidth_mode`` where set."""
        mbs = self.mbs.bandwidth_mode
        return self.link.bandwidth_mode, self.link.bandwidth_mode if mbs is None else mbs

    # -- derived quantities -------------------------------------------------
    @property
    def clusters(self) -> int:
        """Number of UE clusters (``n_clusters`` or M)."""
        return self.n_maps if self.n_clusters is None else self.n_clusters

    @property
    def ue_capacity(self) -> int:
        """Room for UEs in the batched arrays (K_max)."""
        return self.n_ues if self.mobility.max_ues is None else self.mobility.max_ues

    @property
    def mbs_position_m(self) -> tuple[float, float, float]:
        """3D position of the MBS antenna."""
        xy = self.mbs.position_xy_m or (self.area_size_m / 2.0, self.area_size_m / 2.0)
        return float(xy[0]), float(xy[1]), float(self.mbs.height_m)

    @property
    def zone_low_m(self) -> tuple[float, float, float]:
        """Lower corner of the operating zone L (C4)."""
        return 0.0, 0.0, float(self.min_altitude_m)

    @property
    def zone_high_m(self) -> tuple[float, float, float]:
        """Upper corner of the operating zone L (C4)."""
        return float(self.area_size_m), float(self.area_size_m), float(self.max_altitude_m)

    @property
    def zone_diagonal_m(self) -> float:
        """Length of the zone's diagonal, the default distance normaliser."""
        lo, hi = self.zone_low_m, self.zone_high_m
        return math.dist(lo, hi)

    # -- variants and serialisation ----------------------------------------
    def replace(self, **changes: Any) -> ScenarioConfig:
        """A copy with fields changed; nested fields by dotted name.

        >>> ScenarioConfig().replace(**{"link.bandwidth_mode": "shared"}).link.bandwidth_mode
        'shared'
        """
        top: dict[str, Any] = {}
        nested: dict[str, dict[str, Any]] = {}
        for key, value in changes.items():
            head, _, rest = key.partition(".")
            if rest:
                nested.setdefault(head, {})[rest] = value
            else:
                top[key] = value
        names = {f.name for f in dataclasses.fields(self)}
        for head, sub in nested.items():
            if head not in names or not dataclasses.is_dataclass(getattr(self, head)):
                raise ValueError(f"{head!r} is not a nested section of ScenarioConfig")
            inner = getattr(self, head)
            inner_names = {f.name for f in dataclasses.fields(inner)}
            unknown = set(sub) - inner_names
            if unknown:
                raise ValueError(f"unknown field(s) {sorted(unknown)} in section {head!r}")
            top[head] = _build_section(type(inner), head, {**_fields_of(inner), **sub})
        unknown = set(top) - names
        if unknown:
            raise ValueError(f"unknown field(s) {sorted(unknown)} of ScenarioConfig")
        return dataclasses.replace(self, **top)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ScenarioConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        if not isinstance(data, Mapping):
            raise invalid("data", data, "a mapping of ScenarioConfig field names to values")
        kwargs: dict[str, Any] = {}
        names = {f.name for f in dataclasses.fields(cls)}
        for key, value in data.items():
            if key not in names:
                raise ValueError(f"unknown field {key!r} of ScenarioConfig")
            if key in _SECTIONS:
                sub_cls = _SECTIONS[key]
                if not isinstance(value, Mapping):
                    raise invalid(key, value, f"a mapping of {sub_cls.__name__} field names")
                sub_names = {f.name for f in dataclasses.fields(sub_cls)}
                unknown = set(value) - sub_names
                if unknown:
                    raise ValueError(f"unknown field(s) {sorted(unknown)} in section {key!r}")
                kwargs[key] = _build_section(sub_cls, key, dict(value))
            else:
                kwargs[key] = value
        return cls(**kwargs)


def _build_section(cls: type, head: str, values: dict[str, Any]) -> Any:
    """Construct a section; its validation errors name the dotted field."""
    try:
        return cls(**values)
    except ValueError as err:
        raise ValueError(f"{head}.{err}") from None


def _fields_of(obj: Any) -> dict[str, Any]:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
