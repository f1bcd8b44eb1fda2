"""``mapopt robustness`` (``evaluation.study``) and the presets of reproduce: paired
statistics, the flip rule, the claims' verdicts, the retrained DA-PPO by name, bad input,
and tiny runs end to end."""

from __future__ import annotations

import json
import re
import shlex
import shutil
import tomllib
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest

from evaluation import cli, plots, stats, study
from evaluation.harness import COST_MODEL
from evaluation.policies import available, parse_policy
from evaluation.stats import FAILS, HOLDS, UNSEPARATED
from evaluation.store import loads_json
from mapopt.config import ScenarioConfig

DECL = tomllib.loads(files("evaluation").joinpath("studies", "robustness.toml").read_text())
CLAIMS = [c["key"] for c in DECL["claims"]]
SIDES = ("paper", "realistic")
RETRAINED = "da-ppo-realistic"
DA, SA = "da-ppo", "sa-ppo"  # the DA-PPO and SA-PPO the sides draw
FIGURES = ("robustness_planners", "robustness_claims", "robustness_grid")
QUIET = {"progress": False, "log": lambda _text: None}

# Smaller than --quick: the long sweep and one grid cell, a few slots each.
TINY_ARGV = [
    "--runs", "2", "--steps", "8", "--grid-runs", "2", "--grid-steps", "4",
    "--grid-maps", "2", "--grid-ues", "10", "--grid-speeds", "3", "--jobs", "1",
]  # fmt: skip
TINY = study.study_settings(
    "robustness",
    quick=True,
    runs=2,
    steps=8,
    grid_runs=2,
    grid_steps=4,
    grid_maps=(2,),
    grid_ues=(10,),
    grid_speeds=(3.0,),
    jobs=1,
)


def tiny_checkpoint(path: Path, preset: str = "realistic") -> Path:
    """A small untrained DA-PPO policy, written with the training code's own functions."""
    import dataclasses

    import torch

    from learned.model import ActorCritic, ModelConfig
    from learned.policy import make_checkpoint, save_checkpoint
    from learned.train import TrainConfig

    model_cfg = dataclasses.replace(
        ModelConfig.for_algorithm("da-ppo"), embed_dim=8, hidden_sizes=(8,)
    )
    cfg = TrainConfig(algo="da-ppo", scenario=ScenarioConfig.preset(preset), model=model_cfg)
    torch.manual_seed(0)
    ckpt = make_checkpoint(
        kind="policy",
        model=ActorCritic(model_cfg),
        algo="da-ppo",
        scenario_config=cfg.scenario,
        train_config=cfg.to_dict(),
        seed=0,
        updates_done=1,
        runs_done=1,
        agent_steps=1,
        training_wall_s=0.0,
        final_metrics={},
        commit=None,
    )
    return save_checkpoint(ckpt, path)


def _checkpoints(where: Path, retrained: bool) -> Path:
    """learned/checkpoints as shipped, with (a tiny) or without da-ppo-realistic.pt."""
    import learned.policy

    where.mkdir(parents=True, exist_ok=True)
    for name in ("da-ppo.pt", "da-ppo-paper.pt", "sa-ppo.pt", "sa-ppo-paper.pt"):
        shutil.copyfile(learned.policy.CHECKPOINT_DIR / name, where / name)
    if retrained:
        tiny_checkpoint(where / "da-ppo-realistic.pt")
    return where


def _tree(where: Path) -> dict[str, tuple[int, bytes]]:
    return {str(p): (p.stat().st_mtime_ns, p.read_bytes()) for p in where.rglob("*") if p.is_file()}


# -- the retrained DA-PPO by name ------------------------------------------------------------


def test_retrained_policy_loads_by_path_and_by_name(tmp_path, monkeypatch):
    import learned.policy
    from learned.policy import SHIPPED, load_policy

    path = tiny_checkpoint(tmp_path / "x.pt")
    by_path = load_policy(path, greedy=False)
    assert by_path.algo == "da-ppo" and by_path.metadata["algo"] == "da-ppo"
    assert by_path.config == ScenarioConfig.preset("realistic")
    assert SHIPPED["da-ppo-realistic"] == "da-ppo-realistic.pt"
    monkeypatch.setattr(learned.policy, "CHECKPOINT_DIR", tmp_path)
    with pytest.raises(FileNotFoundError, match="mapopt train --algo da-ppo --preset realistic"):
        load_policy("da-ppo-realistic")
    (tmp_path / "da-ppo-realistic.pt").write_bytes(path.read_bytes())
    by_name = load_policy("da-ppo-realistic")
    assert by_name.algo == "da-ppo" and by_name.greedy  # the algo comes from the checkpoint
    assert by_name.metadata["scenario_config"] == by_path.metadata["scenario_config"]


