"""The realistic options beside the paper's model, each off by default (docs/model.md, Sec. 20).

* named presets (``ScenarioConfig.preset``): ``paper`` is the default configuration;
* spatially consistent shadowing (``link.shadowing_correlation='distance'``): an AR(1) per
  link in the distance its ends moved, on the innovations the independent mode draws;
* the MBS band shared among its UEs per tier (``mbs.bandwidth_mode``);
* the TR 36.777 Annex B aerial models of the MAP links (``map_radio.air_to_ground_model``).

Every TR 36.777 law is checked against the equations written out again here with ``math``;
the rates of the per-tier band against Shannon's formula applied by hand to the SNRs.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import mapopt
import mapopt.env.core as env_core
from baselines import casadi_ops
from baselines.surrogate import SurrogateModel
from mapopt import PRESETS, ScenarioConfig, channel, evaluate_snapshot
from mapopt.env import VectorEnv
from mapopt.network import ChannelDraws, NetworkModel, ShadowingField

ROOT = Path(__file__).resolve().parents[1]
DISTANCE = {"link.shadowing_correlation": "distance"}


# -- presets -------------------------------------------------------------------------------
def test_paper_preset_is_the_default_configuration():
    assert ScenarioConfig.preset("paper") == ScenarioConfig()
    assert PRESETS == ("paper", "realistic", "city")
    assert mapopt.PRESETS is PRESETS and "PRESETS" in mapopt.__all__


def test_realistic_preset_is_the_paper_plus_the_three_options():
    cfg = ScenarioConfig.preset("realistic")
    assert cfg.link.shadowing_correlation == "distance"
    assert cfg.mbs.bandwidth_mode == "shared"
    assert cfg.bandwidth_modes == ("full", "shared")
    assert cfg.map_radio.air_to_ground_model == "tr36777_umi_av"
    assert cfg.min_altitude_m == 25.0
    # and nothing else differs from the paper's scenario
    paper = ScenarioConfig().replace(
        **{
            "min_altitude_m": 25.0,
            "link.shadowing_correlation": "distance",
            "mbs.bandwidth_mode": "shared",
            "map_radio.air_to_ground_model": "tr36777_umi_av",
        }
    )
    assert cfg == paper
    assert ScenarioConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize("name", ["Paper", "realism", "", 1, None])
def test_unknown_preset_is_refused_naming_the_argument_and_the_known_names(name):
    with pytest.raises(ValueError, match=r"^preset=.* is invalid: must be one of paper, realistic"):
        ScenarioConfig.preset(name)


# -- validation of the new fields ----------------------------------------------------------
@pytest.mark.parametrize(
    "field", ["map_radio.shadowing_decorrelation_m", "mbs.shadowing_decorrelation_m"]
)
@pytest.mark.parametrize("value", [0.0, -5.0, 0, math.inf, math.nan, "10", True])
def test_non_positive_decorrelation_distance_is_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=rf"^{re.escape(field)}=.* is invalid"):
        ScenarioConfig().replace(**{field: value})


def test_new_options_refuse_unknown_values_naming_the_field():
    for field, value in [
        ("link.shadowing_correlation", "gudmundson"),
        ("mbs.bandwidth_mode", "half"),
        ("map_radio.air_to_ground_model", "tr36777_rma_av"),
    ]:
        with pytest.raises(ValueError, match=rf"^{re.escape(field)}="):
            ScenarioConfig().replace(**{field: value})


@pytest.mark.parametrize("model", ["tr36777_uma_av", "tr36777_umi_av"])
def test_tr36777_refuses_a_zone_outside_its_height_range(model):
    key = "map_radio.air_to_ground_model"
    with pytest.raises(ValueError, match=r"^min_altitude_m=10\.0 is invalid: must be > 22\.5"):
        ScenarioConfig().replace(**{key: model})
    with pytest.raises(ValueError, match=r"^min_altitude_m=22\.5 is invalid"):
        ScenarioConfig().replace(**{key: model, "min_altitude_m": 22.5})
    with pytest.raises(ValueError, match=r"^max_altitude_m=301\.0 is invalid: must be <= 300"):
        ScenarioConfig().replace(**{key: model, "min_altitude_m": 25.0, "max_altitude_m": 301.0})
    ok = ScenarioConfig().replace(**{key: model, "min_altitude_m": 22.6, "max_altitude_m": 300.0})
    assert ok.map_radio.air_to_ground_model == model


def test_mbs_bandwidth_mode_none_follows_the_link_mode():
    assert ScenarioConfig().mbs.bandwidth_mode is None
    assert ScenarioConfig().bandwidth_modes == ("full", "full")
    shared = ScenarioConfig().replace(**{"link.bandwidth_mode": "shared"})
    assert shared.bandwidth_modes == ("shared", "shared")
    mixed = shared.replace(**{"mbs.bandwidth_mode": "full"})
    assert mixed.bandwidth_modes == ("shared", "full")


# -- 1. spatially consistent shadowing -------------------------------------------------------
# Sum-rates of a seeded VectorEnv(num_envs=2, seed=3), moves default_rng(t).integers(0, 7),
# recorded with the code before the realistic options existed (git HEAD of that change).
_RECORDED_STATIC = [
    [17270338429.25837, 14147294036.275444],
    [17463408327.71306, 15023849356.306515],
    [16721648604.412981, 13135028193.57741],
    [16747609088.132626, 15689718967.76437],
]
_RECORDED_MOVING = [
    [17273539968.254852, 14150565877.807167],
    [17493338170.085373, 15025117289.816776],
    [16710330878.658463, 13151092249.524712],
    [16778496520.518005, 15690500054.033813],
]


def _rates(cfg: ScenarioConfig, seed: int = 3, slots: int = 4, n_envs: int = 2) -> np.ndarray:
    env = VectorEnv(cfg, num_envs=n_envs)
    env.reset(seed=seed)
    out = []
    for t in range(slots):
        moves = np.random.default_rng(t).integers(0, 7, (n_envs, cfg.n_maps))
        out.append(env.step(moves)[-1]["sum_rate_bps"])
    return np.array(out)


@pytest.mark.parametrize(
    "cfg, recorded",
    [
        (ScenarioConfig(), _RECORDED_STATIC),
        (ScenarioConfig().replace(**{"mobility.model": "group_random_waypoint"}), _RECORDED_MOVING),
    ],
    ids=["static", "moving"],
)
def test_independent_mode_gives_the_numbers_of_before(cfg, recorded):
    # bit-identical on the machine that recorded them; 1e-12 leaves room for another libm
    np.testing.assert_allclose(_rates(cfg), recorded, rtol=1e-12, atol=0)
    assert VectorEnv(cfg).shadowing is None
    # the decorrelation distances are not read in the independent mode
    other = cfg.replace(
        **{"map_radio.shadowing_decorrelation_m": 1.0, "mbs.shadowing_decorrelation_m": 99.0}
    )
    assert np.array_equal(_rates(other), _rates(cfg))


class _Recorder:
    """Wraps ``draw_channel`` in the environment module and keeps every slot's draws."""

    def __init__(self, monkeypatch):
        self.draws: list[ChannelDraws] = []
        inner = env_core.draw_channel

        def record(*args, **kwargs):
            out = inner(*args, **kwargs)
            self.draws.append(out)
            return out

        monkeypatch.setattr(env_core, "draw_channel", record)


