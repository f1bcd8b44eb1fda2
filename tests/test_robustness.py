"""``mapopt robustness`` and the presets of reproduce: paired statistics, the flip rule, the
claims' verdicts, the retrained DA-PPO by name, bad input, and one tiny run end to end."""

from __future__ import annotations

import json
import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest

from evaluation import cli, stats
from evaluation import reproduce as rep
from evaluation import robustness as rob
from evaluation.policies import available, parse_policy, split_policy_list
from evaluation.store import loads_json
from mapopt.config import ScenarioConfig

DA = rep.DEFAULT_DA_POLICY  # the DA-PPO the sides draw

# Smaller than --quick: the long sweep and one grid cell, a few slots each.
TINY = rep.quick_settings(
    runs=2,
    steps=8,
    grid_runs=2,
    grid_steps=4,
    grid_maps=(2,),
    grid_ues=(10,),
    grid_speeds=(3.0,),
    jobs=1,
)
TINY_ARGV = [
    "--runs", "2", "--steps", "8", "--grid-runs", "2", "--grid-steps", "4",
    "--grid-maps", "2", "--grid-ues", "10", "--grid-speeds", "3", "--jobs", "1",
]  # fmt: skip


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


@pytest.fixture
def shipped_dir(tmp_path, monkeypatch):
    """learned/checkpoints as it will be with the retrained policy shipped: the shipped
    ones and a tiny da-ppo-realistic.pt in a tmp directory that load_policy reads instead."""
    import learned.policy

    where = tmp_path / "checkpoints"
    where.mkdir()
    for name in ("da-ppo.pt", "da-ppo-paper.pt", "sa-ppo.pt", "sa-ppo-paper.pt"):
        shutil.copyfile(learned.policy.CHECKPOINT_DIR / name, where / name)
    tiny_checkpoint(where / "da-ppo-realistic.pt")
    monkeypatch.setattr(learned.policy, "CHECKPOINT_DIR", where)
    return where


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
    assert rep.label(policy) == "DA-PPO retrained, realistic (sampled)"
    assert rep.COST_MODEL.run_cpu_s(policy, 3, 25, 100) == rep.COST_MODEL.run_cpu_s(
        "da-ppo", 3, 25, 100
    )


