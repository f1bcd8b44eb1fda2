"""Each channel law has one implementation, the one in :mod:`mapopt.channel`, and it is what runs.

Replacing a law of ``mapopt.channel`` (monkeypatch) must change everything built
on it: :func:`mapopt.evaluate_snapshot`, :class:`mapopt.env.VectorEnv`, the
smooth surrogate and the snapshot and receding-horizon NLP objectives built from
it. Unpatched, the network's link budgets are compositions of direct
``mapopt.channel`` calls, and every law gives the same numbers whether it builds
numpy values or CasADi expressions (:mod:`baselines.casadi_ops`).
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np
import pytest

from baselines import casadi_ops
from baselines.receding_horizon import HorizonNLP
from baselines.snapshot import SnapshotNLP
from baselines.surrogate import SurrogateModel, SurrogateSettings
from mapopt import ScenarioConfig, channel, evaluate_snapshot
from mapopt.env import VectorEnv
from mapopt.network import NetworkModel, draw_channel
from mapopt.scenario import deploy_ues

# Few UEs with a demand no placement meets, so no sum-rate saturates at the demand.
CFG = ScenarioConfig(n_ues=10).replace(**{"traffic.demand_mean_bps": 3e9})
MAPS = np.array([[50.0, 50.0, 30.0], [110.0, 150.0, 40.0], [150.0, 60.0, 55.0]])
_IPOPT = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"}


def _ues(cfg: ScenarioConfig = CFG, n: int = 1, seed: int = 0) -> np.ndarray:
    return deploy_ues(np.random.default_rng(seed), n, cfg).positions_m(cfg.link.ue_height_m)


def _consumers() -> dict[str, float]:
    """One number from each piece of code that computes links, all on the same scenario."""
    ues = _ues()[0]
    demand = np.full(ues.shape[0], CFG.traffic.demand_mean_bps)
    out = {
        "evaluate_snapshot": evaluate_snapshot(MAPS, ues, demand, CFG).sum_rate_bps,
        "evaluate_snapshot_draws": evaluate_snapshot(
            MAPS, ues, demand, CFG, rng=np.random.default_rng(1)
        ).sum_rate_bps,
    }
    env = VectorEnv(CFG, num_envs=2)
    env.reset(seed=0)
    info = env.step(np.full((2, CFG.n_maps), 6))[-1]  # move index 6: hover
    out["VectorEnv"] = float(info["sum_rate_bps"].sum())

    settings = SurrogateSettings()
    out["surrogate"] = float(SurrogateModel(CFG).sum_rate(MAPS[None], ues[None], demand[None])[0])
    snap = SnapshotNLP(CFG, CFG.n_maps, ues.shape[0])
    snap.set_snapshot(ues, demand)
    snap.opti.set_value(snap.settings, settings.as_vector())
    out["snapshot_nlp"] = float(snap.opti.value(snap.opti.f, [snap.P == MAPS.T]))

    horizon = 2
    rh = HorizonNLP(CFG, CFG.n_maps, ues.shape[0], horizon, _IPOPT, move_weight=1e-4)
    ue_pred = np.stack([ues] * horizon)
    snr, se, served = rh.surrogate.mbs_terms(ue_pred, demand)
    sep = np.zeros((len(rh.pairs), horizon))
    active = np.ones(ues.shape[0])
    rh.set_parameters(MAPS, ue_pred, active, demand, snr, se, served, sep, settings)
    for x in rh.X:
        rh.opti.set_initial(x, MAPS.T)
    out["receding_horizon_nlp"] = float(rh.opti.value(rh.opti.f, rh.opti.initial()))
    return out


def _scaled(law: Callable, factor: float) -> Callable:
    return lambda *args, **kwargs: factor * law(*args, **kwargs)


def _shifted(law: Callable, offset_db: float) -> Callable:
    return lambda *args, **kwargs: law(*args, **kwargs) + offset_db


# law name -> (replacement, consumers that must change; the MBS-only law leaves the
# surrogate's MAP links alone but moves its MBS constants, hence every consumer)
PATCHES = {
    "los_probability": (lambda law: _scaled(law, 0.5), None),
    "free_space_path_loss_db": (lambda law: _shifted(law, 3.0), None),
    "umi_street_canyon_los_probability": (lambda law: _scaled(law, 0.0), None),
    "abg_path_loss_db": (lambda law: _shifted(law, 6.0), None),
    # shadowing is drawn only with a generator: the mean-channel consumers keep their value
    "elevation_shadowing_std_db": (
        lambda law: _scaled(law, 2.0),
        {"evaluate_snapshot_draws", "VectorEnv"},
    ),
}


@pytest.fixture(scope="module")
def unpatched() -> dict[str, float]:
    return _consumers()


@pytest.mark.parametrize("name", list(PATCHES))
def test_replacing_a_law_changes_everything_built_on_it(name, unpatched, monkeypatch):
    replacement, affected = PATCHES[name]
    monkeypatch.setattr(channel, name, replacement(getattr(channel, name)))
    patched = _consumers()
    affected = set(unpatched) if affected is None else affected
    for consumer, before in unpatched.items():
        rel = abs(patched[consumer] - before) / abs(before)
        if consumer in affected:
            assert rel > 1e-6, f"{consumer} ignores channel.{name}: {before} -> {patched[consumer]}"
        else:
            assert rel == 0.0, f"{consumer} moved under channel.{name}"
    monkeypatch.undo()
    assert _consumers() == unpatched  # nothing cached the replaced law


# -- unpatched: the link budgets are the laws ------------------------------------------
def _expected_links(cfg: ScenarioConfig, maps, ues, draws):
    """(rx_map (B, K, M), inside, rx_mbs (B, K)) composed from direct channel.py calls."""
    radio, mbs, link = cfg.map_radio, cfg.mbs, cfg.link
    a, b, eta_los, eta_nlos = radio.s_curve()
    rel = maps[:, None, :, :] - ues[:, :, None, :]
    horiz = np.linalg.norm(rel[..., :2], axis=-1)
    dist = np.maximum(np.linalg.norm(rel, axis=-1), link.min_distance_m)
    elev = channel.elevation_deg(horiz, rel[..., 2])
    p = channel.los_probability(elev, a, b)
    sig_los = channel.elevation_shadowing_std_db(
        elev, radio.shadow_los_alpha_db, radio.shadow_los_beta_per_deg
    )
    sig_nlos = channel.elevation_shadowing_std_db(
        elev, radio.shadow_nlos_alpha_db, radio.shadow_nlos_beta_per_deg
    )
    if radio.shadowing_mode == "constant":
        sig_los = sig_nlos = np.full(elev.shape, radio.constant_shadowing_std_db)
    if link.los_mode == "random":
        los = draws.los_uniform_map < p
        excess = np.where(los, eta_los, eta_nlos)
        sigma = np.where(los, sig_los, sig_nlos)
    else:
        excess = channel.los_mixture_db(p, eta_los, eta_nlos)
        sigma = channel.los_mixture_shadowing_std_db(p, sig_los, sig_nlos)
    if radio.shadowing_mode != "none":
        excess = excess + sigma * draws.shadow_map
    gain = channel.map_antenna_gain_dbi(
        elev, radio.aperture_deg, radio.mainlobe_gain(), radio.sidelobe_gain_dbi
    )
    loss = channel.free_space_path_loss_db(dist, radio.carrier_hz) + excess
    rx_map = radio.tx_power_dbm + gain - loss
    inside = channel.in_aperture(elev, radio.aperture_deg)

    rel_mbs = ues - np.asarray(cfg.mbs_position_m)
    d2 = np.linalg.norm(rel_mbs[..., :2], axis=-1)
    d3 = np.maximum(np.linalg.norm(rel_mbs, axis=-1), link.min_distance_m)
    f = mbs.carrier_hz
    pl_los = channel.abg_path_loss_db(d3, f, mbs.los_alpha, mbs.los_beta_db, mbs.los_gamma)
    pl_nlos = channel.abg_path_loss_db(d3, f, mbs.nlos_alpha, mbs.nlos_beta_db, mbs.nlos_gamma)
    p_mbs = {
        "los": np.ones(d2.shape),
        "nlos": np.zeros(d2.shape),
        "3gpp_umi": channel.umi_street_canyon_los_probability(d2),
    }[mbs.los_probability_model]
    if link.los_mode == "random":
        pl = np.where(draws.los_uniform_mbs < p_mbs, pl_los, pl_nlos)
    else:
        pl = channel.los_mixture_db(p_mbs, pl_los, pl_nlos)
    pl = pl + mbs.shadowing_std_db * draws.shadow_mbs
    rx_mbs = mbs.tx_power_dbm + mbs.antenna_gain_dbi - pl
    return rx_map, inside, rx_mbs


@pytest.mark.parametrize("g2g", ["3gpp_umi", "los", "nlos"])
@pytest.mark.parametrize("shadowing", ["elevation", "constant", "none"])
@pytest.mark.parametrize("los_mode", ["mean", "random"])
def test_link_budgets_are_direct_channel_calls(los_mode, shadowing, g2g):
    cfg = ScenarioConfig().replace(
        **{
            "link.los_mode": los_mode,
            "map_radio.shadowing_mode": shadowing,
            "mbs.los_probability_model": g2g,
        }
    )
    rng = np.random.default_rng(4)
    ues = _ues(cfg, n=16, seed=3)
    maps = rng.uniform(cfg.zone_low_m, cfg.zone_high_m, (16, cfg.n_maps, 3))
    maps[0, 0] = ues[0, 0] + [0.0, 0.0, 20.0]  # right above a UE: elevation 90 deg
    draws = draw_channel(rng, 16, cfg.n_ues, cfg.n_maps, cfg)
    model = NetworkModel(cfg)
    rx_map, inside = model.map_links(maps, ues, draws)
    rx_mbs = model.mbs_links(ues, draws)
    want_map, want_inside, want_mbs = _expected_links(cfg, maps, ues, draws)
    np.testing.assert_array_equal(inside, want_inside)
    assert inside.any() and not inside.all()
    np.testing.assert_allclose(rx_map, want_map, rtol=1e-12, atol=0)
    np.testing.assert_allclose(rx_mbs, want_mbs, rtol=1e-12, atol=0)


# -- one definition, numpy values and CasADi expressions ---------------------------------
ELEV = np.array([0.0, 5.0, 30.0, 44.999, 45.0, 45.0 - 1e-10, 60.0, 89.0, 90.0])
DIST = np.array([0.5, 1.0, 10.0, 18.0, 18.5, 36.0, 100.0, 250.0, 3000.0])
LAWS = {
    "free_space_path_loss_db": lambda x, xp: channel.free_space_path_loss_db(x, 28e9, xp=xp),
    "abg_path_loss_db": lambda x, xp: channel.abg_path_loss_db(x, 2e9, 3.5, 24.4, 1.9, xp=xp),
    "umi_street_canyon_los_probability": lambda x, xp: channel.umi_street_canyon_los_probability(
        x, xp=xp
    ),
    "los_probability": lambda x, xp: channel.los_probability(x / 40.0, 9.61, 0.16, xp=xp),
    "elevation_deg": lambda x, xp: channel.elevation_deg(x, 30.0, xp=xp),
    "elevation_shadowing_std_db": lambda x, xp: channel.elevation_shadowing_std_db(
        x / 40.0, 10.37, 0.05, xp=xp
    ),
    "los_mixture_db": lambda x, xp: channel.los_mixture_db(x / 3000.0, 1.0, 20.0, xp=xp),
    "los_mixture_shadowing_std_db": lambda x, xp: channel.los_mixture_shadowing_std_db(
        x / 3000.0, 4.0, 9.0, xp=xp
    ),
}


@pytest.mark.parametrize("name", list(LAWS))
def test_laws_build_the_same_numbers_in_numpy_and_casadi(name):
    law = LAWS[name]
    x = ca.SX.sym("x", DIST.size)
    f = ca.Function(name, [x], [law(x, casadi_ops)])
    got = np.asarray(f(DIST), float).ravel()
    np.testing.assert_allclose(got, law(DIST, np), rtol=1e-14, atol=1e-14)


def test_aperture_and_gain_build_the_same_switch_in_numpy_and_casadi():
    x = ca.SX.sym("x", ELEV.size)
    f = ca.Function(
        "gain",
        [x],
        [channel.map_antenna_gain_dbi(x, 90.0, 8.34, -10.0, xp=casadi_ops)],
    )
    want = channel.map_antenna_gain_dbi(ELEV, 90.0, 8.34, -10.0)
    np.testing.assert_array_equal(np.asarray(f(ELEV), float).ravel(), want)
    # the cone's edge, within the named tolerance, is inside
    assert want.tolist() == [-10.0, -10.0, -10.0, -10.0, 8.34, 8.34, 8.34, 8.34, 8.34]
    assert channel.APERTURE_EDGE_TOLERANCE_DEG > 1e-10