def _ar1_expected(prev, n, lag_over_d, fresh):
    rho = np.exp(-lag_over_d)
    return np.where(fresh, n, rho * prev + np.sqrt(1.0 - rho**2) * n)


def test_shadowing_follows_the_ar1_in_the_summed_displacement_of_both_ends(monkeypatch):
    """Exact recursion, MAP and MBS tiers, with moving UEs, random moves, joins and leaves."""
    rec = _Recorder(monkeypatch)
    cfg = ScenarioConfig(n_ues=12, episode_length_slots=50).replace(
        **{
            **DISTANCE,
            "mobility.model": "group_random_waypoint",
            "mobility.max_ues": 16,
            "mobility.join_probability": 0.2,
            "mobility.leave_probability": 0.1,
            "map_radio.shadowing_decorrelation_m": 7.0,
            "mbs.shadowing_decorrelation_m": 3.0,
        }
    )
    env = VectorEnv(cfg, num_envs=5)
    env.reset(seed=4)
    state = env.global_state()
    maps, ues, mask = state["map_positions_m"], state["ue_positions_m"], state["ue_mask"]
    prev_map = prev_mbs = None
    rng = np.random.default_rng(0)
    joined = 0
    for t in range(12):
        info = env.step(rng.integers(0, 7, (5, cfg.n_maps)))[-1]
        new_maps, new_ues = info["state"]["map_positions_m"], info["state"]["ue_positions_m"]
        new_mask = info["state"]["ue_mask"]
        n_map, n_mbs = rec.draws[-1].shadow_map, rec.draws[-1].shadow_mbs
        if t == 0:  # the episode's first slot draws afresh
            exp_map, exp_mbs = n_map, n_mbs
        else:
            du = np.linalg.norm(new_ues - ues, axis=-1)  # (B, K)
            dm = np.linalg.norm(new_maps - maps, axis=-1)  # (B, M)
            fresh = new_mask & ~mask  # UEs that joined this slot
            joined += int(fresh.sum())
            lag = du[:, :, None] + dm[:, None, :]
            exp_map = _ar1_expected(prev_map, n_map, lag / 7.0, fresh[:, :, None])
            exp_mbs = _ar1_expected(prev_mbs, n_mbs, du / 3.0, fresh)
        np.testing.assert_allclose(env.shadowing.map_state, exp_map, rtol=0, atol=1e-12)
        np.testing.assert_allclose(env.shadowing.mbs_state, exp_mbs, rtol=0, atol=1e-12)
        prev_map, prev_mbs = env.shadowing.map_state.copy(), env.shadowing.mbs_state.copy()
        maps, ues, mask = new_maps, new_ues, new_mask
    assert joined > 0  # the join branch was exercised