def test_retrained_policy_is_unavailable_until_shipped(tmp_path, monkeypatch):
    import learned.policy

    monkeypatch.setattr(learned.policy, "CHECKPOINT_DIR", tmp_path)
    policy = "da-ppo-realistic:greedy=false"
    why = available([policy])[policy]
    assert why is not None and "not available" in why and "\n" not in why
    assert parse_policy(policy).options == {"greedy": False}
    tiny_checkpoint(tmp_path / "da-ppo-realistic.pt")
    assert available([policy])[policy] is None
    assert parse_policy(policy).make().algo == "da-ppo"
    assert study.label(policy) == "DA-PPO retrained, realistic (sampled)"
    assert COST_MODEL.run_cpu_s(policy, 3, 25, 100) == COST_MODEL.run_cpu_s("da-ppo", 3, 25, 100)


def test_compare_names_a_missing_retrained_policy_in_one_line(capsys, tmp_path, monkeypatch):
    import learned.policy

    monkeypatch.setattr(learned.policy, "CHECKPOINT_DIR", tmp_path)
    argv = ["compare", "--runs", "1", "--steps", "1", "--jobs", "1", "--no-progress"]
    rc = cli.main([*argv, "--policies", "da-ppo-realistic:greedy=false", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "da-ppo-realistic" in err[0], err


# -- reproduce's preset -------------------------------------------------------------------


@pytest.mark.parametrize(
    "args",
    [("moving", 1000), ("static", 300), ("moving", 300, 2, 10, 3.0), ("moving", 100, 20, 1000)],
)
def test_reproduce_preset_builds_every_config_from_it(args):
    """A realistic experiment is the realistic preset with the paper experiment's changes."""
    paper = study.scenario_config(*args)
    real = study.scenario_config(*args, **{"preset": "realistic"})
    assert paper == ScenarioConfig.preset("paper").replace(**_changes(paper))
    assert real == ScenarioConfig.preset("realistic").replace(**_changes(paper))
    assert (
        real != paper and real.min_altitude_m == ScenarioConfig.preset("realistic").min_altitude_m
    )


def _changes(cfg: ScenarioConfig) -> dict:
    """The dotted changes reproduce makes to a preset (read back from a paper config)."""
    return {
        "n_maps": cfg.n_maps,
        "n_ues": cfg.n_ues,
        "area_size_m": cfg.area_size_m,
        "episode_length_slots": cfg.episode_length_slots,
        "mobility.model": cfg.mobility.model,
        "mobility.ue_speed_mps": cfg.mobility.ue_speed_mps,
        "link.bandwidth_mode": cfg.link.bandwidth_mode,
    }


def test_more_planners_join_the_table_and_the_grid_not_the_figures(tmp_path):
    sizes = re.compile(r"^\s*(\S+)\s+(\d+) planners x")

    def planners(s):
        text = study.estimate("reproduce", s, tmp_path)["text"]
        return {m[1]: int(m[2]) for m in map(sizes.match, text) if m}

    real = study.StudySettings(preset="realistic")
    more = planners(real.replace(extra_policies=("centralized:tau=3",)))
    base = planners(real)
    assert set(more) == set(base) and base == planners(study.StudySettings())
    for name, n in more.items():
        joined = name == "moving-long" or name.startswith("grid-")
        assert n == base[name] + joined, name


def test_reproduce_settings_validate_the_preset_and_extra_policies():
    with pytest.raises(ValueError, match="^preset='mars' is invalid: must be one of paper"):
        study.StudySettings(preset="mars")
    with pytest.raises(ValueError, match="extra_policies"):
        study.StudySettings(extra_policies=("nonsense",))
    assert study.StudySettings(extra_policies=["hover"]).extra_policies == ("hover",)


# -- paired statistics, the flip rule and the claims on synthetic runs ---------------------


def _runs(means, n=12, t=6, noise=1.0, seed=0, load=0.3, decision_ms=1.0) -> dict:
    """One planner's runs: run r has time-averaged rate means[r] (plus a little noise)."""
    rng = np.random.default_rng(seed)
    per_run = np.broadcast_to(np.asarray(means, float), (n,)) + noise * rng.standard_normal(n)
    return {
        "rate": np.repeat(per_run[:, None], t, axis=1),
        "load": np.full((n, t), load),
        "coverage": np.full((n, t), 0.9),
        "decision_ms": np.full(n, decision_ms),
    }


def _side(preset: str, planners: dict, grid=None) -> study.Side:
    return study.Side(preset, planners, grid or {}, 100.0, {})


def test_the_flip_rule_on_a_synthetic_example():
    """A beats B under paper and B beats A under realistic, both clearly: a flip. A and C
    are separated under paper only: a change short of a flip. B stays ahead of C."""
    deployment = np.linspace(80.0, 120.0, 12)  # common to every planner: paired away
    paper = _side(
        "paper",
        {
            "A": _runs(deployment + 10, seed=1),
            "B": _runs(deployment, seed=2),
            "C": _runs(deployment - 10, seed=3),
        },
    )
    realistic = _side(
        "realistic",
        {
            "A": _runs(deployment, seed=4),
            "B": _runs(deployment + 10, seed=5),
            "C": _runs(deployment - 2, noise=8.0, seed=6),
        },
    )
    assert study.ranking(paper) == ["A", "B", "C"] and study.ranking(realistic)[0] == "B"
    orders = {(o.first, o.second): o for o in study.orderings(paper, realistic)}
    assert list(orders) == [("A", "B"), ("A", "C"), ("B", "C")]  # the paper's ranking order
    ab, ac, bc = orders[("A", "B")], orders[("A", "C")], orders[("B", "C")]
    assert ab.paper.sign == 1 and ab.realistic.sign == -1 and ab.flipped and not ab.weakened
    assert ac.paper.sign == 1 and ac.realistic.sign == 0 and ac.weakened and not ac.flipped
    assert bc.paper.sign == bc.realistic.sign == 1 and not (bc.flipped or bc.weakened)
    # without pairing, the spread of the deployments would hide every difference
    assert stats.interval(paper.rate("A")).ci95 > 5
    assert ab.paper.ci95 < 2
    # a planner run under one preset only is in no ordering
    paper.planners["D"] = _runs(deployment, seed=7)
    assert {o.first for o in study.orderings(paper, realistic)} | {
        o.second for o in study.orderings(paper, realistic)
    } == {"A", "B", "C"}


def test_paired_needs_equal_runs_and_one_run_has_no_interval():
    with pytest.raises(ValueError, match="equal shapes"):
        stats.paired(np.ones(3), np.ones(4))
    one = stats.paired([2.0], [1.0])
    assert one.mean == 1.0 and not np.isfinite(one.ci95) and one.sign == 0
    assert study.Test("x", one, 0.0, 1.0).verdict == UNSEPARATED  # no interval: never decided
    ratio, low, high = stats.paired_ratio([102.0, 98.0, 104.0], [100.0, 100.0, 100.0])
    assert ratio == pytest.approx(304.0 / 300.0) and low < ratio < high
    d = stats.paired([102.0, 98.0, 104.0], [100.0, 100.0, 100.0])
    assert (low, high) == pytest.approx((1 + (d.mean - d.ci95) / 100, 1 + (d.mean + d.ci95) / 100))


def test_test_verdicts_and_combination():
    iv = stats.Interval(mean=5.0, ci95=1.0, n=10)
    assert study.Test("t", iv, 3.0, 10.0).verdict == HOLDS
    assert study.Test("t", iv, 7.0, 10.0).verdict == FAILS
    assert study.Test("t", iv, 4.5, 10.0).verdict == UNSEPARATED
    assert study.Test("t", iv, 7.0, 10.0, above=False).verdict == HOLDS  # d < 7
    assert study.Test("t", iv, 3.0, 10.0, above=False).verdict == FAILS
    assert study.Test("t", iv, 3.0, 10.0).margin_pct() == pytest.approx((10.0, 20.0, 30.0))
    assert study.combine([HOLDS, HOLDS]) == HOLDS
    assert study.combine([HOLDS, UNSEPARATED]) == UNSEPARATED
    assert study.combine([UNSEPARATED, FAILS, HOLDS]) == FAILS
    assert study.combine([]) == study.NOT_APPLICABLE


def _claims_side(preset: str, sa_mean: float, c10_mean: float, da_late: float) -> study.Side:
    """Every planner the claims need, with chosen means (Mbps) over 12 paired runs of 300
    slots; DA-PPO's rate over the second half of the settled phase is ``da_late``."""
    n, t = 12, 300
    deployment = np.linspace(-5.0, 5.0, n)

    def flat(mean, seed, load=0.3, decision_ms=1.0):
        return _runs(deployment + mean, n=n, t=t, noise=0.5, seed=seed, load=load,
                     decision_ms=decision_ms)  # fmt: skip

    da = flat(200.0, 1, load=0.24)  # 20 % below tau_c = 1's 0.30
    da["rate"][:, t // 2 :] += da_late - 200.0
    c200 = flat(120.0, 7)
    c200["rate"][:, 20:40] += 60.0  # its early peak, then the drop
    planners = {
        "centralized": flat(230.0, 2, decision_ms=9.0),
        "centralized:tau=10": flat(c10_mean, 3),
        "centralized:tau=50": flat(160.0, 4),
        "centralized:tau=200": c200,
        "centralized:tau=1000": flat(100.0, 5),
        DA: da,
        SA: flat(sa_mean, 6),
        "hover": flat(90.0, 8),
    }
    grid = {
        (2, 10, 3.0): {
            DA: deployment + 95.0,
            "hover": deployment + 50.0,
            "centralized": deployment + 100.0,
        }
    }
    return _side(preset, planners, grid)


def test_claims_verdicts_on_synthetic_inputs():
    s = study.StudySettings()
    paper = _claims_side("paper", sa_mean=150.0, c10_mean=205.0, da_late=199.0)
    # realistic: SA-PPO overtakes DA-PPO, tau_c = 10 ties it, DA-PPO drops by 10 %
    real = _claims_side("realistic", sa_mean=250.0, c10_mean=200.0, da_late=180.0)
    cols = study.columns(s, None)
    assert [c["key"] for c in cols] == list(SIDES)  # no retrained DA-PPO: no third column
    results = study.check_claims({"paper": paper, "realistic": real}, cols)
    verdict = {k: {c: r.verdict for c, r in row.items()} for k, row in results.items()}
    assert list(verdict) == CLAIMS
    for key in ("tau1_best", "tau_monotone", "tau1_costly", "da_beats_tau200", "tau200_drops"):
        assert verdict[key] == {"paper": HOLDS, "realistic": HOLDS}, key
    assert verdict["sa_below_da"] == {"paper": HOLDS, "realistic": FAILS}
    assert verdict["da_no_drop"] == {"paper": HOLDS, "realistic": FAILS}
    assert verdict["tau10_needed"]["paper"] == HOLDS
    assert verdict["da_reaches_tau1"]["paper"] == FAILS  # 200 against 230: -13 %
    assert verdict["da_load_trade"]["paper"] == HOLDS  # 20 %, inside 10-30 %
    assert verdict["grid_beats_hover"]["paper"] == HOLDS
    assert verdict["grid_near_tau1"]["paper"] == HOLDS  # 95 of 100: within 10 %
    changed = {k for k, row in verdict.items() if len(set(row.values())) > 1}
    assert changed == {"sa_below_da", "da_no_drop"}
    # each cell names its verdict and the deciding test
    cell = results["sa_below_da"]["realistic"].describe()
    assert cell.startswith(f"**{FAILS}**; DA-PPO (greedy) − SA-PPO (greedy): -0.060"), cell
    assert " Gbps (" in cell and "Mbps" not in cell  # 60 Mbps below, shown in Gbps
    many = results["tau1_best"]["paper"]
    assert len(many.tests) == 4 and "(4 of 4 tests hold)" in many.describe()


def test_retrained_column_checks_only_claims_on_da_ppo():
    s = study.StudySettings()
    paper = _claims_side("paper", 150.0, 205.0, 199.0)
    real = _claims_side("realistic", 150.0, 205.0, 199.0)
    real.planners[RETRAINED] = real.planners[DA]
    real.grid[(2, 10, 3.0)][RETRAINED] = real.grid[(2, 10, 3.0)][DA]
    cols = study.columns(s, RETRAINED)
    assert [c["key"] for c in cols] == ["paper", "realistic", "retrained"]
    results = study.check_claims({"paper": paper, "realistic": real}, cols)
    assert "retrained" not in results["tau1_best"]  # no DA-PPO in it
    assert results["sa_below_da"]["retrained"].verdict == study.NOT_APPLICABLE  # SA not retrained
    assert results["da_beats_tau200"]["retrained"].verdict == HOLDS
    # a planner missing from the sweeps makes its claims n/a, not an error
    del real.planners["centralized:tau=200"]
    again = study.check_claims({"paper": paper, "realistic": real}, cols)
    assert again["da_beats_tau200"]["realistic"].verdict == study.NOT_APPLICABLE
    assert again["da_beats_tau200"]["realistic"].describe() == study.NOT_APPLICABLE


# -- bad input -----------------------------------------------------------------------------


def _bad_paper_dirs(tmp_path: Path) -> dict[str, Path]:
    missing = tmp_path / "missing"
    plain = tmp_path / "plain"
    plain.mkdir()
    realistic = tmp_path / "realistic"
    realistic.mkdir()
    (realistic / "reproduce.json").write_text(json.dumps({"settings": {"preset": "realistic"}}))
    other = tmp_path / "other"
    (other / "sweeps" / "moving-long").mkdir(parents=True)
    (other / "reproduce.json").write_text(json.dumps({"settings": {"preset": "paper"}}))
    (other / "sweeps" / "moving-long" / "sweep.json").write_text('{"fingerprint": "x"}')
    return {"missing": missing, "plain": plain, "realistic": realistic, "other": other}


@pytest.mark.parametrize(
    "argv",
    [
        ["reproduce", "--preset", "mars"],
        ["reproduce", "--extra-policies", "nonsense"],
        ["robustness", "--preset", "realistic"],  # both presets always run
        ["robustness", "--figures", "4"],  # the extra part only
        ["robustness", "--runs", "0"],
        ["robustness", "--retrained", "hover"],
        ["robustness", "--retrained", "da-ppo:bogus=1"],
        ["robustness", "--paper-dir", "missing"],
        ["robustness", "--paper-dir", "plain"],
        ["robustness", "--paper-dir", "realistic"],
        ["robustness", "--quick", "--paper-dir", "other"],
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, tmp_path, argv):
    dirs = _bad_paper_dirs(tmp_path)
    argv = [str(dirs[a]) if a in dirs else a for a in argv]
    rc = cli.main([*argv, "--out", str(tmp_path / "out")])
    out, err = capsys.readouterr()
    assert rc == 2, (argv, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mapopt: error: "), err
    assert "Traceback" not in out + err
    assert not (tmp_path / "out").exists()
    if "--paper-dir" in argv:
        assert "--paper-dir" in lines[0]


@pytest.mark.parametrize("which", ["missing", "plain", "realistic", "other"])
def test_a_paper_dir_that_is_not_a_paper_reproduction_is_refused(which, tmp_path):
    s = study.study_settings(
        "robustness", quick=True, paper_dir=str(_bad_paper_dirs(tmp_path)[which])
    )
    for call in (study.estimate, study.run):
        with pytest.raises(ValueError, match="--paper-dir"):
            call("robustness", s, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_estimate_prints_both_presets_and_runs_nothing(capsys, tmp_path, monkeypatch):
    import learned.policy

    monkeypatch.setattr(learned.policy, "CHECKPOINT_DIR", tmp_path)  # retrained: pending
    out = tmp_path / "r"
    assert cli.main(["robustness", "--quick", "--estimate", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "paper preset" in text and "realistic preset" in text
    assert text.count("moving-long") == 2 and "retrained DA-PPO pending" in text
    assert "runs to compute" in text and not out.exists()
    quick = study.estimate("robustness", study.study_settings("robustness", quick=True), out)
    assert quick["text"] == text.strip().splitlines() and quick["runs_pending"] > 0
    full = study.estimate("robustness", study.study_settings("robustness"), tmp_path / "none")
    one_side = study.estimate("reproduce", study.StudySettings(figures=("extra",)), tmp_path)
    assert full["runs_total"] == full["runs_pending"] == 2 * one_side["runs_total"] > 2000
    assert full["cpu_s"] >= 2 * one_side["cpu_s"] * 0.99


def test_robustness_settings_are_validated():
    rs = study.study_settings("robustness")
    assert rs.retrained == RETRAINED and rs.paper_dir is None
    assert study.StudySettings().retrained == RETRAINED
    with pytest.raises(ValueError, match="retrained"):
        study.StudySettings(retrained="centralized")
    with pytest.raises(ValueError, match="paper_dir"):
        study.StudySettings(paper_dir=3)
    assert study.StudySettings(retrained="da-ppo:greedy=false").retrained == "da-ppo:greedy=false"


# -- end to end ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_reproduction(tmp_path_factory):
    """A paper reproduction of the extra part at tiny sizes, for --paper-dir to reuse."""
    out = tmp_path_factory.mktemp("paper-reproduction")
    study.run("reproduce", TINY.replace(figures=("extra",)), out, **QUIET)
    return out


@pytest.fixture(scope="module")
def pending_then_retrained(tmp_path_factory, paper_reproduction):
    """One output directory run twice: the retrained DA-PPO not shipped (pending), then
    shipped (a tiny checkpoint), the paper side resumed from --paper-dir both times."""
    import learned.policy

    tmp = tmp_path_factory.mktemp("robustness")
    out, s = tmp / "rob", TINY.replace(paper_dir=str(paper_reproduction))
    found = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(learned.policy, "CHECKPOINT_DIR", _checkpoints(tmp / "no-retrained", False))
        mp.setattr("learned.policy.git_commit", lambda: None)
        study.run("robustness", s, out, **QUIET)
        found["pending"] = _outputs(out)
        mp.setattr(learned.policy, "CHECKPOINT_DIR", _checkpoints(tmp / "shipped", True))
        result = study.run("robustness", s, out, doc_dir=tmp / "docs", **QUIET)
        found["retrained"] = _outputs(out)
        found["after"] = study.estimate("robustness", s, out)
    return tmp, out, result, found


def _outputs(out: Path) -> dict:
    return {
        "md": (out / "robustness.md").read_text(),
        "json": loads_json((out / "robustness.json").read_text()),  # strict JSON
        "sides": {p: loads_json((out / p / "reproduce.json").read_text()) for p in SIDES},
    }


@pytest.mark.slow
def test_a_pending_retrained_policy_is_named_and_left_out(pending_then_retrained):
    _, out, _, found = pending_then_retrained
    md, meta = found["pending"]["md"], found["pending"]["json"]
    assert "$" not in md and "DA-PPO retrained on the realistic model: pending" in md
    why = meta["retrained"]["why_not"]
    assert meta["retrained"] == {"policy": RETRAINED, "run": False, "why_not": why}
    assert "not available" in why and f"({why})" in md
    assert "realistic, DA-PPO retrained" not in md
    realistic = found["pending"]["sides"]["realistic"]
    assert realistic["settings"]["extra_policies"] == []  # left out of the sweeps
    assert RETRAINED not in realistic["experiments"]["moving-long"]["policies"]
    assert all("retrained" not in row for row in meta["claims"].values())


@pytest.mark.slow
def test_end_to_end_with_the_retrained_policy_and_a_paper_dir(
    pending_then_retrained, paper_reproduction
):
    tmp, out, result, found = pending_then_retrained
    md, meta = found["retrained"]["md"], found["retrained"]["json"]
    assert Path(result.out_dir) == out and result.files["robustness_md"] == out / "robustness.md"
    assert "$" not in md and "<!--" not in md  # every field filled
    # (a) the side-by-side table: a row per planner and the demand bound
    table = md[md.index("| planner | policy string | paper R [Gbps]") :].split("\n\n")[0]
    policies = found["retrained"]["sides"]["paper"]["experiments"]["moving-long"]["policies"]
    assert table.count("\n| ") == len(policies) + 2  # + the retrained row + demand
    assert f"`{RETRAINED}` | not run |" in table
    # (b)-(e)
    assert "Orderings that flip" in md and "Kendall's tau" in md
    assert md.count("\n| `") >= len(CLAIMS) and "realistic, DA-PPO retrained" in md
    assert "DA-PPO / τc = 1" in md and "pending" not in md
    assert set(meta["claims"]) == set(CLAIMS)
    assert meta["claims"]["da_beats_tau200"]["retrained"]["verdict"] in (HOLDS, FAILS, UNSEPARATED)
    for stem in FIGURES:
        png = out / "figures" / f"{stem}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"figures/{stem}.png" in md
        assert (out / "figures" / f"{stem}.csv").is_file()
        assert (tmp / "docs" / "figures" / f"{stem}.png").read_bytes() == png.read_bytes()
    assert (tmp / "docs" / "robustness.md").read_text() == md  # doc_dir: the page too
    # both presets' configs and settings are recorded; each side ran the extra part only
    for preset in SIDES:
        side = meta["sides"][preset]
        assert side["settings"]["preset"] == preset and side["settings"]["figures"] == ["extra"]
        assert side["config"]["min_altitude_m"] == ScenarioConfig.preset(preset).min_altitude_m
        assert found["retrained"]["sides"][preset]["settings"]["preset"] == preset
        assert f"scenario preset | `{preset}`" in (out / preset / "results.md").read_text()
    assert meta["sides"]["realistic"]["settings"]["extra_policies"] == [RETRAINED]
    assert meta["sides"]["paper"]["settings"]["extra_policies"] == []
    assert meta["retrained"]["run"] and any("min_altitude_m" in c for c in meta["config_changes"])
    # the paper sweeps are resumed where they are (no link planted in the output)
    assert not (out / "paper" / "sweeps").exists()
    assert str(paper_reproduction / "sweeps") in (out / "paper" / "reproduce.json").read_text()
    assert meta["sides"]["paper"]["estimate"]["runs_pending"] == 0
    # the second run computed the retrained DA-PPO's runs only: the long sweep and the grid
    assert meta["sides"]["realistic"]["estimate"]["runs_pending"] == TINY.runs + TINY.grid_runs
    first = found["pending"]["json"]["sides"]["realistic"]["estimate"]
    assert first["runs_pending"] == first["runs_total"] > 0
    # a third run would compute nothing
    assert found["after"]["runs_pending"] == 0 and found["after"]["runs_total"] > 0


@pytest.mark.slow
def test_the_realistic_sides_compare_commands_carry_the_preset(pending_then_retrained, capsys):
    tmp, out, _, _ = pending_then_retrained
    realistic_md = (out / "realistic" / "results.md").read_text()
    commands = re.findall(r"`(mapopt compare [^`]*)`", realistic_md)
    assert commands and all(c.startswith("mapopt compare --preset realistic ") for c in commands)
    paper_md = (out / "paper" / "results.md").read_text()
    assert all("--preset" not in c for c in re.findall(r"`(mapopt compare [^`]*)`", paper_md))
    # the printed command resumes the realistic sweep: same config, nothing played again
    import learned.policy

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(learned.policy, "CHECKPOINT_DIR", tmp / "shipped")  # the same weights
        for command in commands:
            argv = shlex.split(command)[1:]
            runs = Path(argv[argv.index("--out") + 1]) / "runs"
            before = _tree(runs)
            assert cli.main([*argv, "--jobs", "1", "--no-progress"]) == 0, capsys.readouterr()
            assert _tree(runs) == before, command
    capsys.readouterr()


def test_crowded_scatter_labels_get_a_column_of_their_own():
    xs = [1.0, 3.7, 7.0, 9.0, 40.0, 72.0]
    ys = [0.99, 1.0, 1.0, 0.997, 0.9, 0.64]
    spots = plots.label_spots(xs, ys)
    assert spots[4] is None and spots[5] is None  # alone: beside the point
    crowd = [spots[i] for i in range(4)]
    assert all(spot is not None for spot in crowd)
    assert len({spot[0] for spot in crowd}) == 1 and crowd[0][0] > max(xs[:4])  # one column
    heights = sorted((spot[1] for spot in crowd), reverse=True)
    assert all(a > b for a, b in zip(heights, heights[1:], strict=False))  # no two on one line
    # top to bottom in the order of the points' y
    assert min(spots[1][1], spots[2][1]) > spots[3][1] > spots[0][1]
