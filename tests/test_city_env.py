"""The city in the network model, the scenario and the environment (issue 26, step 2).

Off by default (the same numbers as before); on, every MAP link's LoS state is the
geometry's, NLoS links take the NLoS excess loss and shadowing, UEs stay in the streets,
MAPs out of the buildings (a move into one is held and counted as a violation), and a
city that leaves no room is refused naming the reason.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation import cli
from mapopt import ScenarioConfig, channel
from mapopt.city import inside_buildings, los_mask, redraw_inside, scenario_city
from mapopt.env import VectorEnv
from mapopt.network import ChannelDraws, NetworkModel

CITY = ScenarioConfig.preset("city")
MOVING = {
    "mobility.model": "group_random_waypoint",
    "mobility.ue_speed_mps": 3.0,  # faster than the paper's 0.8 m/s: more walls met
    "mobility.join_probability": 0.05,
    "mobility.leave_probability": 0.05,
    "mobility.max_ues": 30,
}


def _rollout(cfg: ScenarioConfig, steps: int, num_envs: int = 4, seed: int = 3):
    env = VectorEnv(cfg, num_envs=num_envs)
    env.reset(seed=seed)
    moves = np.random.default_rng(seed).integers(0, 7, (steps, num_envs, cfg.n_maps))
    for action in moves:
        ues = env.ues
        before = (env.map_positions_m.copy(), env.ue_positions_m(), ues.active.copy())
        before += (ues.offsets_m.copy(),)
        yield env, before, env.step(action)


# -- off: the paper, unchanged ----------------------------------------------------------------


def test_city_off_gives_the_default_configurations_numbers():
    """The city's other fields are inert while ``model='none'``: the same rollout."""
    off = ScenarioConfig().replace(**{"city.environment": "highrise", "city.seed": 7, **MOVING})
    base = ScenarioConfig().replace(**MOVING)
    assert off.city.model == "none" and scenario_city(off) is None
    for (_, _, a), (_, _, b) in zip(_rollout(off, 6), _rollout(base, 6), strict=True):
        for key in ("sum_rate_bps", "served_bps", "violations", "serving"):
            np.testing.assert_array_equal(a[-1][key], b[-1][key])
        np.testing.assert_array_equal(a[1], b[1])  # rewards
        np.testing.assert_array_equal(
            a[-1]["state"]["ue_positions_m"], b[-1]["state"]["ue_positions_m"]
        )
        assert a[-1]["network"].los is None
    # and the comparison can fail: the city on moves the numbers
    on = next(_rollout(CITY.replace(**MOVING), 1))[-1][-1]
    first = next(_rollout(base, 1))[-1][-1]
    assert not np.array_equal(on["sum_rate_bps"], first["sum_rate_bps"])


def test_the_city_preset_is_the_paper_with_the_generated_city_and_geometric_los():
    assert CITY == ScenarioConfig().replace(
        **{"city.model": "generated", "link.los_mode": "geometry"}
    )
    city = scenario_city(CITY)
    assert city is not None and len(city.heights_m) == 16  # urban: 4 x 4 lattice periods
    # the city's own seed: the same buildings whatever the run seed
    first, second = VectorEnv(CITY, 1), VectorEnv(CITY, 1)
    first.reset(seed=0), second.reset(seed=1)
    np.testing.assert_array_equal(first.model.city.heights_m, second.model.city.heights_m)
    other = scenario_city(CITY.replace(**{"city.seed": 1}))
    assert not np.array_equal(other.heights_m, city.heights_m)


# -- the network: LoS by geometry ------------------------------------------------------------


def test_every_links_los_flag_is_the_geometrys():
    cfg = CITY.replace(**MOVING)
    shares = []
    for env, _, (_, _, _, _, info) in _rollout(cfg, 12):
        state = info["state"]
        expected = los_mask(
            env.model.city,
            state["map_positions_m"][:, None, :, :],
            state["ue_positions_m"][:, :, None, :],
        )
        np.testing.assert_array_equal(info["network"].los, expected)
        shares.append(expected.mean())
    assert 0.05 < np.mean(shares) < 0.95  # both states occur: the check is not vacuous


def _behind_a_building(city):
    """A MAP low beside the tallest building and a UE behind it, and a clear pair."""
    b = int(np.argmax(city.heights_m))
    lo, hi = city.footprints_m[b].min(axis=0), city.footprints_m[b].max(axis=0)
    mid_y = 0.5 * (lo[1] + hi[1])
    low = min(0.5 * city.heights_m[b], 15.0)
    maps = np.array([[[lo[0] - 2.0, mid_y, low], [lo[0] - 2.0, mid_y, 1000.0]]])
    ues = np.array([[[hi[0] + 2.0, mid_y, 1.5]]])
    return maps, ues