def test_a_link_whose_ends_stay_put_keeps_its_shadowing(monkeypatch):
    rec = _Recorder(monkeypatch)
    env = VectorEnv(ScenarioConfig().replace(**DISTANCE), num_envs=3)
    env.reset(seed=0)
    env.step(np.full((3, 3), 6))
    first_map, first_mbs = env.shadowing.map_state.copy(), env.shadowing.mbs_state.copy()
    assert np.array_equal(first_map, rec.draws[0].shadow_map)
    for _ in range(3):
        info = env.step(np.full((3, 3), 6))[-1]  # hover, static UEs
    assert np.array_equal(env.shadowing.map_state, first_map)
    assert np.array_equal(env.shadowing.mbs_state, first_mbs)
    # ... while the independent mode draws a new value every slot
    assert not np.array_equal(rec.draws[-1].shadow_map, first_map)
    assert np.isfinite(info["sum_rate_bps"]).all()


def test_empirical_autocorrelation_is_exp_of_distance_over_decorrelation():
    """MAPs fly east at 5 m per slot over static UEs: corr(s_0, s_L) = exp(-5 L / d_corr).

    30 000 independent links (400 scenarios x 25 UEs x 3 MAPs), seed fixed. The standard
    error of a sample correlation r of N bivariate normal pairs is (1 - r^2) / sqrt(N)
    <= 0.0058; the tolerance 0.03 is five of those.
    """
    d_corr, n_envs, step = 20.0, 400, 5.0
    cfg = ScenarioConfig().replace(**{**DISTANCE, "map_radio.shadowing_decorrelation_m": d_corr})
    env = VectorEnv(cfg, num_envs=n_envs)
    env.reset(seed=11)
    env.map_positions_m = np.broadcast_to(
        np.array([[40.0, 50.0, 60.0], [40.0, 100.0, 60.0], [40.0, 150.0, 60.0]]),
        (n_envs, 3, 3),
    ).copy()
    east = np.zeros((n_envs, 3, 3))
    east[..., 0] = step
    states = []
    for _ in range(9):
        info = env.step(east)[-1]
        assert not info["violations"].any()
        states.append(env.shadowing.map_state.ravel().copy())
    s0 = states[0]
    assert abs(s0.std() - 1.0) < 0.03 and abs(s0.mean()) < 0.03
    for lag in (1, 2, 4, 8):
        empirical = float(np.corrcoef(s0, states[lag])[0, 1])
        expected = math.exp(-step * lag / d_corr)
        assert abs(empirical - expected) < 0.03, (lag, empirical, expected)
        assert abs(states[lag].std() - 1.0) < 0.03  # stationary: still N(0, 1)


def test_same_seed_same_field_for_two_planners_where_the_links_coincide(monkeypatch):
    """Two move sequences: MAP 0 hovers in both, MAPs 1 and 2 hover in one and climb and
    descend in the other. The innovations drawn are the same numbers; the links of MAP 0 and
    of the MBS (whose ends coincide in both runs) get the same field, the others do not."""
    cfg = ScenarioConfig().replace(**{**DISTANCE, "mobility.model": "group_random_waypoint"})
    fields, draws = [], []
    for moving in (False, True):
        rec = _Recorder(monkeypatch)
        env = VectorEnv(cfg, num_envs=4)
        env.reset(seed=21)
        out = []
        for t in range(8):
            moves = np.full((4, 3), 6)
            if moving:
                moves[:, 1:] = 2 if t % 2 == 0 else 3  # up, down
            env.step(moves)
            out.append((env.shadowing.map_state.copy(), env.shadowing.mbs_state.copy()))
        fields.append(out)
        draws.append(rec.draws)
        monkeypatch.undo()
    for a, b in zip(draws[0], draws[1], strict=True):  # a planner's moves draw no other numbers
        assert np.array_equal(a.shadow_map, b.shadow_map)
        assert np.array_equal(a.shadow_mbs, b.shadow_mbs)
        assert np.array_equal(a.fading_map, b.fading_map)
    for (map_a, mbs_a), (map_b, mbs_b) in zip(fields[0], fields[1], strict=True):
        assert np.array_equal(map_a[..., 0], map_b[..., 0])
        assert np.array_equal(mbs_a, mbs_b)
    assert not np.array_equal(fields[0][-1][0][..., 1:], fields[1][-1][0][..., 1:])


