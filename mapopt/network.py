"""The batched network model: link budgets, association, SINR and sum-rate.

Every array carries a leading batch axis ``B`` (independent scenarios), then
UEs ``K`` and MAPs ``M``. Index ``M`` in the candidate axis (size ``M + 1``)
is the MBS. The pieces follow Section II of the paper:

* air-to-ground mmWave loss, Eqs. (2)-(4) in the cited Al-Hourani form;
* ground-to-ground sub-6 GHz ABG loss, Eq. (5);
* Nakagami-m fading, thermal noise, antenna gains (Table I);
* max-SNR association with MAP capacity P (C1-C3) and MBS fallback;
* SINR with inter-cell (other MAPs) and intra-cell interference, Shannon
  rate (Eq. (1)), demand-limited sum-rate R(t) (Eq. (6)) and load L_i(t).

Every law of a link budget (path losses, LoS probabilities, shadowing,
elevation, aperture and antenna gain) is a function of :mod:`mapopt.channel`,
looked up there at each call: this module only combines them, so a law changed
in ``mapopt.channel`` changes what the simulator computes.

Random quantities come in as :class:`ChannelDraws`, standard variates whose
shapes do not depend on the geometry, so that two planners given the same
generator state see the same shadowing and fading (common random numbers).

:func:`draw_channel` and :func:`spectral_efficiency` are hot-path kernels, called by
:class:`NetworkModel` and :class:`mapopt.env.VectorEnv` every slot with their validated
config and sizes; they stay public but out of ``__all__`` (``tests/test_kernels.py`` checks
that they give finite values for valid inputs).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mapopt import channel
from mapopt.city import los_mask, scenario_city
from mapopt.config import ScenarioConfig
from mapopt.units import thermal_noise_dbm
from mapopt.validation import InstanceOf, validate

__all__ = [
    "INACTIVE",
    "MBS",
    "ChannelDraws",
    "NetworkModel",
    "NetworkState",
    "ShadowingField",
    "SpatialShadowingField",
]

#: ``serving`` value of a UE slot that holds no active UE.
INACTIVE = -2
#: ``serving`` value of a UE served by the MBS.
MBS = -1

_LN10_OVER_10 = math.log(10.0) / 10.0
_LN2 = math.log(2.0)
#: Below this SINR ``log2(1 + x)`` loses digits (1 + x rounds: at 1e-17 it is 0) and the
#: rate is ``log1p(x) / ln 2`` instead; at and above it the two agree to 1e-13 relative,
#: and the rate keeps the bits of ``log2(1 + x)`` that the published numbers were made with.
_LOG1P_BELOW = 2.0**-10
#: Links per chunk of :meth:`NetworkModel._map_powers` (about 0.5 MB per float temporary).
_CHUNK_LINKS = 1 << 16


def spectral_efficiency(sinr: np.ndarray) -> np.ndarray:
    """Shannon's ``log2(1 + SINR)`` in bit/s/Hz, element-wise, accurate down to the
    smallest SINR (``log1p`` below :data:`_LOG1P_BELOW`, where ``1 + x`` would round).

    >>> se = spectral_efficiency(np.array([1.0, 1e-20]))  # log2(1 + 1e-20) would be 0
    >>> float(se[0]), round(float(se[1]) / 1e-20, 12)
    (1.0, 1.442695040889)
    """
    out = np.log2(1.0 + sinr)
    small = sinr < _LOG1P_BELOW
    if small.any():
        out[small] = np.log1p(sinr[small]) / _LN2
    return out


@dataclass(frozen=True)
class ChannelDraws:
    """Geometry-independent random variates for one slot of ``B`` scenarios.

    Shapes: ``(B, K, M)`` for MAP links, ``(B, K)`` for MBS links. ``None``
    fields mean "not drawn" (their effect is off: mean value).
    """

    shadow_map: np.ndarray | None = None
    """Standard normals for the shadowing of each MAP link (scaled by the
    link's sigma; see :meth:`NetworkModel.map_links`)."""
    shadow_mbs: np.ndarray | None = None
    """Standard normals for the MBS link shadowing."""
    los_uniform_map: np.ndarray | None = None
    """Uniforms on [0, 1) deciding the LoS state in ``los_mode='random'``."""
    los_uniform_mbs: np.ndarray | None = None
    """Uniforms deciding the MBS link's LoS state in ``los_mode='random'``."""
    fading_map: np.ndarray | None = None
    """Nakagami-m power gains (Gamma(m, 1/m), mean 1) of each MAP link."""
    fading_mbs: np.ndarray | None = None
    """Nakagami-m power gains of each MBS link."""
    los_map: np.ndarray | None = None
    """(B, K, M) bool LoS state of each MAP link, given rather than drawn: in
    ``los_mode='geometry'`` :meth:`NetworkModel.evaluate` fills it from the city once per
    slot (its chunks of scenarios then slice it); None: :meth:`NetworkModel.map_links`
    decides it from the geometry itself. Ignored in the other modes."""


def draw_channel(
    rng: np.random.Generator, batch: int, n_ues: int, n_maps: int, config: ScenarioConfig
) -> ChannelDraws:
    """Draw one slot of channel randomness for ``batch`` scenarios.

    What is drawn depends only on the config and the shapes, never on
    positions, so the generator advances identically for every planner.
    """
    link = config.link
    shadow = config.map_radio.shadowing_mode != "none"
    s_map = (batch, n_ues, n_maps)
    s_mbs = (batch, n_ues)
    draws: dict[str, np.ndarray] = {}
    if shadow:
        draws["shadow_map"] = rng.standard_normal(s_map)
    if config.mbs.shadowing_std_db > 0:
        draws["shadow_mbs"] = rng.standard_normal(s_mbs)
    if link.los_mode == "random":
        draws["los_uniform_map"] = rng.random(s_map)
        draws["los_uniform_mbs"] = rng.random(s_mbs)
    if link.fading:
        m = link.nakagami_m
        if m == 1.0:  # Rayleigh: exponential power gain, cheaper than gamma
            draws["fading_map"] = rng.standard_exponential(s_map)
            draws["fading_mbs"] = rng.standard_exponential(s_mbs)
        else:
            draws["fading_map"] = rng.gamma(m, 1.0 / m, s_map)
            draws["fading_mbs"] = rng.gamma(m, 1.0 / m, s_mbs)
    return ChannelDraws(**draws)


class ShadowingField:
    """Path-correlated shadowing of ``B`` scenarios (``shadowing_correlation='distance'``).

    Each link carries its own memory of the path its ends flew and walked; this is not a
    field over positions: two MAPs at one point see independent values, and a MAP that
    flies out and back does not find the value it left (a 5 m round trip at ``d_corr`` =
    10 m keeps a correlation of ``exp(-1)`` = 0.37 with it);
    :class:`SpatialShadowingField` (``'field'``) is the field. Holds the standardised
    shadowing of every link, ``map_state`` (B, K, M) and
    ``mbs_state`` (B, K), and advances it once per slot by the AR(1) in the distance the
    link's ends moved (Gudmundson's exponential autocorrelation):

    ``s' = rho s + sqrt(1 - rho^2) n``, ``rho = exp(-delta_d / d_corr)``,

    with ``n`` the slot's standard normals of :func:`draw_channel` (the same stream and
    the same numbers as in the independent mode: a planner's moves change ``rho`` only),
    ``delta_d`` the *sum* of the distances the link's two ends moved since the previous
    slot (MAP link: UE and MAP; MBS link: the UE, the MBS being fixed) and ``d_corr`` the
    tier's ``shadowing_decorrelation_m``. The sigma of each link is applied afterwards,
    where it is in the independent mode (:meth:`NetworkModel.map_links`,
    :meth:`NetworkModel.mbs_links`). A scenario's first slot after :meth:`reset`, and a
    UE that joined, start afresh (``s = n``), so each link's shadowing is N(0, 1) at
    every slot.

    >>> import numpy as np
    >>> from mapopt import ScenarioConfig
    >>> cfg = ScenarioConfig().replace(**{"link.shadowing_correlation": "distance"})
    >>> field = ShadowingField(cfg)
    >>> field.reset(np.ones(1, bool))
    >>> rng = np.random.default_rng(0)
    >>> maps, ues = np.zeros((1, 1, 3)), np.ones((1, 1, 3))
    >>> first = field.advance(draw_channel(rng, 1, 1, 1, cfg), maps, ues)
    >>> second = field.advance(draw_channel(rng, 1, 1, 1, cfg), maps, ues)  # nothing moved
    >>> bool(second.shadow_map == first.shadow_map)
    True
    """

    def __init__(self, config: ScenarioConfig) -> None:
        validate("config", config, InstanceOf(ScenarioConfig))
        self.config = config
        self._d_map = config.map_radio.shadowing_decorrelation_m
        self._d_mbs = config.mbs.shadowing_decorrelation_m
        self.map_state: np.ndarray | None = None
        """(B, K, M) standardised shadowing of the MAP links after the last slot."""
        self.mbs_state: np.ndarray | None = None
        """(B, K) standardised shadowing of the MBS links after the last slot."""
        self._map_pos: np.ndarray | None = None
        self._ue_pos: np.ndarray | None = None
        self._fresh: np.ndarray | None = None

    def reset(self, which: np.ndarray) -> None:
        """Start the scenarios ``which`` (B,) bool afresh: their next slot draws anew."""
        which = np.asarray(which, dtype=bool)
        self._fresh = which.copy() if self._fresh is None else self._fresh | which

    def advance(
        self,
        draws: ChannelDraws,
        map_pos: np.ndarray,
        ue_pos: np.ndarray,
        ue_new: np.ndarray | None = None,
    ) -> ChannelDraws:
        """``draws`` with its shadowing replaced by the advanced field.

        ``map_pos`` (B, M, 3) and ``ue_pos`` (B, K, 3) are this slot's positions;
        ``ue_new`` (B, K) bool marks UEs that joined in this slot (None: none).
        """
        bsz = ue_pos.shape[0]
        fresh = np.ones(bsz, bool) if self._fresh is None else self._fresh
        if self._ue_pos is None or self._ue_pos.shape != ue_pos.shape:
            fresh = np.ones(bsz, bool)
        changes: dict[str, np.ndarray] = {}
        if self._ue_pos is None or fresh.all():
            if draws.shadow_map is not None:
                changes["shadow_map"] = self.map_state = draws.shadow_map.copy()
            if draws.shadow_mbs is not None:
                changes["shadow_mbs"] = self.mbs_state = draws.shadow_mbs.copy()
        else:
            assert self._map_pos is not None
            restart = fresh[:, None] if ue_new is None else fresh[:, None] | ue_new  # (B, K)
            # exp(-(du + dm) / d) = exp(-du / d) exp(-dm / d): the exponentials of the ends'
            # moves, (B, K) and (B, M), then one product per link
            du = _norm3(ue_pos - self._ue_pos)  # (B, K)
            # a move much longer than d_corr (a d_corr of 1e-300 m) overflows delta_d / d_corr
            # to inf, and rho is its limit, exactly 0: no fault to warn about
            with np.errstate(over="ignore"):
                if draws.shadow_map is not None:
                    dm = _norm3(map_pos - self._map_pos)  # (B, M)
                    rho = (
                        np.exp(-du / self._d_map)[:, :, None]
                        * np.exp(-dm / self._d_map)[:, None, :]
                    )
                    changes["shadow_map"] = self.map_state = _ar1(
                        self.map_state, draws.shadow_map, rho, restart[:, :, None]
                    )
                if draws.shadow_mbs is not None:
                    changes["shadow_mbs"] = self.mbs_state = _ar1(
                        self.mbs_state, draws.shadow_mbs, np.exp(-du / self._d_mbs), restart
                    )
        self._map_pos, self._ue_pos = map_pos.copy(), ue_pos.copy()
        self._fresh = np.zeros(bsz, bool)
        return dataclasses.replace(draws, **changes)


class SpatialShadowingField:
    """Shadowing as a Gaussian random field over positions (``shadowing_correlation='field'``).

    The standardised shadowing of the link between a MAP at ``a`` and a UE at ``u`` is a
    function of the two positions alone, one realisation per scenario drawn at reset:

    ``s(a, u) = sqrt(2 / N) sum_n cos(w_n . a + v_n . u + phi_n)``,

    random Fourier features (Rahimi and Recht 2007) of the covariance
    ``exp(-|a - a'| / d) exp(-|u - u'| / d)``: Gudmundson's exponential law in each end,
    the same ``rho`` as the ``distance`` mode's for one move. ``w_n`` and ``v_n`` are
    independent draws of the 3D exponential kernel's spectral density (a multivariate
    Cauchy scaled by ``1 / d``: ``z / (|g| d)``, ``z`` ~ N(0, I_3), ``g`` ~ N(0, 1)),
    ``phi_n`` ~ U(0, 2 pi), ``N`` = ``link.shadowing_field_features`` and ``d`` the MAP
    tier's ``shadowing_decorrelation_m``. An MBS link's is ``s(u)``, with its own features
    and the MBS tier's ``d``. So every point has N(0, 1) shadowing over realisations (up to
    the features' finite sum), two MAPs at one point see the same value, a MAP that flies
    away and back finds the value it left, and two planners given one seed see one field.
    The sigma of each link is applied afterwards, where it is in the other modes.

    >>> import numpy as np
    >>> from mapopt import ScenarioConfig
    >>> cfg = ScenarioConfig().replace(**{"link.shadowing_correlation": "field"})
    >>> field = SpatialShadowingField(cfg)
    >>> field.reset(np.ones(1, bool), np.random.default_rng(0))
    >>> rng = np.random.default_rng(1)
    >>> maps = np.array([[[10.0, 10.0, 50.0], [10.0, 10.0, 50.0], [90.0, 10.0, 50.0]]])
    >>> ues = np.array([[[30.0, 40.0, 1.5]]])
    >>> s = field.advance(draw_channel(rng, 1, 1, 3, cfg), maps, ues).shadow_map
    >>> bool(s[0, 0, 0] == s[0, 0, 1]), bool(s[0, 0, 0] != s[0, 0, 2])  # same point, same value
    (True, True)
    """

    def __init__(self, config: ScenarioConfig) -> None:
        validate("config", config, InstanceOf(ScenarioConfig))
        self.config = config
        self.n_features = config.link.shadowing_field_features
        self._d_map = config.map_radio.shadowing_decorrelation_m
        self._d_mbs = config.mbs.shadowing_decorrelation_m
        self.map_freq: np.ndarray | None = None
        """(B, N, 3) rad/m: the MAP end's frequencies ``w_n`` of every scenario."""
        self.ue_freq: np.ndarray | None = None
        """(B, N, 3) rad/m: the UE end's frequencies ``v_n`` of the MAP links."""
        self.phase: np.ndarray | None = None
        """(B, N) rad: the MAP links' phases ``phi_n``."""
        self.mbs_freq: np.ndarray | None = None
        """(B, N, 3) rad/m: the frequencies of the MBS links' field."""
        self.mbs_phase: np.ndarray | None = None
        """(B, N) rad: the MBS links' phases."""

    def _frequencies(self, rng: np.random.Generator, n: int, d_corr_m: float) -> np.ndarray:
        z = rng.standard_normal((n, self.n_features, 3))
        g = np.abs(rng.standard_normal((n, self.n_features, 1)))
        # g = 0 has probability 0 but would give an infinite frequency: floor it far below
        # any draw's scale, so a frequency stays finite
        return z / (np.maximum(g, 1e-300) * d_corr_m)

    def reset(self, which: np.ndarray, rng: np.random.Generator) -> None:
        """Draw a new field for the scenarios ``which`` (B,) bool from ``rng``."""
        which = np.asarray(which, dtype=bool)
        bsz, n, nf = which.shape[0], int(which.sum()), self.n_features
        if self.phase is None or self.phase.shape[0] != bsz:
            self.map_freq, self.ue_freq = np.zeros((bsz, nf, 3)), np.zeros((bsz, nf, 3))
            self.mbs_freq = np.zeros((bsz, nf, 3))
            self.phase, self.mbs_phase = np.zeros((bsz, nf)), np.zeros((bsz, nf))
        assert self.map_freq is not None and self.ue_freq is not None
        assert self.mbs_freq is not None and self.mbs_phase is not None
        # always the same draws in the same order, whatever the config's sigmas
        self.map_freq[which] = self._frequencies(rng, n, self._d_map)
        self.ue_freq[which] = self._frequencies(rng, n, self._d_map)
        self.phase[which] = rng.uniform(0.0, 2.0 * math.pi, (n, nf))
        self.mbs_freq[which] = self._frequencies(rng, n, self._d_mbs)
        self.mbs_phase[which] = rng.uniform(0.0, 2.0 * math.pi, (n, nf))

    def map_shadowing(self, map_pos: np.ndarray, ue_pos: np.ndarray) -> np.ndarray:
        """(B, K, M) standardised shadowing of the MAP links at ``map_pos`` (B, M, 3) and
        ``ue_pos`` (B, K, 3)."""
        if self.phase is None:
            raise RuntimeError("call reset() before map_shadowing()")
        # cos(x + y) = cos x cos y - sin x sin y: two batched (K, N) @ (N, M) products
        # instead of a (B, K, M, N) tensor. The phases are formed in float64 and their
        # sines taken in float32, about 15 times faster than float64's: the phase error
        # (1e-7 of it) moves a value by about 1e-6 of sigma, and one point still gets one value
        x = map_pos @ self.map_freq.transpose(0, 2, 1) + self.phase[:, None, :]
        y = (ue_pos @ self.ue_freq.transpose(0, 2, 1)).astype(np.float32)
        x32 = x.astype(np.float32)
        cross = np.cos(y) @ np.cos(x32).transpose(0, 2, 1)
        cross -= np.sin(y) @ np.sin(x32).transpose(0, 2, 1)
        return cross.astype(np.float64) * math.sqrt(2.0 / self.n_features)

    def mbs_shadowing(self, ue_pos: np.ndarray) -> np.ndarray:
        """(B, K) standardised shadowing of the MBS links of the UEs at ``ue_pos`` (B, K, 3)."""
        if self.mbs_phase is None:
            raise RuntimeError("call reset() before mbs_shadowing()")
        arg = ue_pos @ self.mbs_freq.transpose(0, 2, 1) + self.mbs_phase[:, None, :]
        total = np.cos(arg.astype(np.float32)).sum(axis=-1)
        return total.astype(np.float64) * math.sqrt(2.0 / self.n_features)

    def advance(
        self,
        draws: ChannelDraws,
        map_pos: np.ndarray,
        ue_pos: np.ndarray,
        ue_new: np.ndarray | None = None,
    ) -> ChannelDraws:
        """``draws`` with its shadowing replaced by the field at this slot's positions.

        The interface of :meth:`ShadowingField.advance`; the field has no memory of the
        paths, so ``ue_new`` (a UE that joined) needs nothing and is ignored.
        """
        changes: dict[str, np.ndarray] = {}
        if draws.shadow_map is not None:
            changes["shadow_map"] = self.map_shadowing(map_pos, ue_pos)
        if draws.shadow_mbs is not None:
            changes["shadow_mbs"] = self.mbs_shadowing(ue_pos)
        return dataclasses.replace(draws, **changes)


def _norm3(delta: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis (of length 3)."""
    return np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2 + delta[..., 2] ** 2)


def _ar1(
    state: np.ndarray | None, innovation: np.ndarray, rho: np.ndarray, restart: np.ndarray
) -> np.ndarray:
    """One AR(1) step ``rho s + sqrt(1 - rho^2) n`` (a new array); ``n`` where ``restart``
    (broadcast to the state's shape) or where there is no previous state."""
    if state is None or state.shape != innovation.shape:
        return innovation.copy()
    coef = rho * rho
    np.subtract(1.0, coef, out=coef)
    np.sqrt(coef, out=coef)
    coef *= innovation
    new = rho * state
    new += coef
    if restart.any():
        new = np.where(restart, innovation, new)
    return new


@dataclass(frozen=True)
class NetworkState:
    """Outcome of one slot for ``B`` scenarios (shapes in each field's doc)."""

    serving: np.ndarray
    """(B, K) int: serving MAP index, ``MBS`` (-1), or ``INACTIVE`` (-2)."""
    snr: np.ndarray
    """(B, K, M + 1) linear SNR used for association, every candidate link (last: MBS)."""
    sinr_db: np.ndarray
    """(B, K) SINR of the serving link (-inf for inactive slots)."""
    rate_bps: np.ndarray
    """(B, K) Shannon rate R_ij of the serving link (0 for inactive slots)."""
    served_bps: np.ndarray
    """(B, K) min(D_j, R_ij) (0 for inactive slots)."""
    sum_rate_bps: np.ndarray
    """(B,) R(t) of Eq. (6)."""
    n_served: np.ndarray
    """(B, M + 1) int: UEs per AP (last: MBS)."""
    load: np.ndarray
    """(B, M) L_i(t): fraction of the active UEs served by MAP i."""
    in_aperture: np.ndarray
    """(B, K, M) bool: UE inside MAP i's antenna aperture."""
    los: np.ndarray | None = None
    """(B, K, M) bool: MAP link clear of every building, in ``los_mode='geometry'``
    (:func:`mapopt.city.los_mask` of the positions); None in the other modes."""

    @property
    def snr_db(self) -> np.ndarray:
        """(B, K, M + 1) ``snr`` in dB (computed on demand: off the hot path)."""
        with np.errstate(divide="ignore"):
            return 10.0 * np.log10(self.snr)


class NetworkModel:
    """The network of a :class:`ScenarioConfig`, constants computed once.

    >>> import numpy as np
    >>> from mapopt import ScenarioConfig
    >>> model = NetworkModel(ScenarioConfig())
    >>> maps = np.array([[[50.0, 50.0, 30.0]]])
    >>> ues = np.array([[[50.0, 50.0, 1.5], [150.0, 150.0, 1.5]]])
    >>> demand = np.full((1, 2), 1e9)
    >>> state = model.evaluate(maps, ues, demand)
    >>> state.serving.tolist()
    [[0, -1]]
    """

    def __init__(self, config: ScenarioConfig | None = None) -> None:
        cfg = ScenarioConfig() if config is None else config
        if not isinstance(cfg, ScenarioConfig):
            raise ValueError(f"config={cfg!r} is invalid: must be a ScenarioConfig")
        self.config = cfg
        radio, mbs, link = cfg.map_radio, cfg.mbs, cfg.link
        self._a, self._b, self._eta_los, self._eta_nlos = radio.s_curve()
        self._main_dbi = radio.mainlobe_gain()
        self._side_dbi = radio.sidelobe_gain_dbi
        self._map_tx_dbm = radio.tx_power_dbm
        self._noise_map_mw = 10.0 ** (
            thermal_noise_dbm(radio.bandwidth_hz, link.noise_psd_dbm_per_hz, link.noise_figure_db)
            / 10.0
        )
        self._noise_mbs_mw = 10.0 ** (
            thermal_noise_dbm(mbs.bandwidth_hz, link.noise_psd_dbm_per_hz, link.noise_figure_db)
            / 10.0
        )
        # ABG rows (alpha, beta, gamma) of the ground link
        self._abg_los = (mbs.los_alpha, mbs.los_beta_db, mbs.los_gamma)
        self._abg_nlos = (mbs.nlos_alpha, mbs.nlos_beta_db, mbs.nlos_gamma)
        self._mbs_eirp_dbm = mbs.tx_power_dbm + mbs.antenna_gain_dbi
        self._mbs_pos = np.asarray(cfg.mbs_position_m, dtype=float)
        self._capacity = radio.capacity_ues
        self._min_d = link.min_distance_m
        model = radio.air_to_ground_model
        #: TR 36.777 scenario of the MAP links ("uma_av", "umi_av"), None for Al-Hourani
        self._tr36777 = None if model == "al_hourani" else model.removeprefix("tr36777_")
        self._bandwidth_modes = cfg.bandwidth_modes
        #: the buildings of ``config.city`` (:func:`mapopt.city.scenario_city`), None without
        self.city = scenario_city(cfg)
        self._geometric = link.los_mode == "geometry"

    def los_state(self, map_pos: np.ndarray, ue_pos: np.ndarray) -> np.ndarray | None:
        """(B, K, M) bool: which MAP links clear every building (``los_mode='geometry'``),
        else None. ``map_pos`` (B, M, 3), ``ue_pos`` (B, K, 3)."""
        if not self._geometric or self.city is None:  # geometry always has a city (config)
            return None
        return los_mask(self.city, map_pos[:, None, :, :], ue_pos[:, :, None, :])

    # -- link budgets --------------------------------------------------------
    def map_links(
        self, map_pos: np.ndarray, ue_pos: np.ndarray, draws: ChannelDraws | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Received power (dBm, before fading) and aperture mask of MAP links.

        ``map_pos`` (B, M, 3), ``ue_pos`` (B, K, 3) -> ``(rx_dbm, inside)``,
        both (B, K, M).
        """
        radio = self.config.map_radio
        # per-coordinate differences: far faster than broadcasting a length-3 axis
        dx = map_pos[:, None, :, 0] - ue_pos[:, :, None, 0]
        dy = map_pos[:, None, :, 1] - ue_pos[:, :, None, 1]
        vert = map_pos[:, None, :, 2] - ue_pos[:, :, None, 2]
        horiz_sq = dx * dx + dy * dy
        dist = np.sqrt(horiz_sq + vert * vert)
        np.maximum(dist, self._min_d, out=dist)
        horiz = np.sqrt(horiz_sq)
        elev = channel.elevation_deg(horiz, vert)
        # one LoS state per link (geometry, or a Bernoulli draw), else Eq. (2)'s mixture
        geometric = self._geometric
        random_state = draws is not None and draws.los_uniform_map is not None
        per_link = geometric or random_state
        tr = self._tr36777
        if tr is None:  # Al-Hourani: FSPL plus the excess loss of the LoS state
            if not geometric:
                p_los = channel.los_probability(elev, self._a, self._b)
            los_db, nlos_db = self._eta_los, self._eta_nlos
        else:  # TR 36.777 Annex B: the whole loss of each state, the MAP the aerial node
            height = map_pos[:, None, :, 2]  # (B, 1, M) MAP altitude above the ground
            if not geometric:
                p_los = channel.aerial_los_probability(horiz, height, tr)
            los_db, nlos_db = channel.aerial_path_loss_db(dist, height, radio.carrier_hz, tr)
        if geometric:  # the buildings decide: LoS exactly when the segment clears them
            given = None if draws is None else draws.los_map
            los = self.los_state(map_pos, ue_pos) if given is None else given
            excess = np.where(los, los_db, nlos_db)
        elif random_state:  # a Bernoulli(p) LoS state per link
            los = draws.los_uniform_map < p_los
            excess = np.where(los, los_db, nlos_db)
        else:  # Eq. (2): the p-weighted mix of the LoS and NLoS losses
            excess = channel.los_mixture_db(p_los, los_db, nlos_db)
        if draws is not None and draws.shadow_map is not None:
            if radio.shadowing_mode == "elevation" and tr is None:
                sig_los = channel.elevation_shadowing_std_db(
                    elev, radio.shadow_los_alpha_db, radio.shadow_los_beta_per_deg
                )
                sig_nlos = channel.elevation_shadowing_std_db(
                    elev, radio.shadow_nlos_alpha_db, radio.shadow_nlos_beta_per_deg
                )
            elif radio.shadowing_mode == "elevation":  # the TR's height law (Table B-3)
                sig_los = channel.aerial_los_shadowing_std_db(height, tr)
                sig_nlos = channel.aerial_nlos_shadowing_std_db(height, tr)
            else:
                sig_los = sig_nlos = radio.constant_shadowing_std_db
            if per_link:
                sigma = np.where(los, sig_los, sig_nlos)
            else:
                sigma = channel.los_mixture_shadowing_std_db(p_los, sig_los, sig_nlos)
            excess = excess + sigma * draws.shadow_map
        aperture = radio.aperture_deg
        inside = channel.in_aperture(elev, aperture)
        gain = channel.map_antenna_gain_dbi(elev, aperture, self._main_dbi, self._side_dbi)
        if tr is None:
            loss = channel.free_space_path_loss_db(dist, radio.carrier_hz) + excess
        else:
            loss = excess
        rx_dbm = self._map_tx_dbm + gain - loss
        return rx_dbm, inside

    def mbs_links(self, ue_pos: np.ndarray, draws: ChannelDraws | None = None) -> np.ndarray:
        """Received power (dBm, before fading) of the MBS at each UE, (B, K)."""
        mbs = self.config.mbs
        delta = ue_pos - self._mbs_pos
        d2 = np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)
        d3 = np.maximum(np.sqrt(d2**2 + delta[..., 2] ** 2), self._min_d)
        model, f_hz = mbs.los_probability_model, mbs.carrier_hz
        if model == "los":
            pl = channel.abg_path_loss_db(d3, f_hz, *self._abg_los)
        elif model == "nlos":
            pl = channel.abg_path_loss_db(d3, f_hz, *self._abg_nlos)
        else:
            pl_los = channel.abg_path_loss_db(d3, f_hz, *self._abg_los)
            pl_nlos = channel.abg_path_loss_db(d3, f_hz, *self._abg_nlos)
            p = channel.umi_street_canyon_los_probability(d2)
            if draws is not None and draws.los_uniform_mbs is not None:
                pl = np.where(draws.los_uniform_mbs < p, pl_los, pl_nlos)
            else:
                pl = channel.los_mixture_db(p, pl_los, pl_nlos)
        if draws is not None and draws.shadow_mbs is not None:
            pl = pl + mbs.shadowing_std_db * draws.shadow_mbs
        return self._mbs_eirp_dbm - pl

    # -- association -----------------------------------------------------------
    def associate(
        self,
        snr_map: np.ndarray,
        snr_mbs: np.ndarray,
        inside: np.ndarray,
        ue_mask: np.ndarray | None,
        tie_keys: Sequence[np.ndarray] | None = None,
    ) -> np.ndarray:
        """Serving AP of every UE under C1-C3 (deferred acceptance).

        ``snr_map`` (B, K, M) and ``snr_mbs`` (B, K) linear SNRs, ``inside``
        (B, K, M) aperture mask, ``ue_mask`` (B, K) active UEs or None.
        Returns (B, K) ints (MAP index, ``MBS``, ``INACTIVE``).

        UEs propose to their preferred allowed AP; each MAP keeps its best
        ``capacity_ues`` proposers by SNR and rejects the rest, who propose
        again (compiled by numba, :func:`mapopt.matching.deferred_acceptance`).
        Since both sides rank links by the same SNR, the result equals greedy
        assignment in decreasing SNR order. A UE's equal SNRs to two MAPs
        go to the lower MAP index. Equal SNRs of several UEs at a MAP's capacity
        cut go by ``tie_keys``, arrays broadcastable to (B, K) compared in order,
        larger first (:meth:`evaluate` passes the demand, then x, y, z, so that the
        result does not depend on the order of the UEs); what ties on every key,
        or every tie when ``tie_keys`` is None, goes to the lower UE index.
        """
        link = self.config.link
        bsz, k, m = snr_map.shape
        rule = link.association_rule
        if rule == "coverage_max_snr":
            allowed_map = np.array(inside, dtype=bool, order="C")  # a copy
            pref_map = snr_map
            pref_mbs = -1.0  # below any MAP: MBS is the fallback
        elif rule == "max_snr":
            allowed_map = np.ones((bsz, k, m), dtype=bool)
            pref_map, pref_mbs = snr_map, snr_mbs[..., None]
        else:  # max_rate: full-band Shannon rate of each candidate
            allowed_map = np.ones((bsz, k, m), dtype=bool)
            pref_map = self.config.map_radio.bandwidth_hz * spectral_efficiency(snr_map)
            pref_mbs = (self.config.mbs.bandwidth_hz * spectral_efficiency(snr_mbs))[..., None]
        # a MAP is worth proposing to only if it beats the MBS for that UE
        allowed_map &= pref_map > pref_mbs
        # a capacity of K or more never binds: the kernel's (M, capacity) table needs no more
        capacity = min(self._capacity, k)
        if m == 0 or k == 0:
            serving = np.full((bsz, k), MBS, dtype=np.int64)
            if ue_mask is not None:
                serving[~ue_mask] = INACTIVE
            return serving
        if ue_mask is not None:
            allowed_map &= ue_mask[..., None]
        # UE rows (scenario, UE) flattened to one axis: row r = b * K + j
        allowed_rows = allowed_map.reshape(bsz * k, m)  # a view (allowed_map is C-ordered)
        pref_rows = np.ascontiguousarray(pref_map, dtype=float).reshape(bsz * k, m)
        snr_rows = np.ascontiguousarray(snr_map, dtype=float).reshape(bsz * k, m)
        if tie_keys is None:
            keys = np.empty((0, bsz * k))
        else:
            keys = np.stack([np.broadcast_to(tk, (bsz, k)).reshape(-1) for tk in tie_keys])
            keys = np.ascontiguousarray(keys, dtype=float)
        choice = np.empty(bsz * k, dtype=np.int64)
        from mapopt.matching import deferred_acceptance  # numba: compiled at first use

        deferred_acceptance(allowed_rows, pref_rows, snr_rows, keys, k, capacity, MBS, choice)
        serving = choice.reshape(bsz, k)  # MAP index, or MBS where no MAP kept the UE
        if ue_mask is not None:
            serving = np.where(ue_mask, serving, INACTIVE)
        return serving

    def _map_powers(
        self, map_pos: np.ndarray, ue_pos: np.ndarray, draws: ChannelDraws | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Instantaneous received power (mW), association SNR and aperture mask of the
        MAP links, each (B, K, M).

        Computed a few scenarios at a time: the many (B, K, M) temporaries of
        :meth:`map_links` then stay in cache instead of streaming through memory
        (element-wise, so the values are those of one call on the whole batch).
        """
        bsz, k, m = ue_pos.shape[0], ue_pos.shape[1], map_pos.shape[1]
        step = max(1, _CHUNK_LINKS // max(k * m, 1))
        if step >= bsz:
            return self._map_powers_chunk(map_pos, ue_pos, draws)
        inst = np.empty((bsz, k, m))
        snr = np.empty((bsz, k, m))
        inside = np.empty((bsz, k, m), dtype=bool)
        fields = [f.name for f in dataclasses.fields(ChannelDraws)]
        for lo in range(0, bsz, step):
            part = slice(lo, lo + step)
            sub = None
            if draws is not None:
                sub = ChannelDraws(
                    **{
                        name: None if getattr(draws, name) is None else getattr(draws, name)[part]
                        for name in fields
                    }
                )
            inst[part], snr[part], inside[part] = self._map_powers_chunk(
                map_pos[part], ue_pos[part], sub
            )
        return inst, snr, inside

    def _map_powers_chunk(
        self, map_pos: np.ndarray, ue_pos: np.ndarray, draws: ChannelDraws | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_map_powers` of one chunk of scenarios."""
        rx_map_dbm, inside = self.map_links(map_pos, ue_pos, draws)
        rx_map = np.exp(rx_map_dbm * _LN10_OVER_10)  # mW
        fade_map = draws.fading_map if draws is not None else None
        inst_map = rx_map if fade_map is None else rx_map * fade_map
        if self.config.link.association_uses_fading:
            snr_map = inst_map / self._noise_map_mw
        else:
            snr_map = rx_map / self._noise_map_mw
        return inst_map, snr_map, inside

    # -- one slot --------------------------------------------------------------
    def evaluate(
        self,
        map_pos: np.ndarray,
        ue_pos: np.ndarray,
        demand_bps: np.ndarray,
        ue_mask: np.ndarray | None = None,
        draws: ChannelDraws | None = None,
    ) -> NetworkState:
        """Association, SINR, rates and sum-rate of one slot.

        ``map_pos`` (B, M, 3), ``ue_pos`` (B, K, 3), ``demand_bps`` (B, K),
        ``ue_mask`` (B, K) bool or None (all active), ``draws`` from
        :func:`draw_channel` or None for the mean channel (no shadowing, no
        fading). Inputs are trusted: validation lives in the public wrappers.
        """
        cfg = self.config
        link = cfg.link
        bsz, k = ue_pos.shape[:2]
        m = map_pos.shape[1]
        # geometry: the LoS state of the whole batch in one call, handed to the chunks
        los = self.los_state(map_pos, ue_pos)
        if los is not None:
            draws = ChannelDraws(los_map=los) if draws is None else _with_los(draws, los)
        inst_map, snr_map, inside = self._map_powers(map_pos, ue_pos, draws)
        rx_mbs_dbm = self.mbs_links(ue_pos, draws)
        rx_mbs = np.exp(rx_mbs_dbm * _LN10_OVER_10)
        fade_mbs = draws.fading_mbs if draws is not None else None
        inst_mbs = rx_mbs if fade_mbs is None else rx_mbs * fade_mbs
        if link.association_uses_fading:
            snr_mbs = inst_mbs / self._noise_mbs_mw
        else:
            snr_mbs = rx_mbs / self._noise_mbs_mw
        # exact SNR ties at a capacity cut (UEs at one position) go to the larger demand,
        # then the larger x, y, z: never to the UE's index
        tie_keys = (demand_bps, ue_pos[..., 0], ue_pos[..., 1], ue_pos[..., 2])
        serving = self.associate(snr_map, snr_mbs, inside, ue_mask, tie_keys)

        by_map = serving >= 0
        by_mbs = serving == MBS
        # UEs per AP by one bincount over (scenario, AP) pairs; inactive slots
        # land in an extra bin that is dropped.
        ap = np.where(by_map, serving, np.where(by_mbs, m, m + 1))
        flat = (np.arange(bsz)[:, None] * (m + 2) + ap).ravel()
        counts = np.bincount(flat, minlength=bsz * (m + 2)).reshape(bsz, m + 2)
        n_served = counts[:, : m + 1]
        n_map = n_served[:, :m]

        transmitting = np.ones((bsz, m), bool) if link.interference_from_idle_maps else n_map > 0
        total_map = np.einsum("bkm,bm->bk", inst_map, transmitting.astype(float))
        own_map = np.minimum(ap, m - 1)[..., None]
        sig_map = np.take_along_axis(inst_map, own_map, axis=2)[..., 0]
        inter = np.where(by_map, np.maximum(total_map - sig_map, 0.0), 0.0)
        signal = np.where(by_map, sig_map, inst_mbs)
        noise = np.where(by_map, self._noise_map_mw, self._noise_mbs_mw)
        own_count = np.take_along_axis(counts, ap, axis=1)
        band = np.where(by_map, cfg.map_radio.bandwidth_hz, cfg.mbs.bandwidth_hz)
        xi = link.intra_cell_interference_factor
        map_mode, mbs_mode = self._bandwidth_modes
        if map_mode != mbs_mode:  # per tier: each UE's AP decides (same formulas as below)
            shared = by_map if map_mode == "shared" else ~by_map
            intra = np.where(shared, 0.0, xi * np.maximum(own_count - 1, 0) * signal)
            sinr = signal / (inter + intra + noise)
            rate = band / np.where(shared, np.maximum(own_count, 1), 1) * spectral_efficiency(sinr)
        elif map_mode == "full":
            intra = xi * np.maximum(own_count - 1, 0) * signal
            sinr = signal / (inter + intra + noise)
            rate = band * spectral_efficiency(sinr)
        else:
            sinr = signal / (inter + noise)
            rate = band / np.maximum(own_count, 1) * spectral_efficiency(sinr)
        active = serving != INACTIVE
        rate = np.where(active, rate, 0.0)
        with np.errstate(divide="ignore"):
            sinr_db = np.where(active, 10.0 * np.log10(sinr), -np.inf)
        served = np.minimum(np.where(active, demand_bps, 0.0), rate)
        k_active = active.sum(axis=1)
        load = n_map / np.maximum(k_active, 1)[:, None]
        return NetworkState(
            serving=serving,
            snr=np.concatenate([snr_map, snr_mbs[..., None]], axis=2),
            sinr_db=sinr_db,
            rate_bps=rate,
            served_bps=served,
            # summed in increasing order: a sum in UE order differs in its last bits when
            # tied UEs trade places, although the set of served rates is the same
            sum_rate_bps=np.sort(served, axis=1).sum(axis=1),
            n_served=n_served,
            load=load,
            in_aperture=inside,
            los=los,
        )


def _with_los(draws: ChannelDraws, los: np.ndarray) -> ChannelDraws:
    """``draws`` carrying the slot's geometric LoS state (a copy; the caller's is kept)."""
    return dataclasses.replace(draws, los_map=los)
