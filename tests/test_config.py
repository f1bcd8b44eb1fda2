"""ScenarioConfig: the paper's defaults, validation messages, variants and serialisation."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from mapopt import (
    LinkConfig,
    MAPRadioConfig,
    MBSConfig,
    MobilityConfig,
    ObservationConfig,
    RewardConfig,
    ScenarioConfig,
    TrafficConfig,
)


def test_defaults_are_the_paper_scenario():
    # Section IV and Table I of the paper.
    cfg = ScenarioConfig()
    assert (cfg.n_maps, cfg.n_ues, cfg.clusters) == (3, 25, 3)
    assert cfg.cluster_radius_m == 25.0 and cfg.area_size_m == 200.0
    assert cfg.step_m == 5.0 and cfg.episode_length_slots == 300
    assert (cfg.mbs.carrier_hz, cfg.mbs.bandwidth_hz) == (2e9, 10e6)
    assert (cfg.map_radio.carrier_hz, cfg.map_radio.bandwidth_hz) == (28e9, 500e6)
    assert cfg.mbs.antenna_gain_dbi == 17.0 and cfg.map_radio.aperture_deg == 90.0
    assert (cfg.mbs.los_alpha, cfg.mbs.los_beta_db, cfg.mbs.los_gamma) == (2.0, 31.4, 2.1)
    assert (cfg.mbs.nlos_alpha, cfg.mbs.nlos_beta_db, cfg.mbs.nlos_gamma) == (3.5, 24.4, 1.9)
    radio = cfg.map_radio
    assert (radio.shadow_los_alpha_db, radio.shadow_los_beta_per_deg) == (10.37, 0.05)
    assert (radio.shadow_nlos_alpha_db, radio.shadow_nlos_beta_per_deg) == (35.85, 0.04)
    # Table I 'shadowing variance' 3 dB / 12 dB read as sigma^2.
    assert cfg.mbs.shadowing_std_db**2 == pytest.approx(3.0)
    assert radio.constant_shadowing_std_db**2 == pytest.approx(12.0)
    assert cfg.link.noise_psd_dbm_per_hz == -174.0 and cfg.link.nakagami_m == 1.0
    assert cfg.traffic.demand_mean_bps == 1e9
    assert (cfg.observation.max_neighbour_ues, cfg.observation.max_neighbour_maps) == (15, 3)
    # Recommended resolutions of the notes: urban preset (2), coverage rule (8), full band (9).
    assert radio.environment == "urban" and radio.s_curve() == (9.61, 0.16, 1.0, 20.0)
    assert cfg.link.association_rule == "coverage_max_snr"
    assert cfg.link.bandwidth_mode == "full"


def test_derived_geometry():
    cfg = ScenarioConfig()
    assert cfg.mbs_position_m == (100.0, 100.0, 25.0)
    assert cfg.zone_low_m == (0.0, 0.0, 10.0)
    assert cfg.zone_high_m == (200.0, 200.0, 120.0)
    assert cfg.zone_diagonal_m == pytest.approx(math.sqrt(200**2 + 200**2 + 110**2))
    moved = cfg.replace(**{"mbs.position_xy_m": (10.0, 20.0), "mbs.height_m": 30.0})
    assert moved.mbs_position_m == (10.0, 20.0, 30.0)
    assert cfg.replace(n_clusters=5).clusters == 5
    assert cfg.replace(**{"mobility.max_ues": 40}).ue_capacity == 40
    assert cfg.ue_capacity == 25


def test_s_curve_explicit_values_override_preset():
    radio = MAPRadioConfig(environment="highrise", los_b=0.5, eta_nlos_db=40.0)
    assert radio.s_curve() == (27.23, 0.5, 2.3, 40.0)


def test_config_is_frozen_and_replace_copies():
    cfg = ScenarioConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.n_maps = 4  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.link.bandwidth_mode = "shared"  # type: ignore[misc]
    new = cfg.replace(**{"link.bandwidth_mode": "shared", "n_maps": 4, "link.fading": False})
    assert new.link.bandwidth_mode == "shared" and new.n_maps == 4 and new.link.fading is False
    assert cfg.link.bandwidth_mode == "full" and cfg.n_maps == 3 and cfg.link.fading is True
    # untouched nested fields are kept
    assert new.link.noise_figure_db == cfg.link.noise_figure_db
    assert new.map_radio == cfg.map_radio


def test_replace_rejects_unknown_names():
    cfg = ScenarioConfig()
    with pytest.raises(ValueError, match="bogus"):
        cfg.replace(bogus=1)
    with pytest.raises(ValueError, match="bogus"):
        cfg.replace(**{"link.bogus": 1})
    with pytest.raises(ValueError, match="nosection"):
        cfg.replace(**{"nosection.x": 1})
    with pytest.raises(ValueError, match="n_maps"):
        cfg.replace(**{"n_maps.x": 1})


# ---------------------------------------------------------------------------
# out-of-range values: ValueError naming the field
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"n_maps": 0}, "n_maps"),
        ({"n_maps": -1}, "n_maps"),
        ({"n_maps": 2.5}, "n_maps"),
        ({"n_maps": True}, "n_maps"),
        ({"n_maps": "3"}, "n_maps"),
        ({"n_maps": np.float64(3.0)}, "n_maps"),
        ({"n_ues": -1}, "n_ues"),
        ({"n_clusters": 0}, "n_clusters"),
        ({"area_size_m": 0.0}, "area_size_m"),
        ({"area_size_m": math.nan}, "area_size_m"),
        ({"area_size_m": math.inf}, "area_size_m"),
        ({"area_size_m": "200"}, "area_size_m"),
        ({"area_size_m": 1e12}, "area_size_m"),
        ({"step_m": 1e-6}, "area_size_m"),
        ({"max_altitude_m": 1e12}, "max_altitude_m"),
        ({"cluster_radius_m": -1.0}, "cluster_radius_m"),
        ({"cluster_radius_m": 100.0}, "cluster_radius_m"),
        ({"max_altitude_m": 5.0}, "max_altitude_m"),
        ({"min_altitude_m": 50.0, "max_altitude_m": 40.0}, "max_altitude_m"),
        ({"min_altitude_m": 1.0}, "min_altitude_m"),
        ({"step_m": 0.0}, "step_m"),
        ({"slot_duration_s": -1.0}, "slot_duration_s"),
        ({"episode_length_slots": 0}, "episode_length_slots"),
        ({"link": "not a section"}, "link"),
        ({"mbs": LinkConfig()}, "mbs"),
        ({"mobility": MobilityConfig(max_ues=10)}, "mobility.max_ues"),
    ],
)
def test_scenario_out_of_range_names_field(kwargs, field):
    with pytest.raises(ValueError, match="^" + re.escape(field) + r"\b"):
        ScenarioConfig(**kwargs)


@pytest.mark.parametrize(
    ("cls", "kwargs", "field"),
    [
        (MAPRadioConfig, {"aperture_deg": 0.0}, "aperture_deg"),
        (MAPRadioConfig, {"aperture_deg": 180.0}, "aperture_deg"),
        (MAPRadioConfig, {"aperture_deg": -10.0}, "aperture_deg"),
        (MAPRadioConfig, {"bandwidth_hz": -500e6}, "bandwidth_hz"),
        (MAPRadioConfig, {"bandwidth_hz": 0.0}, "bandwidth_hz"),
        (MAPRadioConfig, {"carrier_hz": -1.0}, "carrier_hz"),
        (MAPRadioConfig, {"environment": "rural"}, "environment"),
        (MAPRadioConfig, {"shadowing_mode": "lognormal"}, "shadowing_mode"),
        (MAPRadioConfig, {"capacity_ues": 0}, "capacity_ues"),
        (MAPRadioConfig, {"los_a": 0.0}, "los_a"),
        (MBSConfig, {"bandwidth_hz": -10e6}, "bandwidth_hz"),
        (MBSConfig, {"los_probability_model": "rma"}, "los_probability_model"),
        (MBSConfig, {"position_xy_m": (1.0, 2.0, 3.0)}, "position_xy_m"),
        (MBSConfig, {"position_xy_m": (1.0, math.nan)}, "position_xy_m"),
        (MBSConfig, {"position_xy_m": "xy"}, "position_xy_m"),
        (MBSConfig, {"position_xy_m": 5.0}, "position_xy_m"),
        (LinkConfig, {"fading": 1}, "fading"),
        (LinkConfig, {"association_rule": "nearest"}, "association_rule"),
        (LinkConfig, {"bandwidth_mode": "bogus"}, "bandwidth_mode"),
        (LinkConfig, {"los_mode": "sometimes"}, "los_mode"),
        (LinkConfig, {"nakagami_m": 0.1}, "nakagami_m"),
        (LinkConfig, {"intra_cell_interference_factor": 1.5}, "intra_cell_interference_factor"),
        (LinkConfig, {"min_distance_m": 0.0}, "min_distance_m"),
        (TrafficConfig, {"demand_mean_bps": -1.0}, "demand_mean_bps"),
        (TrafficConfig, {"distribution": "pareto"}, "distribution"),
        (TrafficConfig, {"demand_mean_bps": 1e30}, "demand_mean_bps"),
        (MobilityConfig, {"pause_slots": np.int64(-1)}, "pause_slots"),
        (MobilityConfig, {"join_probability": 1.5}, "join_probability"),
        (MobilityConfig, {"model": "levy"}, "model"),
        (ObservationConfig, {"max_neighbour_ues": -1}, "max_neighbour_ues"),
        (ObservationConfig, {"sensing_range_m": 0.0}, "sensing_range_m"),
        (RewardConfig, {"delta_mode": "linear"}, "delta_mode"),
        (RewardConfig, {"kmeans_restarts": 0}, "kmeans_restarts"),
    ],
)
def test_section_out_of_range_names_field(cls, kwargs, field):
    with pytest.raises(ValueError, match="^" + re.escape(field) + r"\b"):
        cls(**kwargs)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"link.bandwidth_mode": "bogus"}, "link.bandwidth_mode"),
        ({"link.association_rule": "nearest"}, "link.association_rule"),
        ({"map_radio.aperture_deg": 0.0}, "map_radio.aperture_deg"),
        ({"map_radio.aperture_deg": 180.0}, "map_radio.aperture_deg"),
        ({"map_radio.environment": "rural"}, "map_radio.environment"),
        ({"mbs.bandwidth_hz": -1.0}, "mbs.bandwidth_hz"),
        ({"traffic.demand_mean_bps": 0.0}, "traffic.demand_mean_bps"),
        ({"traffic.demand_unit_bps": 1e-12}, "traffic.demand_mean_bps"),
        ({"mbs.position_xy_m": [1.0, 2.0, 3.0]}, "mbs.position_xy_m"),
        ({"n_maps": 0}, "n_maps"),
        ({"max_altitude_m": 5.0}, "max_altitude_m"),
    ],
)
def test_replace_out_of_range_names_dotted_field(changes, field):
    with pytest.raises(ValueError, match="^" + re.escape(field) + r"\b"):
        ScenarioConfig().replace(**changes)


def test_sensing_range_may_be_infinite():
    assert ObservationConfig(sensing_range_m=math.inf).sensing_range_m == math.inf


# ---------------------------------------------------------------------------
# serialisation
# ---------------------------------------------------------------------------


def _variant() -> ScenarioConfig:
    return ScenarioConfig().replace(
        **{
            "n_maps": 4,
            "n_ues": 30,
            "mbs.position_xy_m": (20.0, 180.0),
            "map_radio.environment": "dense_urban",
            "map_radio.mainlobe_gain_dbi": 10.0,
            "link.bandwidth_mode": "shared",
            "mobility.model": "group_random_waypoint",
            "mobility.max_ues": 35,
            "observation.sensing_range_m": 80.0,
        }
    )


@pytest.mark.parametrize("cfg", [ScenarioConfig(), _variant()])
def test_to_dict_from_dict_round_trip(cfg):
    data = cfg.to_dict()
    assert isinstance(data["link"], dict) and data["n_maps"] == cfg.n_maps
    assert ScenarioConfig.from_dict(data) == cfg
    # and through JSON (tuples become lists, inf becomes Infinity)
    assert ScenarioConfig.from_dict(json.loads(json.dumps(data))) == cfg


def test_from_dict_partial_uses_defaults():
    cfg = ScenarioConfig.from_dict({"n_maps": 5, "link": {"bandwidth_mode": "shared"}})
    assert cfg.n_maps == 5 and cfg.link.bandwidth_mode == "shared"
    assert cfg.link.noise_figure_db == ScenarioConfig().link.noise_figure_db


def test_from_dict_refuses_unknown_keys():
    with pytest.raises(ValueError, match="bogus"):
        ScenarioConfig.from_dict({"bogus": 1})
    with pytest.raises(ValueError, match="bogus"):
        ScenarioConfig.from_dict({"link": {"bogus": 1}})
    with pytest.raises(ValueError, match=r"link\.bandwidth_mode"):
        ScenarioConfig.from_dict({"link": {"bandwidth_mode": "bogus"}})
    with pytest.raises(ValueError, match="n_maps"):
        ScenarioConfig.from_dict({"n_maps": 0})


def test_from_dict_refuses_a_section_that_is_not_a_mapping():
    # Construction promises a ValueError naming the field for every bad input.
    with pytest.raises(ValueError, match=r"^link=3 is invalid: must be a mapping"):
        ScenarioConfig.from_dict({"link": 3})
    with pytest.raises(ValueError, match=r"^data=\[\] is invalid: must be a mapping"):
        ScenarioConfig.from_dict([])


def test_from_dict_takes_json_lists_as_tuples():
    cfg = ScenarioConfig.from_dict({"mbs": {"position_xy_m": [20, 180.5]}})
    assert cfg.mbs.position_xy_m == (20, 180.5) and isinstance(cfg.mbs.position_xy_m, tuple)
    assert cfg.mbs_position_m == (20.0, 180.5, 25.0)