def test_the_field_restarts_with_the_episode(monkeypatch):
    rec = _Recorder(monkeypatch)
    cfg = ScenarioConfig(episode_length_slots=3).replace(**DISTANCE)
    env = VectorEnv(cfg, num_envs=2)
    env.reset(seed=5)
    for _ in range(4):
        env.step(np.full((2, 3), 6))
    # slot 4 is the first of the auto-reset episode: a fresh draw, not the AR(1) of the old one
    assert np.array_equal(env.shadowing.map_state, rec.draws[3].shadow_map)
    assert np.array_equal(env.shadowing.mbs_state, rec.draws[3].shadow_mbs)
    env.reset(seed=5)  # same seed: the same field again
    env.step(np.full((2, 3), 6))
    assert np.array_equal(env.shadowing.map_state, rec.draws[0].shadow_map)


def test_rollout_gets_the_correlated_field_through_the_environment():
    from mapopt.planning import rollout

    class Hover:
        def reset(self, state, rng):
            pass

        def act(self, state):
            return np.full(state.map_positions_m.shape[0], 6)

    cfg = ScenarioConfig().replace(**DISTANCE)
    rolled = rollout(Hover(), cfg, seed=2, steps=5).sum_rate_bps
    env = VectorEnv(cfg.replace(episode_length_slots=5), num_envs=1, auto_reset=False)
    env.reset(seed=2)
    by_hand = [env.step(np.full((1, 3), 6))[-1]["sum_rate_bps"][0] for _ in range(5)]
    assert np.array_equal(rolled, by_hand)
    independent = rollout(Hover(), ScenarioConfig(), seed=2, steps=5).sum_rate_bps
    assert rolled[0] == independent[0]  # the first slot draws the same shadowing
    assert not np.array_equal(rolled[1:], independent[1:])


def test_shadowing_field_without_shadowing_draws_leaves_draws_alone():
    cfg = ScenarioConfig().replace(
        **{**DISTANCE, "map_radio.shadowing_mode": "none", "mbs.shadowing_std_db": 0.0}
    )
    env = VectorEnv(cfg, num_envs=2)
    env.reset(seed=0)
    info = env.step(np.full((2, 3), 6))[-1]
    assert env.shadowing.map_state is None and env.shadowing.mbs_state is None
    assert np.isfinite(info["sum_rate_bps"]).all()
    field = ShadowingField(cfg)
    draws = ChannelDraws()
    assert field.advance(draws, np.zeros((1, 1, 3)), np.zeros((1, 1, 3))) == draws


# -- 2. the MBS band, per tier ---------------------------------------------------------------
_MAPS = np.array([[[50.0, 50.0, 30.0]]])
_UES = np.array(
    [
        [
            [50.0, 50.0, 1.5],
            [55.0, 52.0, 1.5],
            [180.0, 180.0, 1.5],
            [170.0, 20.0, 1.5],
            [20.0, 185.0, 1.5],
        ]
    ]
)


@pytest.mark.parametrize(
    "link_mode, mbs_mode",
    [
        ("full", None),
        ("full", "full"),
        ("full", "shared"),
        ("shared", None),
        ("shared", "shared"),
        ("shared", "full"),
    ],
)
def test_each_tier_uses_its_own_bandwidth_mode(link_mode, mbs_mode):
    """One MAP (no inter-cell interference), 2 UEs under it, 3 on the MBS, mean channel.

    By hand from the association SNRs: full band, R = B log2(1 + SNR / (xi (n - 1) SNR + 1));
    shared band, R = (B / n) log2(1 + SNR); n the UEs of the AP."""
    xi = 0.3
    cfg = ScenarioConfig(n_maps=1, n_ues=5).replace(
        **{
            "link.bandwidth_mode": link_mode,
            "mbs.bandwidth_mode": mbs_mode,
            "link.intra_cell_interference_factor": xi,
        }
    )
    state = NetworkModel(cfg).evaluate(_MAPS, _UES, np.full((1, 5), 1e12))
    assert state.serving.tolist() == [[0, 0, -1, -1, -1]]
    snr = np.array([state.snr[0, j, 0 if j < 2 else 1] for j in range(5)])
    tiers = {
        "map": (link_mode, cfg.map_radio.bandwidth_hz, 2),
        "mbs": (mbs_mode or link_mode, cfg.mbs.bandwidth_hz, 3),
    }
    for j in range(5):
        mode, band, n = tiers["map" if j < 2 else "mbs"]
        if mode == "full":
            expected = band * math.log2(1.0 + snr[j] / (xi * (n - 1) * snr[j] + 1.0))
        else:
            expected = band / n * math.log2(1.0 + snr[j])
        assert state.rate_bps[0, j] == pytest.approx(expected, rel=1e-12)
    # the same number through the public wrapper
    snap = evaluate_snapshot(_MAPS[0], _UES[0], np.full(5, 1e12), cfg)
    np.testing.assert_allclose(snap.rate_bps, state.rate_bps[0], rtol=1e-12)


