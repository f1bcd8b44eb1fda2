"""Smooth surrogate and static placement: fidelity to the exact model, optimality, inputs."""

from __future__ import annotations

import numpy as np
import pytest

from baselines import solve_snapshot
from baselines.snapshot import grid_points
from baselines.surrogate import SurrogateModel, SurrogateSettings
from mapopt import ScenarioConfig, evaluate_snapshot
from mapopt.kinematics import in_zone
from mapopt.scenario import deploy_ues


def _random_snapshots(cfg: ScenarioConfig, n: int, seed: int):
    """(n, K, 3) clustered UEs (the scenario's law) and (n, M, 3) MAPs, half near clusters."""
    rng = np.random.default_rng(seed)
    ues = deploy_ues(rng, n, cfg).positions_m(cfg.link.ue_height_m)
    lo, hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
    maps = rng.uniform(lo, hi, (n, cfg.n_maps, 3))
    near = n // 2
    maps[:near, :, :2] = ues[:near, : cfg.n_maps, :2] + rng.normal(0, 15, (near, cfg.n_maps, 2))
    maps[:near, :, 2] = rng.uniform(lo[2], 60.0, (near, cfg.n_maps))
    return ues, np.clip(maps, lo, hi)


@pytest.mark.parametrize(
    "n_maps, mode, min_corr, max_median_rel",
    [(1, "full", 0.99, 0.02), (3, "full", 0.975, 0.04), (3, "shared", 0.975, 0.10)],
)
def test_surrogate_tracks_the_exact_sum_rate(n_maps, mode, min_corr, max_median_rel):
    """The surrogate (its CasADi function) vs evaluate_snapshot (mean channel), 200 snapshots.

    Measured (seed 1): M=1 full corr 0.996, median rel. error 0.5 %; M=3 full
    0.983 / 2.4 %; M=3 shared 0.987 / 7.7 %. The largest errors are UEs just
    outside an aperture, where the smooth edge still gives them some rate.
    """
    cfg = ScenarioConfig(n_maps=n_maps).replace(**{"link.bandwidth_mode": mode})
    sur = SurrogateModel(cfg)
    ues, maps = _random_snapshots(cfg, 200, seed=1)
    demand = np.full(ues.shape[:2], cfg.traffic.demand_mean_bps)
    exact = np.array(
        [evaluate_snapshot(maps[b], ues[b], demand[b], cfg).sum_rate_bps for b in range(200)]
    )
    smooth = sur.sum_rate(maps, ues, demand)
    corr = np.corrcoef(smooth, exact)[0, 1]
    rel = np.abs(smooth - exact) / exact
    assert corr >= min_corr, corr
    assert np.median(rel) <= max_median_rel, np.median(rel)


@pytest.mark.parametrize("fading", [False, True])
@pytest.mark.parametrize("rule", ["coverage_max_snr", "max_snr", "max_rate"])
@pytest.mark.parametrize("mode", ["full", "shared"])
def test_batched_sum_rate_is_the_casadi_function(rule, mode, fading):
    """``sum_rate`` (one mapped evaluation of B scenarios) equals B calls of the NLP's function."""
    cfg = ScenarioConfig().replace(
        **{
            "link.association_rule": rule,
            "link.bandwidth_mode": mode,
            "link.intra_cell_interference_factor": 0.1,
        }
    )
    sur = SurrogateModel(cfg, fading=fading)
    ues, maps = _random_snapshots(cfg, 6, seed=2)
    demand = np.random.default_rng(0).uniform(0.5e9, 1.5e9, ues.shape[:2])
    mask = np.ones(ues.shape[:2], bool)
    mask[:, ::4] = False
    settings = SurrogateSettings(2.0, 1.5, 0.05)
    f = sur.casadi_function(cfg.n_maps, cfg.n_ues)
    snr, se, served = sur.mbs_terms(ues, demand)
    want = sur.sum_rate(maps, ues, demand, mask, settings)
    vec = settings.as_vector()
    got = [
        float(f(maps[b].T, ues[b].T, mask[b], demand[b], snr[b], se[b], served[b], vec, 1.0))
        for b in range(6)
    ]
    np.testing.assert_allclose(got, want, rtol=1e-9)