def test_nlos_links_take_the_nlos_excess_loss_and_shadowing():
    model = NetworkModel(CITY)
    maps, ues = _behind_a_building(model.city)
    los = model.los_state(maps, ues)
    assert los.tolist() == [[[False, True]]]
    rx, _ = model.map_links(maps, ues)
    dx = maps[:, None, :, :] - ues[:, :, None, :]
    horiz, vert = np.hypot(dx[..., 0], dx[..., 1]), dx[..., 2]
    elev = channel.elevation_deg(horiz, vert)
    radio = CITY.map_radio
    _, _, eta_los, eta_nlos = radio.s_curve()
    fspl = channel.free_space_path_loss_db(np.hypot(horiz, vert), radio.carrier_hz)
    gain = channel.map_antenna_gain_dbi(
        elev, radio.aperture_deg, radio.mainlobe_gain(), radio.sidelobe_gain_dbi
    )
    expected = radio.tx_power_dbm + gain - fspl - np.where(los, eta_los, eta_nlos)
    np.testing.assert_allclose(rx, expected, rtol=0, atol=1e-9)
    # a unit shadowing normal adds each state's own sigma
    shadowed, _ = model.map_links(maps, ues, ChannelDraws(shadow_map=np.ones((1, 1, 2))))
    sigma = np.where(
        los,
        channel.elevation_shadowing_std_db(
            elev, radio.shadow_los_alpha_db, radio.shadow_los_beta_per_deg
        ),
        channel.elevation_shadowing_std_db(
            elev, radio.shadow_nlos_alpha_db, radio.shadow_nlos_beta_per_deg
        ),
    )
    np.testing.assert_allclose(rx - shadowed, sigma, rtol=0, atol=1e-9)


def test_a_city_with_the_s_curve_changes_no_link_budget():
    """``los_mode='mean'`` over a city: the buildings place UEs and MAPs, not the LoS."""
    model, plain = NetworkModel(CITY.replace(**{"link.los_mode": "mean"})), NetworkModel()
    maps, ues = _behind_a_building(model.city)
    np.testing.assert_array_equal(model.map_links(maps, ues)[0], plain.map_links(maps, ues)[0])
    assert model.evaluate(maps, ues, np.ones((1, 1))).los is None


def test_geometry_without_a_city_is_refused():
    with pytest.raises(ValueError, match=r"^link.los_mode='geometry' is invalid: .*needs a city"):
        ScenarioConfig().replace(**{"link.los_mode": "geometry"})


# -- the scenario and the environment: streets and buildings ---------------------------------


def test_ues_stay_in_the_streets_and_maps_out_of_the_buildings_over_an_episode():
    cfg = CITY.replace(**MOVING)
    held = walked = 0
    for env, (maps_before, ues_before, was_active, offsets), (_, _, _, _, info) in _rollout(
        cfg, 60, num_envs=6
    ):
        city = env.model.city
        ues = info["state"]["ue_positions_m"]
        assert not inside_buildings(city, ues[..., :2]).any()
        assert np.all((ues[..., :2] >= 0) & (ues[..., :2] <= cfg.area_size_m))
        # each walk of a UE present before and after is clear of the buildings (a ground
        # segment), not only its end; a UE that joined was drawn afresh
        stayed = was_active & info["state"]["ue_mask"]
        start, end = ues_before[stayed], ues[stayed]
        start[:, 2] = end[:, 2] = 0.0
        assert los_mask(city, start, end).all()
        maps = info["state"]["map_positions_m"]
        assert not inside_buildings(city, maps).any()
        assert los_mask(city, maps_before, maps).all()
        walked += int((np.linalg.norm(ues - ues_before, axis=-1)[stayed] > 0).sum())
        # only the wall rule changes a staying UE's offset from its centre
        held += int((np.any(env.ues.offsets_m != offsets, axis=-1) & stayed).sum())
    assert walked > 0 and held > 0  # the UEs walk, and some met a wall