def test_the_surrogate_shares_the_mbs_band_per_tier():
    demand = np.full((1, 5), 1e12)
    full = ScenarioConfig(n_maps=1, n_ues=5)
    shared_mbs = full.replace(**{"mbs.bandwidth_mode": "shared"})
    sur_full, sur_shared = SurrogateModel(full), SurrogateModel(shared_mbs)
    assert (sur_shared.shared, sur_shared.mbs_shared) == (False, True)
    assert (sur_full.shared, sur_full.mbs_shared) == (False, False)
    exact = [
        NetworkModel(c).evaluate(_MAPS, _UES, demand).sum_rate_bps[0] for c in (full, shared_mbs)
    ]
    smooth = [float(s.sum_rate(_MAPS, _UES, demand)[0]) for s in (sur_full, sur_shared)]
    # the MAP tier is unchanged: the two differ by the MBS UEs' lost band in both models
    assert smooth[0] - smooth[1] == pytest.approx(exact[0] - exact[1], rel=0.05)
    assert exact[0] > exact[1]


# -- 3. TR 36.777 Annex B air-to-ground models ------------------------------------------------
def _hand_p_los(d2: float, h: float, scenario: str) -> float:
    """Table B-1, written out again."""
    lh = math.log10(h)
    if scenario == "uma_av":
        if h > 100.0:
            return 1.0
        d1, p1 = max(460.0 * lh - 700.0, 18.0), 4300.0 * lh - 3800.0
    else:
        d1, p1 = max(294.05 * lh - 432.94, 18.0), 233.98 * lh - 0.95
    if d2 <= d1:
        return 1.0
    return d1 / d2 + math.exp(-d2 / p1) * (1.0 - d1 / d2)


def _hand_pl_los(d3: float, h: float, fc_ghz: float, scenario: str) -> float:
    """Table B-2, LoS rows."""
    if scenario == "uma_av":
        return 28.0 + 22.0 * math.log10(d3) + 20.0 * math.log10(fc_ghz)
    free = 20.0 * math.log10(40.0 * math.pi * d3 * fc_ghz / 3.0)
    return max(
        free, 30.9 + (22.25 - 0.5 * math.log10(h)) * math.log10(d3) + 20.0 * math.log10(fc_ghz)
    )


def _hand_pl_nlos(d3: float, h: float, fc_ghz: float, scenario: str) -> float:
    """Table B-2, NLoS rows."""
    lh, ld = math.log10(h), math.log10(d3)
    if scenario == "uma_av":
        return -17.5 + (46.0 - 7.0 * lh) * ld + 20.0 * math.log10(40.0 * math.pi * fc_ghz / 3.0)
    prime = 32.4 + (43.2 - 7.6 * lh) * ld + 20.0 * math.log10(fc_ghz)
    return max(_hand_pl_los(d3, h, fc_ghz, scenario), prime)


def _hand_sigma(h: float, scenario: str, los: bool) -> float:
    """Table B-3."""
    if scenario == "uma_av":
        return 4.64 * math.exp(-0.0066 * h) if los else 6.0
    return max(5.0 * math.exp(-0.01 * h), 2.0) if los else 8.0


HEIGHTS = [25.0, 40.0, 80.0, 100.0, 150.0, 300.0]
DISTANCES = [0.0, 5.0, 30.0, 150.0, 600.0, 3000.0]
SCENARIOS = ["uma_av", "umi_av"]