@pytest.mark.parametrize("fading", [False, True])
@pytest.mark.parametrize("mode", ["full", "shared"])
def test_grouped_surrogate_counts_a_group_as_its_members(mode, fading):
    """``grouped=True``: one column of size c is c co-located UEs, and 0/1 sizes are plain."""
    cfg = ScenarioConfig().replace(
        **{"link.bandwidth_mode": mode, "link.intra_cell_interference_factor": 0.1}
    )
    sur = SurrogateModel(cfg, fading=fading)
    ues, maps = _random_snapshots(cfg, 1, seed=3)
    u = ues[0, :4]  # four groups
    size = np.array([3.0, 1.0, 0.0, 5.0])
    members = np.repeat(u, size.astype(int), axis=0)  # their 9 members, one column each
    demand = cfg.traffic.demand_mean_bps
    vec = SurrogateSettings(2.0, 1.5, 0.05).as_vector()

    def value(f, pos, active):
        snr, se, served = sur.mbs_terms(pos, np.full(len(pos), demand))
        d = np.full(len(pos), demand)
        return float(f(maps[0].T, pos.T, active, d, snr, se, served, vec, 1.0))

    grouped = value(sur.casadi_function(cfg.n_maps, 4, grouped=True), u, size)
    plain = value(sur.casadi_function(cfg.n_maps, 9), members, np.ones(9))
    np.testing.assert_allclose(grouped, plain, rtol=1e-9)
    # a sum of sizes is not a sum of 0/1 UEs of the plain function: the leakage differs
    naive = value(sur.casadi_function(cfg.n_maps, 4), u, size)
    if mode == "shared":
        assert abs(naive - plain) > 1e-6 * abs(plain)
    ones = np.array([1.0, 0.0, 1.0, 1.0])
    np.testing.assert_allclose(
        value(sur.casadi_function(cfg.n_maps, 4, grouped=True), u, ones),
        value(sur.casadi_function(cfg.n_maps, 4), u, ones),
        rtol=1e-12,
    )
    with pytest.raises(ValueError, match="grouped"):
        sur.casadi_function(1, 1, grouped=1)


def test_fading_surrogate_tracks_the_expected_sum_rate():
    """``fading=True`` vs the Monte-Carlo mean of evaluate_snapshot under shadowing and fading.

    Measured (40 snapshots, M=3, 32 draws each): corr 0.98, bias -3 % (a lower
    bound: interferers' fading is bounded, shadowing ignored); the mean-channel
    rate is biased the other way (+5 %).
    """
    cfg = ScenarioConfig()
    sur = SurrogateModel(cfg, fading=True)
    ues, maps = _random_snapshots(cfg, 40, seed=1)
    demand = np.full(ues.shape[:2], cfg.traffic.demand_mean_bps)
    mc = np.array(
        [
            np.mean(
                [
                    evaluate_snapshot(
                        maps[b], ues[b], demand[b], cfg, rng=np.random.default_rng(s)
                    ).sum_rate_bps
                    for s in range(32)
                ]
            )
            for b in range(40)
        ]
    )
    smooth = sur.sum_rate(maps, ues, demand)
    assert np.corrcoef(smooth, mc)[0, 1] >= 0.97
    assert abs(np.mean(smooth / mc - 1.0)) <= 0.06
    with pytest.raises(ValueError, match="nakagami_m"):
        SurrogateModel(cfg.replace(**{"link.nakagami_m": 2.0}), fading=True)


def test_surrogate_settings_validate():
    with pytest.raises(ValueError, match="aperture_width_deg"):
        SurrogateSettings(aperture_width_deg=0.0)
    with pytest.raises(ValueError, match="min_scale"):
        SurrogateSettings(min_scale=float("nan"))


def _snapshot(cfg: ScenarioConfig, seed: int):
    ues = deploy_ues(np.random.default_rng(seed), 1, cfg).positions_m(cfg.link.ue_height_m)[0]
    return ues, np.full(ues.shape[0], cfg.traffic.demand_mean_bps)


@pytest.mark.parametrize("n_maps", [2, 3])
def test_nlp_never_worse_than_kmeans(n_maps):
    cfg = ScenarioConfig(n_maps=n_maps)
    gains = []
    for seed in range(10):
        ues, demand = _snapshot(cfg, seed)
        pos_k, res_k = solve_snapshot(ues, demand, cfg, method="kmeans", seed=seed)
        pos_n, res_n = solve_snapshot(ues, demand, cfg, method="nlp", seed=seed)
        assert pos_n.shape == (n_maps, 3) and in_zone(pos_n, cfg).all()
        assert res_n.sum_rate_bps >= res_k.sum_rate_bps
        gains.append(res_n.sum_rate_bps / res_k.sum_rate_bps)
    assert np.mean(gains) > 1.0  # the NLP does improve on the clustering targets


@pytest.mark.slow
def test_nlp_within_two_percent_of_the_grid_optimum():
    """M = 2, 10 seeded snapshots: "nlp" >= 0.98 x "grid" (20 m lattice, 7 altitudes).

    Measured: the worst ratio is 0.995, the mean 0.999; "nlp" beats the grid on
    some snapshots (it is not tied to the lattice).
    """
    cfg = ScenarioConfig(n_maps=2)
    ratios = []
    for seed in range(10):
        ues, demand = _snapshot(cfg, seed)
        _, res_n = solve_snapshot(ues, demand, cfg, method="nlp", seed=seed)
        _, res_g = solve_snapshot(ues, demand, cfg, method="grid", seed=seed)
        ratios.append(res_n.sum_rate_bps / res_g.sum_rate_bps)
    assert min(ratios) >= 0.98, ratios