def test_compare_names_a_missing_retrained_policy_in_one_line(capsys, tmp_path, monkeypatch):
    import learned.policy

    monkeypatch.setattr(learned.policy, "CHECKPOINT_DIR", tmp_path)
    argv = ["compare", "--runs", "1", "--steps", "1", "--jobs", "1", "--no-progress"]
    rc = cli.main([*argv, "--policies", "da-ppo-realistic:greedy=false", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "da-ppo-realistic" in err[0], err


# -- reproduce's preset -------------------------------------------------------------------


def test_reproduce_preset_builds_every_config_from_it():
    real = TINY.replace(preset="realistic", extra_policies=("centralized:tau=3",))
    parser = cli.build_parser()
    for exp, paper_exp in zip(rep.plan(real), rep.plan(TINY), strict=True):
        assert exp.preset == "realistic" and paper_exp.preset == "paper"
        base = ScenarioConfig.preset("realistic")
        assert exp.config == base.replace(
            **{k: v for k, v in _changes(paper_exp.config).items()}
        ), exp.name
        # the printed compare command builds the same config (the paper's carry no --preset)
        argv = shlex.split(exp.compare_command("out"))[1:]
        assert "--preset" in argv and "--preset" not in paper_exp.compare_command("out")
        args = parser.parse_args(argv)
        assert cli._config_from(args) == exp.config, exp.name
        assert split_policy_list(args.policies) == list(exp.policies)
        # more planners join the table of every planner and the grid, not the figures
        extra = exp.name == rep.LONG_SWEEP or exp.name.startswith("grid-")
        assert ("centralized:tau=3" in exp.policies) == extra, exp.name
    # the printed reproduce arguments give the same settings back
    args = parser.parse_args(["reproduce", *rep.settings_argv(real)])
    again = cli._reproduce_settings(args)
    assert again.preset == "realistic" and again.extra_policies == real.extra_policies
    assert rep.settings_argv(rep.Settings()) == ["--seed", "0"]  # the paper's, unchanged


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


def test_reproduce_settings_validate_the_preset_and_extra_policies():
    with pytest.raises(ValueError, match="^preset='mars' is invalid: must be one of paper"):
        rep.Settings(preset="mars")
    with pytest.raises(ValueError, match="extra_policies"):
        rep.Settings(extra_policies=("nonsense",))
    assert rep.Settings(extra_policies=["hover"]).extra_policies == ("hover",)
    assert rep.grid_policies(rep.Settings()) == ("da-ppo", "hover", "centralized")


# -- paired statistics, the flip rule and the claims on synthetic runs ---------------------


def _runs(means, n=12, t=6, noise=1.0, seed=0) -> rob.PerRun:
    """PerRun whose run r has time-averaged rate means[r] (plus a little noise per run)."""
    rng = np.random.default_rng(seed)
    per_run = np.broadcast_to(np.asarray(means, float), (n,)) + noise * rng.standard_normal(n)
    rate = np.repeat(per_run[:, None], t, axis=1)
    return rob.PerRun(
        rate_mbps=rate,
        load=np.full((n, t), 0.3),
        coverage=np.full((n, t), 0.9),
        decision_ms=np.full(n, 1.0),
    )


def _side(preset: str, planners: dict[str, rob.PerRun], grid=None) -> rob.Side:
    return rob.Side(preset=preset, planners=planners, grid=grid or {}, demand_mbps=100.0)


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
    orders = {(o.first, o.second): o for o in rob.orderings(paper, realistic)}
    assert list(orders) == [("A", "B"), ("A", "C"), ("B", "C")]  # the paper's ranking order
    ab, ac, bc = orders[("A", "B")], orders[("A", "C")], orders[("B", "C")]
    assert ab.paper.sign == 1 and ab.realistic.sign == -1 and ab.flipped and not ab.weakened
    assert ac.paper.sign == 1 and ac.realistic.sign == 0 and ac.weakened and not ac.flipped
    assert bc.paper.sign == bc.realistic.sign == 1 and not (bc.flipped or bc.weakened)
    # without pairing, the spread of the deployments would hide every difference
    assert stats.interval(paper.planners["A"].sum_rate_mbps).ci95 > 5
    assert ab.paper.ci95 < 2
    md = rob.flips_markdown(list(orders.values()), paper, realistic)
    assert "flip (of 3 pairs run under both presets): 1." in md
    assert "short of a flip (separated under one preset only): 1." in md
    assert "- A − B: paper +" in md and "- A − C: paper +" in md and "B − C" not in md


def test_paired_needs_equal_runs_and_one_run_has_no_interval():
    with pytest.raises(ValueError, match="equal shapes"):
        stats.paired(np.ones(3), np.ones(4))
    one = stats.paired([2.0], [1.0])
    assert one.mean == 1.0 and not np.isfinite(one.ci95) and one.sign == 0
    test = rob.Test("x", one, 0.0, 1.0)
    assert test.verdict == rob.UNSEPARATED  # no interval: never decided


def test_test_verdicts_and_combination():
    iv = stats.Interval(mean=5.0, ci95=1.0, n=10)
    assert rob.Test("t", iv, 3.0, 10.0).verdict == rob.HOLDS
    assert rob.Test("t", iv, 7.0, 10.0).verdict == rob.FAILS
    assert rob.Test("t", iv, 4.5, 10.0).verdict == rob.UNSEPARATED
    assert rob.Test("t", iv, 7.0, 10.0, above=False).verdict == rob.HOLDS  # d < 7
    assert rob.Test("t", iv, 3.0, 10.0, above=False).verdict == rob.FAILS
    assert rob.Test("t", iv, 3.0, 10.0).margin_pct() == pytest.approx((10.0, 20.0, 30.0))
    assert rob.combine([rob.HOLDS, rob.HOLDS]) == rob.HOLDS
    assert rob.combine([rob.HOLDS, rob.UNSEPARATED]) == rob.UNSEPARATED
    assert rob.combine([rob.UNSEPARATED, rob.FAILS, rob.HOLDS]) == rob.FAILS
    assert rob.combine([]) == rob.NOT_APPLICABLE


def _claims_side(preset: str, sa_mean: float, c10_mean: float, da_late: float) -> rob.Side:
    """Every planner the claims need, with chosen means (Mbps) over 12 paired runs of 300
    slots; DA-PPO's rate over the second half of the settled phase is ``da_late``."""
    n, t = 12, 300
    deployment = np.linspace(-5.0, 5.0, n)

    def flat(mean, seed, load=0.3):
        r = _runs(deployment + mean, n=n, t=t, noise=0.5, seed=seed)
        return rob.PerRun(r.rate_mbps, np.full((n, t), load), r.coverage, r.decision_ms)

    da = flat(200.0, 1, load=0.24)  # 20 % below tau_c = 1's 0.30
    da.rate_mbps[:, t // 2 :] += da_late - 200.0
    c200 = flat(120.0, 7)
    c200.rate_mbps[:, 20:40] += 60.0  # its early peak, then the drop
    planners = {
        "centralized": flat(230.0, 2),
        "centralized:tau=10": flat(c10_mean, 3),
        "centralized:tau=50": flat(160.0, 4),
        "centralized:tau=200": c200,
        "centralized:tau=1000": flat(100.0, 5),
        DA: da,
        rep.DEFAULT_SA_POLICY: flat(sa_mean, 6),
        "hover": flat(90.0, 8),
    }
    slow = planners["centralized"]
    planners["centralized"] = rob.PerRun(slow.rate_mbps, slow.load, slow.coverage, np.full(n, 9.0))
    grid = {
        (2, 10, 3.0): {
            DA: deployment + 95.0,
            "hover": deployment + 50.0,
            "centralized": deployment + 100.0,
        }
    }
    return _side(preset, planners, grid)


def test_claims_verdicts_on_synthetic_inputs():
    s = rep.Settings()
    paper = _claims_side("paper", sa_mean=150.0, c10_mean=205.0, da_late=199.0)
    # realistic: SA-PPO overtakes DA-PPO, tau_c = 10 ties it, DA-PPO drops by 10 %
    real = _claims_side("realistic", sa_mean=250.0, c10_mean=200.0, da_late=180.0)
    cols = rob.columns(s, None)
    results = rob.check_claims({"paper": paper, "realistic": real}, cols)
    verdict = {k: {c: r.verdict for c, r in row.items()} for k, row in results.items()}
    assert set(verdict) == {c.key for c in rob.CLAIMS}
    for key in ("tau1_best", "tau_monotone", "tau1_costly", "da_beats_tau200", "tau200_drops"):
        assert verdict[key] == {"paper": rob.HOLDS, "realistic": rob.HOLDS}, key
    assert verdict["sa_below_da"] == {"paper": rob.HOLDS, "realistic": rob.FAILS}
    assert verdict["da_no_drop"] == {"paper": rob.HOLDS, "realistic": rob.FAILS}
    assert verdict["tau10_needed"]["paper"] == rob.HOLDS
    assert verdict["da_reaches_tau1"]["paper"] == rob.FAILS  # 200 against 230: -13 %
    assert verdict["da_load_trade"]["paper"] == rob.HOLDS  # 20 %, inside 10-30 %
    assert verdict["grid_beats_hover"]["paper"] == rob.HOLDS
    assert verdict["grid_near_tau1"]["paper"] == rob.HOLDS  # 95 of 100: within 10 %
    assert set(rob.changed_claims(results)) == {"sa_below_da", "da_no_drop"}
    # the table names each claim, its source and the deciding test
    md = rob.claims_markdown(results, cols)
    assert md.count("\n| `") == len(rob.CLAIMS) and "Fig. hist" in md
    assert "**does not hold**; DA-PPO (greedy) − SA-PPO (greedy): -60" in md
    # why lines name the planners of each changed claim with their MBS share
    why = rob.why_lines(results, [], paper, real)
    assert len(why) == 2 and all("of the UEs to the MBS" in line for line in why)


def test_retrained_column_checks_only_claims_on_da_ppo():
    s = rep.Settings()
    paper = _claims_side("paper", 150.0, 205.0, 199.0)
    real = _claims_side("realistic", 150.0, 205.0, 199.0)
    retrained = rob.RETRAINED_POLICY
    real.planners[retrained] = real.planners[DA]
    real.grid[(2, 10, 3.0)][retrained] = real.grid[(2, 10, 3.0)][DA]
    cols = rob.columns(s, retrained)
    assert [c.key for c in cols] == ["paper", "realistic", "retrained"]
    results = rob.check_claims({"paper": paper, "realistic": real}, cols)
    assert "retrained" not in results["tau1_best"]  # no DA-PPO in it
    assert results["sa_below_da"]["retrained"].verdict == rob.NOT_APPLICABLE  # SA not retrained
    assert results["da_beats_tau200"]["retrained"].verdict == rob.HOLDS
    # a planner missing from the sweeps makes its claims n/a, not an error
    del real.planners["centralized:tau=200"]
    again = rob.check_claims({"paper": paper, "realistic": real}, cols)
    assert again["da_beats_tau200"]["realistic"].verdict == rob.NOT_APPLICABLE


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


def test_estimate_prints_both_presets_and_runs_nothing(capsys, tmp_path, monkeypatch):
    import learned.policy

    monkeypatch.setattr(learned.policy, "CHECKPOINT_DIR", tmp_path)  # retrained: pending
    out = tmp_path / "r"
    assert cli.main(["robustness", "--quick", "--estimate", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "paper preset" in text and "realistic preset" in text
    assert text.count("moving-long") == 2 and "retrained DA-PPO pending" in text
    assert "runs to compute" in text and not out.exists()
    full = rob.estimate(rob.RobustnessSettings(), tmp_path / "none")
    assert full["paper"]["runs_total"] == full["realistic"]["runs_total"] > 1000


def test_robustness_settings_are_validated():
    rs = rob.RobustnessSettings()
    assert rs.retrained == rob.RETRAINED_POLICY and rs.paper_dir is None
    with pytest.raises(ValueError, match="retrained"):
        rob.RobustnessSettings(retrained="centralized")
    with pytest.raises(ValueError, match="base"):
        rob.RobustnessSettings(base="tiny")
    side = rob.side_settings(rs.__class__(base=TINY), "realistic", True)
    assert side.figures == ("extra",) and side.extra_policies == (rob.RETRAINED_POLICY,)
    assert rob.side_settings(rob.RobustnessSettings(base=TINY), "paper", True).extra_policies == ()


# -- end to end ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_reproduction(tmp_path_factory):
    """A paper reproduction of the extra part at tiny sizes, for --paper-dir to reuse."""
    out = tmp_path_factory.mktemp("paper-reproduction")
    rep.reproduce(TINY.replace(figures=("extra",)), out, progress=False, log=lambda _t: None)
    return out


@pytest.mark.slow
def test_end_to_end_with_the_retrained_policy_and_a_paper_dir(
    capsys, tmp_path, monkeypatch, shipped_dir, paper_reproduction
):
    monkeypatch.setattr(rob, "DOCS_DIR", tmp_path / "docs")
    out = tmp_path / "rob"
    argv = ["robustness", *TINY_ARGV, "--paper-dir", str(paper_reproduction), "--doc"]
    rc = cli.main([*argv, "--no-progress", "--out", str(out)])
    printed, err = capsys.readouterr()
    assert rc == 0, err
    assert "robustness.md" in printed
    md = (out / "robustness.md").read_text()
    assert "$" not in md and "<!--" not in md  # every field filled
    # (a) the side-by-side table: a row per planner and the demand bound
    table = md[md.index("| planner | policy string | paper R [Mbps]") :].split("\n\n")[0]
    policies = rep.table_policies(TINY)
    assert table.count("\n| ") == len(policies) + 2  # + the retrained row + demand
    assert f"`{rob.RETRAINED_POLICY}` | not run |" in table
    # (b)-(e)
    assert "Orderings that flip" in md and "Kendall's tau" in md
    assert md.count("\n| `") >= len(rob.CLAIMS) and "realistic, DA-PPO retrained" in md
    assert "DA-PPO / τc = 1" in md and "pending" not in md
    for stem in rob.FIGURES:
        png = out / "figures" / f"{stem}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"figures/{stem}.png" in md
        assert (out / "figures" / f"{stem}.csv").is_file()
        assert (tmp_path / "docs" / "figures" / f"{stem}.png").is_file()  # --doc
    assert (tmp_path / "docs" / "robustness.md").read_text() == md
    # both presets' configs and settings are recorded
    meta = loads_json((out / "robustness.json").read_text())  # strict JSON
    for preset in rob.SIDES:
        side = meta["sides"][preset]
        assert side["settings"]["preset"] == preset
        cfg = ScenarioConfig.preset(preset)
        assert side["config"]["min_altitude_m"] == cfg.min_altitude_m
        assert loads_json((out / preset / "reproduce.json").read_text())["settings"]["preset"] == (
            preset
        )
        assert f"scenario preset | `{preset}`" in (out / preset / "results.md").read_text()
    assert meta["retrained"]["run"] and any("min_altitude_m" in c for c in meta["config_changes"])
    # the paper side reused the given sweeps (through a relative link) and computed nothing
    # the paper sweeps are resumed where they are (no link planted in the output)
    assert not (out / "paper" / "sweeps").exists()
    assert str(paper_reproduction / "sweeps") in (out / "paper" / "reproduce.json").read_text()
    assert meta["sides"]["paper"]["estimate"]["runs_pending"] == 0
    assert meta["sides"]["realistic"]["estimate"]["runs_pending"] > 0
    # the realistic side's compare commands carry the preset, the paper's do not
    realistic_md = (out / "realistic" / "results.md").read_text()
    assert "mapopt compare --preset realistic" in realistic_md
    assert "--preset" not in (out / "paper" / "results.md").read_text().split("## Every")[1]
    # a second run resumes: nothing left to compute
    again = rob.robustness(
        rob.RobustnessSettings(base=TINY, paper_dir=str(paper_reproduction)),
        out,
        progress=False,
        log=lambda _t: None,
    )
    assert all(e["runs_pending"] == 0 for e in again.estimates.values())


def test_report_of_synthetic_sides_says_the_retrained_policy_is_pending(tmp_path, monkeypatch):
    """robustness.md, robustness.json and the figures from synthetic sides (no run played),
    with the retrained DA-PPO pending."""
    monkeypatch.setattr("learned.policy.git_commit", lambda: None)
    rs = rob.RobustnessSettings(base=rep.Settings(runs=12, steps=300))
    sides = {
        "paper": _claims_side("paper", 150.0, 205.0, 199.0),
        "realistic": _claims_side("realistic", 250.0, 200.0, 180.0),
    }
    settings = {p: rob.side_settings(rs, p, False) for p in rob.SIDES}
    estimates = {p: {"runs_pending": 0, "runs_total": 10} for p in rob.SIDES}
    why = f"policy {rob.RETRAINED_POLICY!r} is not available: not shipped yet"
    result = rob.Robustness(tmp_path, rs, settings, why, sides, estimates=estimates)
    files = rob.write_outputs(result, "mapopt robustness --out results/robustness")
    md = (tmp_path / "robustness.md").read_text()
    assert "$" not in md and "DA-PPO retrained on the realistic model: pending" in md
    assert "not shipped yet" in md and "realistic, DA-PPO retrained" not in md
    assert "*SA-PPO, without cooperation" in md  # a why line of a changed claim
    meta = loads_json(files["robustness_json"].read_text())
    assert meta["retrained"] == {"policy": rob.RETRAINED_POLICY, "run": False, "why_not": why}
    assert meta["claims"]["sa_below_da"]["realistic"]["verdict"] == rob.FAILS
    assert {o["first"] for o in meta["orderings"] if o["flipped"]} >= {DA}
    for stem in rob.FIGURES:
        assert (tmp_path / "figures" / f"{stem}.png").stat().st_size > 0


def test_crowded_scatter_labels_get_a_column_of_their_own():
    xs = [1.0, 3.7, 7.0, 9.0, 40.0, 72.0]
    ys = [0.99, 1.0, 1.0, 0.997, 0.9, 0.64]
    spots = rob._label_spots(xs, ys)
    assert spots[4] is None and spots[5] is None  # alone: beside the point
    crowd = [spots[i] for i in range(4)]
    assert all(spot is not None for spot in crowd)
    assert len({spot[0] for spot in crowd}) == 1 and crowd[0][0] > max(xs[:4])  # one column
    heights = sorted((spot[1] for spot in crowd), reverse=True)
    assert all(a > b for a, b in zip(heights, heights[1:], strict=False))  # no two on one line
    # top to bottom in the order of the points' y
    assert min(spots[1][1], spots[2][1]) > spots[3][1] > spots[0][1]