def test_hand_formulas_reproduce_numbers_worked_on_paper():
    # UMi-AV, h = 30 m: d1 = max(294.05 * 1.4771 - 432.94, 18) = 18, p1 = 344.67,
    # P(100 m) = 0.18 + exp(-100 / 344.67) * 0.82 = 0.7935
    assert _hand_p_los(100.0, 30.0, "umi_av") == pytest.approx(0.7935, abs=1e-4)
    # UMa-AV, h = 50 m: d1 = 81.53, p1 = 3505.6, P(500 m) = 0.16306 + 0.86707 * 0.83694
    assert _hand_p_los(500.0, 50.0, "uma_av") == pytest.approx(0.8888, abs=1e-4)
    # UMa-AV at 2 GHz, 100 m: LoS 28 + 44 + 6.02 = 78.02; NLoS (h 30 m) -17.5 + 35.66 * 2 + 38.44
    assert _hand_pl_los(100.0, 30.0, 2.0, "uma_av") == pytest.approx(78.02, abs=0.01)
    assert _hand_pl_nlos(100.0, 30.0, 2.0, "uma_av") == pytest.approx(92.28, abs=0.01)
    # UMi-AV at 28 GHz, 50 m, h 30 m: 30.9 + 21.51 * 1.699 + 28.94 = 96.39 beats FS 95.36
    assert _hand_pl_los(50.0, 30.0, 28.0, "umi_av") == pytest.approx(96.39, abs=0.01)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_los_probability_matches_table_b1_by_hand(scenario):
    d2, h = np.meshgrid(DISTANCES, HEIGHTS)
    got = channel.aerial_los_probability(d2, h, scenario)
    want = np.vectorize(lambda d, hh: _hand_p_los(d, hh, scenario))(d2, h)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    assert ((got > 0) & (got <= 1)).all()


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("fc_hz", [2e9, 28e9])
def test_path_losses_match_table_b2_by_hand(scenario, fc_hz):
    d3, h = np.meshgrid([23.0, 50.0, 150.0, 600.0, 3000.0], HEIGHTS)
    fc = fc_hz / 1e9
    los, nlos = channel.aerial_path_loss_db(d3, h, fc_hz, scenario)
    np.testing.assert_allclose(
        los, np.vectorize(lambda d, hh: _hand_pl_los(d, hh, fc, scenario))(d3, h), rtol=1e-12
    )
    np.testing.assert_allclose(
        nlos, np.vectorize(lambda d, hh: _hand_pl_nlos(d, hh, fc, scenario))(d3, h), rtol=1e-12
    )


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_shadowing_sigma_matches_table_b3_by_hand(scenario):
    h = np.array(HEIGHTS)
    for los, law in (
        (True, channel.aerial_los_shadowing_std_db),
        (False, channel.aerial_nlos_shadowing_std_db),
    ):
        np.testing.assert_allclose(
            law(h, scenario), [_hand_sigma(x, scenario, los) for x in HEIGHTS], rtol=1e-12
        )
        assert law(h, scenario).shape == h.shape


def test_unknown_tr36777_scenario_is_refused():
    with pytest.raises(ValueError, match=r"^scenario='rma_av' is invalid"):
        channel.aerial_los_probability(10.0, 30.0, "rma_av")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_tr36777_laws_build_the_same_numbers_in_casadi(scenario):
    d, h = ca.SX.sym("d"), ca.SX.sym("h")
    laws = {
        "p": channel.aerial_los_probability(d, h, scenario, xp=casadi_ops),
        "los": channel.aerial_path_loss_db(d, h, 28e9, scenario, xp=casadi_ops)[0],
        "nlos": channel.aerial_path_loss_db(d, h, 28e9, scenario, xp=casadi_ops)[1],
        "sl": channel.aerial_los_shadowing_std_db(h, scenario, xp=casadi_ops),
        "sn": channel.aerial_nlos_shadowing_std_db(h, scenario, xp=casadi_ops),
    }
    f = ca.Function("laws", [d, h], list(laws.values()))
    for dist in (30.0, 400.0):
        for height in (40.0, 150.0):
            got = [float(v) for v in f(dist, height)]
            want = [
                _hand_p_los(dist, height, scenario),
                _hand_pl_los(dist, height, 28.0, scenario),
                _hand_pl_nlos(dist, height, 28.0, scenario),
                _hand_sigma(height, scenario, True),
                _hand_sigma(height, scenario, False),
            ]
            np.testing.assert_allclose(got, want, rtol=1e-12)


def _tr_config(scenario: str, **changes) -> ScenarioConfig:
    return ScenarioConfig().replace(
        **{
            "min_altitude_m": 25.0,
            "map_radio.air_to_ground_model": f"tr36777_{scenario}",
            **changes,
        }
    )


def _geometry():
    """One MAP at (0, 0, h) per scenario row, UEs at horizontal distances on the x axis."""
    heights = np.array([30.0, 60.0, 110.0])
    d2 = np.array([0.0, 20.0, 80.0, 300.0])
    maps = np.zeros((3, 1, 3))
    maps[:, 0, 2] = heights
    ues = np.zeros((3, 4, 3))
    ues[:, :, 0] = d2
    ues[:, :, 2] = 1.5
    return heights, d2, maps, ues