def test_single_map_nlp_matches_the_grid():
    cfg = ScenarioConfig(n_maps=1)
    for seed in range(3):
        ues, demand = _snapshot(cfg, seed)
        _, res_n = solve_snapshot(ues, demand, cfg, method="nlp", seed=seed)
        _, res_g = solve_snapshot(ues, demand, cfg, method="grid", seed=seed)
        assert res_n.sum_rate_bps >= 0.98 * res_g.sum_rate_bps


def test_grid_is_exhaustive_on_its_lattice():
    """The grid result beats every lattice pair tried at random (it is the lattice optimum)."""
    cfg = ScenarioConfig(n_maps=2, n_ues=10)
    ues, demand = _snapshot(cfg, 4)
    pos, res = solve_snapshot(ues, demand, cfg, method="grid", grid_spacing_m=40.0)
    pts = grid_points(cfg, 40.0)
    assert any(np.allclose(pos[0], p) for p in pts) and any(np.allclose(pos[1], p) for p in pts)
    rng = np.random.default_rng(0)
    for _ in range(50):
        pair = pts[rng.choice(pts.shape[0], 2)]
        assert evaluate_snapshot(pair, ues, demand, cfg).sum_rate_bps <= res.sum_rate_bps + 1e-3


def test_result_is_the_exact_evaluation():
    cfg = ScenarioConfig()
    ues, demand = _snapshot(cfg, 0)
    pos, res = solve_snapshot(ues, demand, cfg, method="kmeans")
    again = evaluate_snapshot(pos, ues, demand, cfg)
    assert res.sum_rate_bps == again.sum_rate_bps
    assert pos.shape == (cfg.n_maps, 3)
    pos4, _ = solve_snapshot(ues[:, :2], demand, cfg, n_maps=4, method="kmeans")
    assert pos4.shape == (4, 3)


@pytest.mark.parametrize(
    "args, kwargs, field",
    [
        (([[0.0, 0.0]], [1e9]), {"method": "simplex"}, "method"),
        (([[np.nan, 0.0]], [1e9]), {}, "ue_positions_m"),
        (([[0.0, 0.0, 0.0, 0.0]], [1e9]), {}, "ue_positions_m"),
        (([[0.0, 0.0]], [1e9, 1e9]), {}, "demands_bps"),
        (([[0.0, 0.0]], [-1.0]), {}, "demands_bps"),
        (([[0.0, 0.0]], [np.nan]), {}, "demands_bps"),
        (([[0.0, 0.0]], [1e9]), {"n_maps": 0}, "n_maps"),
        (([[0.0, 0.0]], [1e9]), {"n_maps": 1.5}, "n_maps"),
        (([[0.0, 0.0]], [1e9]), {"n_maps": 3, "method": "grid"}, "n_maps"),
        (([[0.0, 0.0, 50.0]], [1e9]), {}, "ue_positions_m"),
        (([[0.0, 0.0]], [1e9]), {"config": "paper"}, "config"),
        (([[1e308, 0.0]], [1e9]), {}, r"ue_positions_m\[0\].*within"),
        (([[0.0, -2e6]], [1e9]), {"method": "kmeans"}, r"ue_positions_m\[0\]"),
        (([[0.0, 0.0]], [1e9]), {"seed": "1"}, "seed"),
        (([[0.0, 0.0]], [1e9]), {"n_random_starts": -1}, "n_random_starts"),
        (([[0.0, 0.0]], [1e9]), {"grid_spacing_m": 0.0}, "grid_spacing_m"),
        (([[0.0, 0.0]], [1e9]), {"grid_altitudes_m": []}, "grid_altitudes_m"),
        (([[0.0, 0.0]], [1e9]), {"grid_altitudes_m": [20.0, np.nan]}, "grid_altitudes_m"),
    ],
)
def test_bad_inputs_raise(args, kwargs, field):
    with pytest.raises(ValueError, match=field):
        solve_snapshot(*args, **kwargs)


@pytest.mark.parametrize("method", ["kmeans", "nlp"])
def test_no_ue_parks_the_maps(method):
    cfg = ScenarioConfig()
    pos, res = solve_snapshot(np.zeros((0, 2)), np.zeros(0), cfg, method=method)
    lo, hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
    centre = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]
    assert pos.tolist() == [centre] * cfg.n_maps and res.sum_rate_bps == 0.0


def test_numpy_scalars_are_numbers():
    ues = np.array([[40.0, 40.0], [150.0, 160.0]])
    a, _ = solve_snapshot(ues, np.full(2, 1e9), n_maps=np.int64(2), method="kmeans", seed=1)
    b, _ = solve_snapshot(ues, np.full(2, 1e9), n_maps=2, method="kmeans", seed=np.int32(1))
    assert np.array_equal(a, b)
    pts = grid_points(ScenarioConfig(), np.float32(50.0), np.array([20.0, 40.0]))
    assert np.array_equal(pts, grid_points(ScenarioConfig(), 50.0, (20.0, 40.0)))