def test_a_move_into_a_building_is_held_and_counted_as_a_violation():
    env = VectorEnv(CITY, num_envs=1)
    env.reset(seed=0)
    city = env.model.city
    maps, _ = _behind_a_building(city)
    start = np.array([[maps[0, 0, 0] - 1.0, maps[0, 0, 1], 20.0]] * 3)
    b = int(np.argmax(city.heights_m))
    assert city.heights_m[b] > 25.0  # the building towers over the MAP
    start[1, 1] -= 30.0  # the others well apart
    start[2, 1] += 30.0
    assert not inside_buildings(city, start).any()
    env.map_positions_m = start[None].copy()
    # MAP 0 flies +x into the wall; MAPs 1 and 2 hover
    _, _, _, _, info = env.step(np.array([[[5.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]]))
    np.testing.assert_array_equal(env.map_positions_m[0], start)
    assert info["violations"].tolist() == [[True, False, False]]
    # the way back out is free
    _, _, _, _, info = env.step(np.array([[[-5.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]]))
    assert info["violations"].tolist() == [[False, False, False]]
    np.testing.assert_allclose(env.map_positions_m[0, 0], start[0] - [5.0, 0.0, 0.0])


def test_maps_start_outside_the_buildings():
    env = VectorEnv(CITY.replace(**{"city.environment": "highrise"}), num_envs=64)
    env.reset(seed=0)
    assert not inside_buildings(env.model.city, env.map_positions_m).any()


# -- refusals -------------------------------------------------------------------------------


def _footprints(tmp_path, *boxes, height_m: float = 500.0) -> str:
    features = [
        {
            "type": "Feature",
            "properties": {"height_m": height_m},
            "geometry": {
                "type": "Polygon",
                "coordinates": [[[x0, y0], [x1, y0], [x1, y1], [x0, y1]]],
            },
        }
        for x0, y0, x1, y1 in boxes
    ]
    path = tmp_path / "city.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return str(path)


def _with(path: str) -> dict:
    return {"city.model": "footprints", "city.footprints_path": path}


def test_a_city_with_no_street_for_the_ues_is_refused(tmp_path):
    path = _footprints(tmp_path, (0.0, 0.0, 200.0, 199.5))  # a 0.5 m strip at the edge
    with pytest.raises(ValueError, match=r"no room for the UEs: 0\.00% of the square"):
        ScenarioConfig().replace(**_with(path))


def test_a_city_whose_roofs_hold_the_maps_zone_is_refused(tmp_path):
    # a 3 m street between x = 101 and 104 m: room for UEs, no lattice point for the MAPs
    path = _footprints(tmp_path, (0.0, 0.0, 101.0, 200.0), (104.0, 0.0, 200.0, 200.0))
    with pytest.raises(ValueError, match=r"no room for the MAPs: 0\.00% of the zone's lattice"):
        ScenarioConfig().replace(**_with(path))
    # the same city under a zone above its roofs is accepted
    cfg = ScenarioConfig(max_altitude_m=600.0).replace(**_with(path))
    assert len(scenario_city(cfg).heights_m) == 2


def test_the_redraws_give_up_where_the_streets_leave_no_room():
    city = scenario_city(CITY)
    inside = np.array([[100.0, 100.0]])  # a building's centre
    assert inside_buildings(city, inside).all()
    values, left = redraw_inside(city, inside, 0.0, lambda n: np.tile(inside, (n, 1)), 5)
    assert left.tolist() == [0]
    values, left = redraw_inside(city, inside, 0.0, lambda n: np.zeros((n, 2)), 5)
    assert left.size == 0 and values.tolist() == [[0.0, 0.0]]


@pytest.mark.parametrize(
    ("changes", "pattern"),
    [
        ({"city.model": "footprints"}, r"^city.footprints_path=None is invalid"),
        ({"city.footprints_path": "x.geojson"}, r"^city.footprints_path='x.geojson' is invalid"),
        ({"city.model": "osm"}, r"^city.model='osm' is invalid: must be one of none"),
        ({"city.environment": "rural"}, r"^city.environment='rural' is invalid"),
        ({"city.seed": -1}, r"^city.seed=-1 is invalid"),
    ],
)
def test_city_fields_are_validated_naming_the_field(changes, pattern):
    with pytest.raises(ValueError, match=pattern):
        ScenarioConfig().replace(**changes)


def test_a_missing_footprints_file_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"city.footprints_path=.* cannot read it"):
        ScenarioConfig().replace(**_with(str(tmp_path / "none.geojson")))


# -- the command line -----------------------------------------------------------------------


def test_compare_runs_the_city_preset(tmp_path, capsys):
    argv = ["compare", "--preset", "city", "--runs", "1", "--steps", "5"]
    argv += ["--policies", "hover,centralized", "--out", str(tmp_path), "--no-plots"]
    argv += ["--jobs", "1", "--no-progress", "--bound-slots", "0"]
    assert cli.main(argv) == 0
    assert "preset city" in capsys.readouterr().out


def test_set_reaches_the_city_section(capsys):
    argv = ["simulate", "--steps", "3", "--json"]
    assert cli.main(argv) == 0
    plain = json.loads(capsys.readouterr().out)["sum_rate_mbps"]
    argv += ["--set", "city.model=generated", "--set", "city.environment=dense_urban"]
    assert cli.main([*argv, "--set", "link.los_mode=geometry"]) == 0
    city = json.loads(capsys.readouterr().out)["sum_rate_mbps"]
    assert city > 0 and city != plain