def _gain(cfg: ScenarioConfig, d2: float, h: float) -> float:
    elev = math.degrees(math.atan2(h - 1.5, d2))
    inside = elev >= 90.0 - cfg.map_radio.aperture_deg / 2.0
    return cfg.map_radio.mainlobe_gain() if inside else cfg.map_radio.sidelobe_gain_dbi


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_map_links_mean_mode_mix_the_two_losses_by_p(scenario):
    cfg = _tr_config(scenario)
    heights, d2s, maps, ues = _geometry()
    n = np.array([[0.3, -1.2, 0.8, 2.0]] * 3)[..., None]  # (B, K, M) standard normals
    rx_mean, _ = NetworkModel(cfg).map_links(maps, ues)
    rx_shadow, _ = NetworkModel(cfg).map_links(maps, ues, ChannelDraws(shadow_map=n))
    fc = cfg.map_radio.carrier_hz / 1e9
    for b, h in enumerate(heights):
        for j, d2 in enumerate(d2s):
            d3 = math.hypot(d2, h - 1.5)
            p = _hand_p_los(d2, h, scenario)
            pl_los, pl_nlos = _hand_pl_los(d3, h, fc, scenario), _hand_pl_nlos(d3, h, fc, scenario)
            loss = p * pl_los + (1 - p) * pl_nlos
            sigma = math.hypot(
                p * _hand_sigma(h, scenario, True), (1 - p) * _hand_sigma(h, scenario, False)
            )
            base = cfg.map_radio.tx_power_dbm + _gain(cfg, d2, h) - loss
            assert rx_mean[b, j, 0] == pytest.approx(base, rel=1e-12)
            assert rx_shadow[b, j, 0] == pytest.approx(base - sigma * n[b, j, 0], rel=1e-12)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_map_links_random_mode_use_the_bernoulli_state(scenario):
    cfg = _tr_config(scenario, **{"link.los_mode": "random"})
    heights, d2s, maps, ues = _geometry()
    u = np.array([[0.05, 0.999, 0.5, 0.95]] * 3)[..., None]
    n = np.array([[1.0, -0.5, 0.25, -2.0]] * 3)[..., None]
    rx, _ = NetworkModel(cfg).map_links(maps, ues, ChannelDraws(shadow_map=n, los_uniform_map=u))
    fc = cfg.map_radio.carrier_hz / 1e9
    states = set()
    for b, h in enumerate(heights):
        for j, d2 in enumerate(d2s):
            d3 = math.hypot(d2, h - 1.5)
            los = u[b, j, 0] < _hand_p_los(d2, h, scenario)
            states.add(los)
            pl = (_hand_pl_los if los else _hand_pl_nlos)(d3, h, fc, scenario)
            loss = pl + _hand_sigma(h, scenario, los) * n[b, j, 0]
            want = cfg.map_radio.tx_power_dbm + _gain(cfg, d2, h) - loss
            assert rx[b, j, 0] == pytest.approx(want, rel=1e-12)
    assert states == {True, False}


def test_constant_and_no_shadowing_modes_apply_under_tr36777():
    heights, d2s, maps, ues = _geometry()
    n = np.ones((3, 4, 1))
    base, _ = NetworkModel(_tr_config("uma_av")).map_links(maps, ues)
    const = _tr_config("uma_av", **{"map_radio.shadowing_mode": "constant"})
    rx, _ = NetworkModel(const).map_links(maps, ues, ChannelDraws(shadow_map=n))
    # the p-mix of two equal sigmas sqrt(p^2 + (1 - p)^2) sigma
    p = np.vectorize(lambda d, h: _hand_p_los(d, h, "uma_av"))(d2s[None], heights[:, None])
    sigma = math.sqrt(12.0) * np.sqrt(p**2 + (1 - p) ** 2)
    np.testing.assert_allclose(base[..., 0] - rx[..., 0], sigma, rtol=1e-12)


# One law replaced: every consumer built on the TR 36.777 model moves (the one-law rule).
def _tr_consumers(scenario: str) -> dict[str, float]:
    cfg = _tr_config(scenario, n_ues=10, **{"traffic.demand_mean_bps": 1e12})
    maps = np.array([[50.0, 50.0, 30.0], [110.0, 150.0, 40.0], [150.0, 60.0, 55.0]])
    # UEs in and out of the apertures, some beyond the d1 of Table B-1 (so NLoS counts)
    xy = [(50, 55), (70, 60), (110, 150), (125, 160), (150, 60), (160, 70), (140, 50)]
    xy += [(20, 180), (190, 190), (100, 100)]
    ues = np.column_stack([np.array(xy, dtype=float), np.full(10, 1.5)])
    demand = np.full(10, 1e12)
    env = VectorEnv(cfg, num_envs=2)
    env.reset(seed=0)
    return {
        "evaluate_snapshot": evaluate_snapshot(maps, ues, demand, cfg).sum_rate_bps,
        "evaluate_snapshot_draws": evaluate_snapshot(
            maps, ues, demand, cfg, rng=np.random.default_rng(1)
        ).sum_rate_bps,
        "VectorEnv": float(env.step(np.full((2, 3), 6))[-1]["sum_rate_bps"].sum()),
        "surrogate": float(SurrogateModel(cfg).sum_rate(maps[None], ues[None], demand[None])[0]),
    }


def _scaled(law, factor):
    return lambda *a, **k: factor * law(*a, **k)


def _row_shifted(law, row, offset_db):
    """The path-loss law with one of its two rows (0 LoS, 1 NLoS) shifted."""

    def shifted(*a, **k):
        rows = list(law(*a, **k))
        rows[row] = rows[row] + offset_db
        return tuple(rows)

    return shifted


