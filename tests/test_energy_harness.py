"""Propulsion energy in the comparison harness, and ``--preset`` in every command."""

from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats

from baselines.simple import HoverPlanner
from evaluation import cli, harness, store
from evaluation.harness import (
    planner_seed,
    run_energy_j,
    run_episode,
    run_sweep,
    scenario_seed,
    summarise,
)
from evaluation.store import load_run
from mapopt import ScenarioConfig
from mapopt.config import PRESETS
from mapopt.energy import RotaryWingConfig, slot_energy_j
from mapopt.planning import rollout

CFG = ScenarioConfig(area_size_m=100.0, max_altitude_m=60.0, n_ues=8).replace(
    **{"mobility.model": "group_random_waypoint"}
)
RUNS, STEPS, SEED = 2, 5, 3
TINY = ["--area-m", "100", "--ues", "8", "--steps", "5", "--runs", "2", "--no-progress"]


def _sweep(out, policies=("hover", "random"), **kw):
    kw.setdefault("progress", False)
    kw.setdefault("plots", False)
    return run_sweep(CFG, list(policies), runs=RUNS, steps=STEPS, seed=SEED, out_dir=out, **kw)


def _fails_cleanly(capsys, argv):
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    assert rc == 2, (argv, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, (argv, err)
    assert lines[0].startswith("mapopt: error: ") and "Traceback" not in err + out
    return lines[0]


# -- energy ----------------------------------------------------------------------------------


@pytest.mark.parametrize("slot_s", [1.0, 0.5])
def test_hover_rollout_costs_hover_power_times_time(slot_s):
    cfg = CFG.replace(slot_duration_s=slot_s)
    run = rollout(HoverPlanner(), cfg, 11, STEPS)
    energy_j = run_energy_j({"map_positions_m": run.map_positions_m}, cfg)
    assert energy_j.shape == (STEPS, cfg.n_maps)
    hover_w = RotaryWingConfig().hover_power_w
    assert hover_w == pytest.approx(168.48, abs=0.01)
    assert abs(energy_j.sum() - STEPS * cfg.n_maps * hover_w * slot_s) < 1e-9
    assert np.allclose(energy_j, hover_w * slot_s, rtol=0, atol=1e-12)


def test_hover_sweep_scores_hover_energy(tmp_path):
    s = _sweep(tmp_path, ["hover"]).policies["hover"]
    hover_kj = STEPS * RotaryWingConfig().hover_power_w * CFG.slot_duration_s / 1e3
    assert abs(s.energy_per_map_kj - hover_kj) < 1e-12
    assert s.energy_by_map_kj == pytest.approx([hover_kj] * CFG.n_maps, abs=1e-12)
    assert s.energy_per_map_ci95_kj == pytest.approx(0.0, abs=1e-12)  # same in every run


def test_bits_per_joule_by_hand(tmp_path):
    summary = _sweep(tmp_path)
    dt = CFG.slot_duration_s
    for policy in ("hover", "random"):
        bpj, kj = [], []
        for r in range(RUNS):
            arrays = load_run(tmp_path, policy, r)
            energy_j = slot_energy_j(arrays["map_positions_m"], dt)  # (T, M)
            bits = float(np.sum(arrays["sum_rate_bps"])) * dt
            bpj.append(bits / float(energy_j.sum()))
            kj.append(float(energy_j.sum(axis=0).mean()) / 1e3)
        s = summary.policies[policy]
        assert s.bits_per_joule == pytest.approx(np.mean(bpj), rel=1e-12)
        assert s.bits_per_joule_ci95 == pytest.approx(
            stats.t.ppf(0.975, RUNS - 1) * np.std(bpj, ddof=1) / np.sqrt(RUNS), rel=1e-9
        )
        assert s.energy_per_map_kj == pytest.approx(np.mean(kj), rel=1e-12)
    # the stored positions are the rollout's: the energy of run 0 is that of the episode
    run = run_episode(
        harness.parse_policy("random").make(),
        CFG,
        scenario_seed(SEED, 0),
        planner_seed(SEED, 0),
        STEPS,
    )
    stored = load_run(tmp_path, "random", 0)
    np.testing.assert_array_equal(run_energy_j(stored, CFG), run_energy_j(vars(run), CFG))


def test_summary_json_and_csv_carry_the_energy(tmp_path):
    summary = _sweep(tmp_path, preset="paper")
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["preset"] == "paper"
    assert RotaryWingConfig(**data["energy_model"]) == RotaryWingConfig()
    assert json.loads((tmp_path / "sweep.json").read_text())["preset"] == "paper"
    for policy, scores in summary.policies.items():
        entry = data["policies"][policy]
        for key in ("energy_per_map_kj", "energy_per_map_ci95_kj", "bits_per_joule"):
            assert entry[key] == getattr(scores, key) and entry[key] >= 0
        assert entry["energy_per_map_kj"] > 0 and entry["bits_per_joule"] > 0
        assert len(entry["energy_by_map_kj"]) == CFG.n_maps
    with open(tmp_path / "per_slot.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {"energy_j_mean", "energy_j_ci95"} <= set(rows[0])
    for policy in ("hover", "random"):
        per_run = np.stack(
            [run_energy_j(load_run(tmp_path, policy, r), CFG).sum(axis=1) for r in range(RUNS)]
        )  # (runs, T): all MAPs together, J
        column = [float(row["energy_j_mean"]) for row in rows if row["policy"] == policy]
        assert column == pytest.approx(per_run.mean(axis=0).tolist(), rel=1e-12)
    table = summary.table()
    assert "kJ/MAP" in table and "Mbit/J" in table


def test_the_energy_model_needs_no_new_runs(tmp_path):
    _sweep(tmp_path)
    climb = summarise(tmp_path, CFG, ["random"], RUNS, STEPS, SEED).policies["random"]
    flat_model = RotaryWingConfig(vertical_model="none")
    flat = summarise(tmp_path, CFG, ["random"], RUNS, STEPS, SEED, flat_model).policies["random"]
    assert flat.energy_per_map_kj <= climb.energy_per_map_kj
    assert flat.sum_rate_mbps == climb.sum_rate_mbps
    with pytest.raises(ValueError, match="energy_model"):
        _sweep(tmp_path / "bad", energy_model="climb_only")


# -- the command line --------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["compare", "simulate", "snapshot", "train", "reproduce"])
def test_an_unknown_preset_is_one_line_and_exit_2(capsys, tmp_path, command):
    argv = [command, "--preset", "mars"]
    if command == "snapshot":
        argv.insert(1, str(tmp_path / "ues.csv"))
    line = _fails_cleanly(capsys, argv)
    assert "--preset" in line and all(name in line for name in PRESETS), line


def test_preset_paper_gives_the_numbers_of_no_flag(capsys, tmp_path):
    base = ["compare", *TINY, "--policies", "hover,random", "--jobs", "1", "--no-plots", "--json"]
    results = []
    for name, extra in (("none", []), ("paper", ["--preset", "paper"])):
        assert cli.main([*base, *extra, "--out", str(tmp_path / name)]) == 0
        results.append(json.loads(capsys.readouterr().out))
    plain, paper = results
    assert plain["config"] == paper["config"] and paper["preset"] == plain["preset"] == "paper"
    for policy in ("hover", "random"):
        a, b = plain["policies"][policy], paper["policies"][policy]
        for key in a:
            if not key.startswith("decision_ms"):
                assert a[key] == b[key], key
    simulate = ["simulate", "--steps", "3", "--ues", "6", "--json"]
    assert cli.main(simulate) == 0
    one = json.loads(capsys.readouterr().out)
    assert cli.main([*simulate, "--preset", "paper"]) == 0
    assert json.loads(capsys.readouterr().out) == one and one["preset"] == "paper"


def test_preset_realistic_is_recorded_and_options_apply_on_top(capsys, tmp_path):
    out = tmp_path / "real"
    argv = ["compare", *TINY, "--preset", "realistic", "--policies", "hover", "--jobs", "1"]
    argv += ["--no-plots", "--energy-vertical-model", "signed", "--out", str(out)]
    assert cli.main(argv) == 0
    assert "preset realistic" in capsys.readouterr().out
    data = json.loads((out / "summary.json").read_text())
    assert data["preset"] == "realistic" and data["energy_model"]["vertical_model"] == "signed"
    assert json.loads((out / "sweep.json").read_text())["preset"] == "realistic"
    expected = ScenarioConfig.preset("realistic").replace(
        n_ues=8,
        area_size_m=100.0,
        episode_length_slots=5,
        **{"mobility.model": "group_random_waypoint"},
    )
    assert store.config_from_json(data["config"]) == expected


def test_train_takes_the_preset_into_its_scenario():
    parser = cli.build_parser()
    args = parser.parse_args(["train", "--algo", "da-ppo", "--preset", "realistic"])
    cfg = cli._train_config_from(args)
    assert cfg.scenario == ScenarioConfig.preset("realistic")
    assert cfg.scenario_preset == "realistic" and cfg.to_dict()["scenario_preset"] == "realistic"
    args = parser.parse_args(["train", "--algo", "da-ppo", "--episode-slots", "7"])
    cfg = cli._train_config_from(args)
    assert cfg.scenario == ScenarioConfig(episode_length_slots=7)
    assert cfg.scenario_preset == "paper"
    args = parser.parse_args(["train", "--algo", "da-ppo", "--neighbour-ues", "18"])
    cfg = cli._train_config_from(args)
    assert cfg.scenario == ScenarioConfig().replace(**{"observation.max_neighbour_ues": 18})
    args = parser.parse_args(["train", "--algo", "da-ppo", "--delta-mode", "none"])
    cfg = cli._train_config_from(args)
    assert cfg.scenario == ScenarioConfig().replace(**{"reward.delta_mode": "none"})
    assert cfg.init_from is None
    args = parser.parse_args(["train", "--algo", "da-ppo", "--init-from", "runs/a/policy.pt"])
    assert cli._train_config_from(args).init_from == "runs/a/policy.pt"
    # a resumed run: its recorded preset, or (older checkpoints) the one its scenario is
    old = SimpleNamespace(scenario_preset=None, scenario=ScenarioConfig(episode_length_slots=7))
    assert cli._resumed_preset("paper", old) == "paper"
    assert cli._resumed_preset("realistic", old) is None
    assert cli._resumed_preset(None, SimpleNamespace(scenario_preset="realistic")) == "realistic"


def test_reproduce_takes_the_preset(tmp_path, capsys):
    """reproduce.json records the settings the command line gave (figure 3: no sweep)."""
    import dataclasses

    from evaluation.study import StudySettings

    def recorded(*extra):
        out = tmp_path / "-".join(extra or ("none",))
        argv = ["reproduce", "--figures", "3", *extra, "--no-progress", "--out", str(out)]
        assert cli.main(argv) == 0, capsys.readouterr().err
        return json.loads((out / "reproduce.json").read_text())["settings"]

    plain = json.loads(json.dumps(dataclasses.asdict(StudySettings(figures=("3",)))))
    assert recorded("--preset", "paper") == recorded() == plain
    assert recorded("--preset", "realistic") == {**plain, "preset": "realistic"}