_DRAWS_ONLY = {"evaluate_snapshot_draws", "VectorEnv"}
# case -> (law name, replacement, consumers that must move; None: all of them)
_TR_LAWS = {
    "aerial_los_probability": ("aerial_los_probability", lambda f: _scaled(f, 0.5), None),
    "aerial_path_loss_db:los": ("aerial_path_loss_db", lambda f: _row_shifted(f, 0, 6.0), None),
    "aerial_path_loss_db:nlos": ("aerial_path_loss_db", lambda f: _row_shifted(f, 1, 6.0), None),
    "aerial_los_shadowing_std_db": (
        "aerial_los_shadowing_std_db",
        lambda f: _scaled(f, 1.5),
        _DRAWS_ONLY,
    ),
    "aerial_nlos_shadowing_std_db": (
        "aerial_nlos_shadowing_std_db",
        lambda f: _scaled(f, 1.5),
        _DRAWS_ONLY,
    ),
}


@pytest.mark.parametrize("case", list(_TR_LAWS))
def test_replacing_a_tr36777_law_changes_everything_built_on_it(case, monkeypatch):
    name, replacement, affected = _TR_LAWS[case]
    scenario = "umi_av"
    before = _tr_consumers(scenario)
    monkeypatch.setattr(channel, name, replacement(getattr(channel, name)))
    after = _tr_consumers(scenario)
    affected = set(before) if affected is None else affected
    for consumer in before:
        moved = abs(after[consumer] - before[consumer]) / abs(before[consumer])
        if consumer in affected:
            assert moved > 1e-6, f"{consumer} ignores channel.{case}"
        else:
            assert moved == 0.0, f"{consumer} moved under channel.{case}"


def test_the_al_hourani_default_reads_no_tr36777_law(monkeypatch):
    before = {
        "snap": evaluate_snapshot(_MAPS[0], _UES[0], np.full(5, 1e9)).sum_rate_bps,
        "draws": evaluate_snapshot(
            _MAPS[0], _UES[0], np.full(5, 1e9), rng=np.random.default_rng(0)
        ).sum_rate_bps,
    }
    for name, _, _ in _TR_LAWS.values():
        monkeypatch.setattr(channel, name, lambda *a, **k: 1 / 0)
    assert evaluate_snapshot(_MAPS[0], _UES[0], np.full(5, 1e9)).sum_rate_bps == before["snap"]
    again = evaluate_snapshot(_MAPS[0], _UES[0], np.full(5, 1e9), rng=np.random.default_rng(0))
    assert again.sum_rate_bps == before["draws"]


# -- 4. the whole realistic preset runs ---------------------------------------------------------
def test_realistic_preset_runs_an_episode_and_its_surrogate():
    cfg = ScenarioConfig.preset("realistic")
    rates = _rates(cfg, slots=5)
    assert np.isfinite(rates).all() and (rates > 0).all()
    assert np.array_equal(rates, _rates(cfg, slots=5))  # seeded: reproducible
    maps = np.array([[[50.0, 50.0, 40.0], [150.0, 150.0, 60.0], [60.0, 160.0, 90.0]]])
    ues = np.random.default_rng(0).uniform(0, 200, (1, 25, 3))
    ues[..., 2] = 1.5
    demand = np.full((1, 25), 1e9)
    exact = NetworkModel(cfg).evaluate(maps, ues, demand).sum_rate_bps[0]
    smooth = float(SurrogateModel(cfg).sum_rate(maps, ues, demand)[0])
    assert abs(smooth - exact) / exact < 0.15


# -- documentation ---------------------------------------------------------------------------
NEW_FIELDS = [
    "link.shadowing_correlation",
    "map_radio.shadowing_decorrelation_m",
    "mbs.shadowing_decorrelation_m",
    "mbs.bandwidth_mode",
    "map_radio.air_to_ground_model",
]


def test_every_new_field_is_documented_with_a_docstring_and_in_the_model_document():
    text = (ROOT / "docs" / "model.md").read_text()
    source = (ROOT / "mapopt" / "config.py").read_text()
    for dotted in NEW_FIELDS:
        assert f"`{dotted}`" in text, dotted
        name = dotted.split(".")[1]
        assert re.search(rf"^    {name}: .*\n    \"\"\"", source, re.M), name
    assert "ScenarioConfig.preset" in text


def test_model_document_contents_lists_every_numbered_section():
    text = (ROOT / "docs" / "model.md").read_text()
    headers = re.findall(r"^## (\d+)\. (.+)$", text, re.M)
    contents = re.findall(r"^(\d+)\. \[(.+?)\]\(#", text, re.M)
    assert [(int(n), t) for n, t in headers] == [(int(n), t) for n, t in contents]
