"""The comparison harness: common random numbers, scores, resumption, backends."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from evaluation import harness, store
from evaluation.harness import (
    PER_SLOT_COLUMNS,
    SUMMARY_KEYS,
    PlannerRunError,
    Scores,
    run_episode,
    run_sweep,
    scenario_seed,
)
from evaluation.policies import (
    REGISTRY,
    LazyFactory,
    PolicyError,
    PolicyUnavailable,
    available,
    parse_policies,
    parse_policy,
    render_policy,
    split_policy_list,
)
from evaluation.store import load_record, load_run, load_runs, run_paths
from mapopt import ScenarioConfig
from mapopt.planning import Rollout, rollout

ROOT = Path(__file__).resolve().parents[1]
# small (a 100 m x 100 m x 60 m zone, 12 UEs) but with moving UEs, so that the UE
# trajectories are a real check
CFG = ScenarioConfig(area_size_m=100.0, max_altitude_m=60.0, n_ues=12).replace(
    **{"mobility.model": "group_random_waypoint"}
)
# every registered policy, at settings cheap enough for a few slots
CHEAP = {
    "hover": "hover",
    "random": "random",
    "centralized": "centralized:tau=4",
    "receding-horizon": "receding-horizon",
    "da-ppo": "da-ppo",
    "sa-ppo": "sa-ppo",
}
NUMERIC = ("sum_rate_bps", "total_demand_bps", "load", "coverage", "violations")


def _sweep(out, policies, runs=2, steps=8, **kw):
    kw.setdefault("progress", False)
    kw.setdefault("plots", False)
    return run_sweep(CFG, policies, runs=runs, steps=steps, seed=7, out_dir=out, **kw)


def _scores(summary):
    """Every score but the timings, which legitimately differ between executions."""
    return {
        p: {k: v for k, v in s.to_dict().items() if not k.startswith("decision_ms")}
        for p, s in summary.policies.items()
    }


def _same_runs(a, b, policies, runs):
    for p in policies:
        for r in range(runs):
            x, y = load_run(a, p, r), load_run(b, p, r)
            for key in x:
                if key != "decision_s":
                    np.testing.assert_array_equal(x[key], y[key], err_msg=f"{p} run {r} {key}")


# -- policy strings --------------------------------------------------------------------


def test_policy_strings_parse():
    assert parse_policy("centralized").options == {}
    spec = parse_policy("receding-horizon:horizon=5,replan_every=1,warm=true,solver=ipopt,w=0.5")
    assert spec.options == {
        "horizon": 5,
        "replan_every": 1,
        "warm": True,
        "solver": "ipopt",
        "w": 0.5,
    }
    assert split_policy_list("hover,centralized:tau=10,random,receding-horizon:horizon=3") == [
        "hover",
        "centralized:tau=10",
        "random",
        "receding-horizon:horizon=3",
    ]


@pytest.mark.parametrize(
    "text",
    [
        "greedy",
        "",
        "centralized:",
        "centralized:tau",
        "centralized:tau=",
        "centralized:=3",
        "centralized:tau=1,tau=2",
        "centralized:9x=1",
        "Hover",
    ],
)
def test_bad_policy_strings_raise_one_line(text):
    with pytest.raises(PolicyError) as err:
        parse_policy(text)
    assert "\n" not in str(err.value)


def test_bad_policy_lists():
    for text in ("hover,,random", "tau=3,hover", "hover,tau=3"):
        with pytest.raises(PolicyError):
            parse_policies(text)
    with pytest.raises(PolicyError, match="twice"):
        parse_policies(["hover", "hover"])


def test_unknown_option_and_bad_value():
    with pytest.raises(PolicyError, match="unknown option 'tau'"):
        parse_policy("hover:tau=3").make()
    with pytest.raises(PolicyError, match="unknown option 'foo'.*tau"):
        parse_policy("centralized:foo=1").make()
    with pytest.raises(PolicyError, match="tau_c=0"):
        parse_policy("centralized:tau=0").make()


def test_make_builds_fresh_planners():
    spec = parse_policy("random")
    assert spec.make() is not spec.make()


def test_aliases_are_resolved_once_and_specs_render_back():
    short, long_ = parse_policy("centralized:tau=10"), parse_policy("centralized:tau_c=10")
    assert short.options == long_.options == {"tau_c": 10}
    assert short.canonical == long_.canonical == render_policy("centralized", {"tau": 10})
    assert short.make().name == "centralized:tau=10"
    with pytest.raises(PolicyError, match="'tau' and 'tau_c' are the same"):
        parse_policy("centralized:tau=1,tau_c=2")
    for text in (
        "hover",
        "da-ppo:greedy=false,checkpoint=runs/a b/x.pt",
        "receding-horizon:horizon=5,tol=1e-06,solver=ipopt,warm_start=true,osqp=none",
    ):
        spec = parse_policy(text)
        again = parse_policy(spec.canonical)
        assert (again.name, again.options, again.canonical) == (
            spec.name,
            spec.options,
            spec.canonical,
        )
    assert render_policy("da-ppo", {"greedy": False}) == "da-ppo:greedy=false"
    for bad in ("a,b", "5", "true", " x"):  # would not read back as the same string
        with pytest.raises(PolicyError, match="cannot be written back"):
            render_policy("da-ppo", {"checkpoint": bad})


def test_missing_and_broken_planners(monkeypatch, tmp_path):
    (tmp_path / "half_done_planner.py").write_text(
        textwrap.dedent(
            """
            class Broken:
                name = "broken"
                def reset(self, initial_state, rng):
                    pass
                def act(self, state):
                    raise NotImplementedError("act is not written yet")

            class NoInit:
                def __init__(self):
                    raise NotImplementedError("coming soon")
            """
        )
    )
    (tmp_path / "syntax_error_planner.py").write_text("def oops(:\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    entries = {
        "missing": LazyFactory("no_such_module_xyz", "P"),
        "no-class": LazyFactory("half_done_planner", "Nope"),
        "no-init": LazyFactory("half_done_planner", "NoInit"),
        "syntax": LazyFactory("syntax_error_planner", "P"),
        "broken": LazyFactory("half_done_planner", "Broken"),
    }
    for name, entry in entries.items():
        monkeypatch.setitem(REGISTRY, name, entry)
    for name in ("missing", "no-class", "no-init", "syntax"):
        with pytest.raises(PolicyUnavailable, match="not available") as err:
            parse_policy(name).make()
        assert "\n" not in str(err.value)
    status = available(["hover", "missing"])
    assert status["hover"] is None and "not available" in status["missing"]
    # a planner that fails mid-run: one line naming the policy and the run
    with pytest.raises(PlannerRunError, match=r"'broken' failed in run 0: NotImplementedError"):
        _sweep(tmp_path / "out", ["hover", "broken"], runs=1, steps=3)


# -- one episode -------------------------------------------------------------------------


def test_run_episode_is_the_rollout_with_both_seeds():
    s_seed, p_seed = scenario_seed(3, 1), harness.planner_seed(3, 1)
    ours = run_episode(parse_policy("random").make(), CFG, s_seed, p_seed, 10)
    ref = rollout(parse_policy("random").make(), CFG, s_seed, 10, planner_seed=p_seed)
    assert isinstance(ours, Rollout)
    for key in NUMERIC + ("map_positions_m", "ue_xy_m", "ue_mask", "rewards"):
        np.testing.assert_array_equal(getattr(ours, key), getattr(ref, key), err_msg=key)
    assert ours.ue_xy_m.dtype == np.float32 and ours.ue_mask.dtype == bool
    assert ours.ue_xy_m.shape == (11, CFG.ue_capacity, 2) and ours.load.shape == (10, 3)
    # the planner's generator is seeded apart from the scenario: another seed, other moves
    other = run_episode(parse_policy("random").make(), CFG, s_seed, p_seed + 1, 10)
    np.testing.assert_array_equal(other.total_demand_bps, ours.total_demand_bps)
    assert not np.array_equal(other.map_positions_m, ours.map_positions_m)


# the planners that keep state between slots, each reused across runs by the sweep
# (the receding horizon without its wall-clock deadline: load must not change a plan)
REUSED = ["random", "centralized:tau=3", "da-ppo:greedy=false"]
REUSED += ["receding-horizon:horizon=2,deadline_s=inf"]


@pytest.mark.parametrize("policy", REUSED)
def test_a_reused_planner_gives_the_numbers_of_a_fresh_one(policy, tmp_path):
    """The sweep builds a planner once per worker; every run equals a freshly built one."""
    _sweep(tmp_path, [policy], runs=3, steps=6)
    for r in range(3):
        fresh = run_episode(
            parse_policy(policy).make(), CFG, scenario_seed(7, r), harness.planner_seed(7, r), 6
        )
        stored = load_run(tmp_path, policy, r)
        for key in NUMERIC + ("map_positions_m", "ue_xy_m", "ue_mask"):
            if policy.startswith("receding-horizon"):  # IPOPT and OSQP, warm-started
                np.testing.assert_allclose(stored[key], getattr(fresh, key), rtol=1e-6, atol=1e-6)
            else:
                np.testing.assert_array_equal(stored[key], getattr(fresh, key), f"run {r} {key}")
        assert load_record(tmp_path, policy, r)["failures"] == fresh.failures


def test_each_planner_is_built_once_per_sweep_and_process(monkeypatch, tmp_path):
    built = []

    def counting(**options):
        built.append(options)
        return REGISTRY["random"]()

    monkeypatch.setitem(REGISTRY, "counted", counting)
    _sweep(tmp_path / "a", ["counted", "hover"], runs=3, steps=3)
    assert len(built) == 1
    _sweep(tmp_path / "b", ["counted"], runs=2, steps=3)  # a new sweep builds afresh
    assert len(built) == 2


def test_a_learned_checkpoint_is_read_and_built_once(monkeypatch):
    import torch

    import learned.policy as lp

    calls = {"load": 0, "build": 0}
    load, build = torch.load, lp.build_model

    def counting_load(*args, **kwargs):
        calls["load"] += 1
        return load(*args, **kwargs)

    def counting_build(*args, **kwargs):
        calls["build"] += 1
        return build(*args, **kwargs)

    monkeypatch.setattr(lp.torch, "load", counting_load)
    monkeypatch.setattr(lp, "build_model", counting_build)
    planner = parse_policy("sa-ppo").make()
    assert calls == {"load": 1, "build": 1}
    assert planner.name == "sa-ppo"


# -- one move rule ---------------------------------------------------------------------


class _Returns:
    """A planner that plays ``moves`` at every slot."""

    name = "returns"

    def __init__(self, moves):
        self.moves = moves

    def reset(self, initial_state, rng):
        pass

    def act(self, state):
        return self.moves


BAD_MOVES = {
    "fraction": (np.array([0.7, 0.0, 6.0]), "got float64 0.7"),
    "integral_float": (np.array([2.0, 0.0, 6.0]), "got float64 2.0"),
    "too_big": (np.array([0, 7, 6]), "got int64 7"),
    "negative": (np.array([0, -1, 6]), "got int64 -1"),
    "bool": (np.array([True, False, True]), "got bool True"),
    "string": (np.array(["up", "up", "up"]), "got <U2 'up'"),
    "nan_displacement": (np.array([[0.0, np.nan, 0.0]] * 3), "got float64 nan"),
    "inf_displacement": (np.array([[np.inf, 0.0, 0.0]] * 3), "got float64 inf"),
}


@pytest.mark.parametrize("name", list(BAD_MOVES))
def test_a_bad_action_is_the_same_error_at_every_entry_point(name, monkeypatch, tmp_path):
    from mapopt.env import VectorEnv, parallel_env
    from mapopt.kinematics import ACTIONS_RULE

    moves, got = BAD_MOVES[name]
    expected = f"actions must be {ACTIONS_RULE}; {got}"
    messages = {}
    env = VectorEnv(CFG)
    env.reset(seed=0)
    with pytest.raises(ValueError) as err:
        env.step(moves[None])
    messages["VectorEnv.step"] = str(err.value)
    with pytest.raises(ValueError) as err:
        rollout(_Returns(moves), CFG, seed=0, steps=2)
    messages["rollout"] = str(err.value)
    with pytest.raises(ValueError) as err:
        run_episode(_Returns(moves), CFG, 0, 0, 2)
    messages["run_episode"] = str(err.value)
    if moves.ndim == 1:  # the PettingZoo adapter takes move indices only
        pz = parallel_env(CFG)
        pz.reset(seed=0)
        with pytest.raises(ValueError) as err:
            pz.step({agent: moves[i] for i, agent in enumerate(pz.agents)})
        messages["MAPParallelEnv.step"] = str(err.value)
    assert messages == dict.fromkeys(messages, expected)
    monkeypatch.setitem(REGISTRY, "bad", lambda: _Returns(moves))
    with pytest.raises(PlannerRunError) as err:
        _sweep(tmp_path, ["bad"], runs=1, steps=2)
    assert str(err.value) == f"policy 'bad' failed in run 0: ValueError: {expected}"


def test_a_wrong_shape_names_the_shape_expected_there():
    with pytest.raises(ValueError, match=r"of shape \(3,\) or \(3, 3\); got shape \(2,\)"):
        rollout(_Returns(np.array([6, 6])), CFG, seed=0, steps=1)


# -- the sweep ---------------------------------------------------------------------------


def test_common_random_numbers_across_policies(tmp_path):
    policies = ["hover", "random", "centralized:tau=3"]
    _sweep(tmp_path, policies, runs=2, steps=10)
    for r in range(2):
        runs = {p: load_run(tmp_path, p, r) for p in policies}
        base = runs["hover"]
        for p, arr in runs.items():
            np.testing.assert_array_equal(arr["total_demand_bps"], base["total_demand_bps"], p)
            np.testing.assert_array_equal(arr["ue_xy_m"], base["ue_xy_m"], p)
            np.testing.assert_array_equal(arr["ue_mask"], base["ue_mask"], p)
            np.testing.assert_array_equal(arr["map_positions_m"][0], base["map_positions_m"][0])
        # the UEs really move, and the planners really differ
        assert not np.array_equal(base["ue_xy_m"][0], base["ue_xy_m"][-1])
        assert not np.array_equal(runs["random"]["sum_rate_bps"], base["sum_rate_bps"])
        assert load_record(tmp_path, "random", r)["scenario_seed"] == scenario_seed(7, r)
    # different runs are different realisations
    a, b = load_run(tmp_path, "hover", 0), load_run(tmp_path, "hover", 1)
    assert not np.array_equal(a["total_demand_bps"], b["total_demand_bps"])


@pytest.mark.parametrize("name", list(CHEAP))
def test_every_available_planner_is_feasible_and_served_at_most_one(name, tmp_path):
    policy = CHEAP[name]
    assert available([policy])[policy] is None  # every planner is installed with the test extra
    summary = _sweep(tmp_path, [policy], runs=2, steps=6)
    s = summary.policies[policy]
    assert s.violations == 0
    assert 0.0 <= s.served_fraction <= 1.0
    assert 0.0 <= s.coverage <= 1.0 + 1e-12
    for r in range(2):
        arr = load_run(tmp_path, policy, r)
        assert np.all(arr["violations"] == 0)
        assert np.all(arr["sum_rate_bps"] <= arr["total_demand_bps"] * (1 + 1e-12))
        assert np.all(arr["decision_s"] >= 0)
    failures = s.solver_failures
    if name == "receding-horizon":  # the one planner whose solver can fail: a count per slot
        assert isinstance(failures, int) and 0 <= failures <= 2 * 6
    else:
        assert failures is None


def test_summary_files_and_scores(tmp_path):
    policies = ["hover", "centralized:tau=5"]
    summary = _sweep(tmp_path, policies, runs=3, steps=6, plots=True)
    data = json.loads((tmp_path / "summary.json").read_text())
    assert list(data["policies"]) == policies  # keys: the strings exactly as given
    assert store.config_from_json(data["config"]) == CFG
    assert (data["seed"], data["steps"], data["runs"]) == (7, 6, 3)
    for p in policies:
        s = data["policies"][p]
        assert list(s)[: len(SUMMARY_KEYS)] == list(SUMMARY_KEYS)
        per_run = [load_run(tmp_path, p, r)["sum_rate_bps"].mean() / 1e6 for r in range(3)]
        assert s["sum_rate_mbps"] == pytest.approx(np.mean(per_run))
        half = stats.t.ppf(0.975, 2) * np.std(per_run, ddof=1) / np.sqrt(3)
        assert s["ci95_mbps"] == pytest.approx(half)
        assert s["runs"] == 3 and s["decision_ms_p95"] >= 0
    with open(tmp_path / "per_slot.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == PER_SLOT_COLUMNS
    assert len(rows) == 2 * 6
    r0 = [row for row in rows if row["policy"] == "hover" and row["t"] == "0"][0]
    first = [load_run(tmp_path, "hover", r)["sum_rate_bps"][0] / 1e6 for r in range(3)]
    assert float(r0["sum_rate_mbps_mean"]) == pytest.approx(np.mean(first))
    for name in ("sum_rate.png", "load.png", "trajectories.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "hover" in summary.table() and "centralized:tau=5" in summary.table()
    # the scores are read by attribute; summary.json holds exactly their fields, in order
    for p in policies:
        scores = summary.policies[p]
        assert isinstance(scores, Scores)
        assert list(data["policies"][p]) == [f.name for f in dataclasses.fields(Scores)]
        assert data["policies"][p] == json.loads(json.dumps(scores.to_dict()))
        assert len(scores.load_per_map) == CFG.n_maps and len(scores.per_run_sum_rate_mbps) == 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        summary.policies["hover"].sum_rate_mbps = 0.0


def test_single_run_has_no_interval(tmp_path):
    summary = _sweep(tmp_path, ["hover"], runs=1, steps=4)
    assert summary.policies["hover"].ci95_mbps is None
    assert json.loads((tmp_path / "summary.json").read_text())["policies"]["hover"]["runs"] == 1


def test_bad_sweep_arguments(tmp_path):
    for kw in (
        {"runs": 0},
        {"steps": -1},
        {"backend": "dask"},
        {"jobs": 0},
        {"address": "auto"},
    ):
        with pytest.raises(ValueError):
            _sweep(tmp_path / "bad", ["hover"], **kw)
    with pytest.raises(PolicyError):
        _sweep(tmp_path / "bad", ["hover", "greedy"])
    _sweep(tmp_path / "one", ["hover"], runs=1, steps=3)
    with pytest.raises(ValueError, match="another config"):
        run_sweep(CFG, ["hover"], 1, 3, seed=8, out_dir=tmp_path / "one", progress=False)


def test_resumed_sweep_equals_uninterrupted(tmp_path):
    policies = ["hover", "random"]
    full = _sweep(tmp_path / "full", policies, runs=3, steps=8)
    part = tmp_path / "part"
    _sweep(part, policies, runs=1, steps=8)  # stopped after run 0
    npz0, js0 = run_paths(part, "random", 0)
    stamps = (npz0.stat().st_mtime_ns, js0.stat().st_mtime_ns)
    # a kill in the middle of writing leaves at most a temporary file behind,
    # and a data file without its record counts as not done
    (npz0.parent / ".run_00001.npz.12345.tmp").write_bytes(b"torn")
    npz1, _ = run_paths(part, "hover", 1)
    npz1.parent.mkdir(parents=True, exist_ok=True)
    npz1.write_bytes(b"not an npz")
    resumed = _sweep(part, policies, runs=3, steps=8)
    assert _scores(resumed) == _scores(full)
    _same_runs(tmp_path / "full", part, policies, 3)
    assert (npz0.stat().st_mtime_ns, js0.stat().st_mtime_ns) == stamps  # not recomputed
    a = json.loads((tmp_path / "full" / "summary.json").read_text())["policies"]
    b = json.loads((part / "summary.json").read_text())["policies"]
    for p in policies:
        for key in ("sum_rate_mbps", "ci95_mbps", "served_fraction", "load", "coverage"):
            assert a[p][key] == b[p][key]


@pytest.mark.slow
def test_killed_sweep_resumes(tmp_path):
    """SIGKILL a sweep in the middle of run 2, resume it: the same numbers as uninterrupted."""
    policies = ["hover", "centralized:tau=4"]
    out = tmp_path / "killed"
    script = textwrap.dedent(
        f"""
        import json, os, signal
        from evaluation import harness
        from mapopt import ScenarioConfig
        original = harness.run_episode
        def run_episode(planner, config, s_seed, p_seed, steps):
            if s_seed == harness.scenario_seed(7, 2) and planner.name != "hover":
                os.kill(os.getpid(), signal.SIGKILL)
            return original(planner, config, s_seed, p_seed, steps)
        harness.run_episode = run_episode
        cfg = ScenarioConfig.from_dict(json.loads({json.dumps(CFG.to_dict())!r}))
        harness.run_sweep(cfg, {policies!r}, runs=4, steps=8, seed=7, out_dir={str(out)!r},
                          progress=False, plots=False)
        """
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == -9, proc.stderr
    assert not (out / "summary.json").exists()
    done = sorted(p.name for p in (out / "runs").rglob("*.json"))
    assert done.count("run_00002.json") == 1  # hover's run 2 finished, centralized's did not
    resumed = _sweep(out, policies, runs=4, steps=8)
    full = _sweep(tmp_path / "full", policies, runs=4, steps=8)
    assert _scores(resumed) == _scores(full)
    _same_runs(out, tmp_path / "full", policies, 4)


def test_local_processes_agree_with_in_process(tmp_path):
    policies = ["hover", "random", "centralized:tau=4"]
    one = _sweep(tmp_path / "j1", policies, runs=3, steps=6, jobs=1)
    two = _sweep(tmp_path / "j2", policies, runs=3, steps=6, jobs=2)
    assert _scores(one) == _scores(two)
    _same_runs(tmp_path / "j1", tmp_path / "j2", policies, 3)


@pytest.mark.slow
def test_ray_agrees_with_local(tmp_path):
    import ray  # in the test extra: a missing ray fails this test rather than skipping it

    policies = ["hover", "random", "centralized:tau=4"]
    local = _sweep(tmp_path / "local", policies, runs=3, steps=6, jobs=1)
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = _sweep(tmp_path / "ray", policies, runs=3, steps=6, backend="ray", jobs=2)
        assert ray.is_initialized()  # the harness leaves an instance it did not start alone
    finally:
        if started:
            ray.shutdown()
    assert _scores(remote) == _scores(local)
    _same_runs(tmp_path / "local", tmp_path / "ray", policies, 3)


_RAY_SWEEP = """
import json, sys
from evaluation.harness import run_sweep
from mapopt import ScenarioConfig
cfg = ScenarioConfig.from_dict(json.loads(sys.argv[2]))
run_sweep(cfg, ["hover"], runs=500, steps=40, seed=7, out_dir=sys.argv[1], backend="ray",
          jobs=1, progress=False, plots=False)
"""


def _process_tree(root):
    """pid -> start time of ``root``'s living descendants (zombies excluded), from /proc."""
    procs = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                rest = Path(f"/proc/{name}/stat").read_bytes().rsplit(b")", 1)[1].split()
            except (OSError, IndexError):
                continue
            procs[int(name)] = (int(rest[1]), rest[19], rest[0])
    found, stack = {}, [root]
    while stack:
        parent = stack.pop()
        for pid, (ppid, start, state) in procs.items():
            if ppid == parent and pid not in found:
                found[pid] = (start, state)
                stack.append(pid)
    return {p: start for p, (start, state) in found.items() if state != b"Z"}


def _alive(pid, start):
    try:
        rest = Path(f"/proc/{pid}/stat").read_bytes().rsplit(b")", 1)[1].split()
    except (OSError, IndexError):
        return False
    return rest[19] == start and rest[0] != b"Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads the process table from /proc")
def test_ray_processes_end_with_a_killed_sweep(tmp_path):
    """kill -9 of a sweep on a local Ray instance: its node processes, agents, workers and
    watchdog are all gone within seconds (the agents used to outlive it a minute or two)."""

    out, started = tmp_path / "out", {}
    driver = subprocess.Popen(
        [sys.executable, "-c", _RAY_SWEEP, str(out), json.dumps(CFG.to_dict())],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 180
        while not run_paths(out, "hover", 0)[1].exists():  # Ray and a worker are up
            assert driver.poll() is None and time.monotonic() < deadline, "no run was stored"
            time.sleep(0.2)
        time.sleep(2 * harness.RAY_WATCH_POLL_S + 0.5)  # the watchdog has seen the worker
        started = _process_tree(driver.pid)
        names = {p: Path(f"/proc/{p}/cmdline").read_bytes()[:300] for p in started}
        assert any(b"raylet" in n for n in names.values()), names
        assert len(started) >= 5, names  # gcs, raylet, agents, a worker, the watchdog
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=30)
        deadline = time.monotonic() + 20
        left = started
        while left and time.monotonic() < deadline:
            time.sleep(0.5)
            left = {p: t for p, t in left.items() if _alive(p, t)}
        assert not left, {p: names[p] for p in left}
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait(timeout=30)
        for pid, start in started.items():  # what a failure left behind: only those
            if _alive(pid, start):
                os.kill(pid, signal.SIGKILL)


def test_learned_policy_from_a_checkpoint(tmp_path):
    """An untrained DA-PPO network through the harness: feasible moves, CRN, same in workers."""
    import learned
    from learned.policy import make_checkpoint, save_checkpoint

    ckpt = make_checkpoint(
        kind="policy",
        model=learned.ActorCritic(learned.ModelConfig()),
        algo="da-ppo",
        scenario_config=CFG,
        train_config={},
        seed=0,
        updates_done=0,
        runs_done=0,
        agent_steps=0,
        training_wall_s=0.0,
        final_metrics={},
        commit=None,
    )
    path = save_checkpoint(ckpt, tmp_path / "untrained.pt")
    policy = f"da-ppo:checkpoint={path}"
    summary = _sweep(tmp_path / "out", ["hover", policy], runs=2, steps=6)
    s = summary.policies[policy]
    assert s.violations == 0 and 0.0 <= s.served_fraction <= 1.0
    for r in range(2):
        a, b = load_run(tmp_path / "out", policy, r), load_run(tmp_path / "out", "hover", r)
        np.testing.assert_array_equal(a["total_demand_bps"], b["total_demand_bps"])


# -- stored runs are validated, never trusted ------------------------------------------------


def _strict_json(path):
    """Parse ``path`` refusing NaN and infinities, as strict JSON parsers do."""

    def refuse(name):
        raise ValueError(f"{path} holds the non-JSON constant {name}")

    return json.loads(Path(path).read_text(), parse_constant=refuse)


def _rewrite_npz(npz, js, change, fix_checksum):
    """Change the stored arrays of a run (``change(arrays)`` edits the dict in place)."""
    with np.load(npz) as data:
        arrays = {k: data[k] for k in data.files}
    change(arrays)
    np.savez_compressed(npz, **arrays)
    if fix_checksum:  # a consistent file: only the content checks can catch it
        record = json.loads(js.read_text())
        record["arrays_sha256"] = store.arrays_digest(arrays)
        record["record_sha256"] = store.record_digest(record)
        js.write_text(json.dumps(record))


def _edit_record(js, resign=True, **changes):
    """Edit (None: delete) fields of a run record; ``resign``: with a matching
    ``record_sha256``, so that only the content checks can catch it."""
    record = json.loads(js.read_text())
    for key, value in changes.items():
        if value is None:
            record.pop(key)
        else:
            record[key] = value
    if resign:
        record["record_sha256"] = store.record_digest(record)
    js.write_text(json.dumps(record))


def _flip_byte(path, where=0.5):
    data = bytearray(path.read_bytes())
    data[int(len(data) * where)] ^= 0xFF
    path.write_bytes(bytes(data))


def _scale(key, factor):
    def change(a):
        a[key] = (a[key] * factor).astype(a[key].dtype)

    return change


def _set(key, index, value):
    def change(a):
        a[key][index] = value

    return change


def _cut(n):
    def change(a):
        for key in a:
            a[key] = a[key][:n]

    return change


DAMAGE = {  # name -> (damage(npz, js), the reason named on stderr)
    "bit flip": (lambda npz, js: _flip_byte(npz), r"unreadable|checksum mismatch"),
    "flip in data": (
        lambda npz, js: _rewrite_npz(npz, js, _scale("coverage", 0.5), False),
        "checksum mismatch",
    ),
    "truncated": (
        lambda npz, js: npz.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2]),
        "unreadable",
    ),
    "not a zip": (
        lambda npz, js: npz.write_bytes(b"garbage" * 50),
        r"unreadable \(not an .npz archive\)",
    ),
    "served 7.5": (lambda npz, js: _edit_record(js, served_fraction=7.5), "served_fraction=7.5"),
    "edited record": (
        lambda npz, js: _edit_record(js, resign=False, failures=3),
        r"record checksum mismatch",
    ),
    "served inconsistent": (
        lambda npz, js: _edit_record(js, served_fraction=0.01),
        "served_fraction=0.01 is not that of the arrays",
    ),
    "sum-rate 1e15": (
        lambda npz, js: _rewrite_npz(npz, js, _set("sum_rate_bps", 1, 1e15), True),
        r"sum_rate_bps\[1\]=.* is outside \[0, total_demand_bps\]",
    ),
    "sum-rate 1e15, stale checksum": (
        lambda npz, js: _rewrite_npz(npz, js, _set("sum_rate_bps", 1, 1e15), False),
        r"sum_rate_bps\[1\]=.* is outside",
    ),
    "NaN": (
        lambda npz, js: _rewrite_npz(npz, js, _set("load", (2, 0), np.nan), True),
        "load holds NaN",
    ),
    "load 2": (
        lambda npz, js: _rewrite_npz(npz, js, _set("load", (2, 0), 2.0), True),
        r"load\[2, 0\]=.* is outside \[0, 1\]",
    ),
    "coverage -1": (
        lambda npz, js: _rewrite_npz(npz, js, _set("coverage", 0, -1.0), True),
        r"coverage\[0\]=.* is outside \[0, 1\]",
    ),
    "negative time": (
        lambda npz, js: _rewrite_npz(npz, js, _set("decision_s", 0, -1.0), True),
        r"decision_s\[0\]=.* is outside",
    ),
    "outside the zone": (
        lambda npz, js: _rewrite_npz(npz, js, _set("map_positions_m", (3, 0, 0), 5e3), True),
        r"map_positions_m\[3, 0, 0\]=.* is outside the zone",
    ),
    "cut to 3 slots": (
        lambda npz, js: _rewrite_npz(npz, js, _cut(3), True),
        r"sum_rate_bps has shape \(3,\); the record \(steps=6",
    ),
    "old layout": (
        lambda npz, js: _edit_record(js, schema_version=None),
        r"no schema version \(written by an older mapopt\)",
    ),
    "bad record": (lambda npz, js: js.write_text('{"policy": NaN'), "unreadable record"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_run_is_named_and_recomputed(damage, tmp_path, capsys):
    harm, reason = DAMAGE[damage]
    full = _sweep(tmp_path, ["hover"], runs=2, steps=6)
    npz, js = run_paths(tmp_path, "hover", 1)
    untouched = run_paths(tmp_path, "hover", 0)[0].stat().st_mtime_ns
    harm(npz, js)
    capsys.readouterr()
    again = _sweep(tmp_path, ["hover"], runs=2, steps=6)
    err = capsys.readouterr().err.strip().splitlines()
    on_record = ("served 7.5", "edited record", "served inconsistent", "old layout", "bad record")
    bad = js if damage in on_record else npz
    assert len(err) == 1, err  # one line, naming the file and why
    assert err[0].startswith(f"{bad}: ") and err[0].endswith("; recomputing"), err
    assert re.search(reason, err[0]), err
    assert _scores(again) == _scores(full)  # the true numbers, not the damaged ones
    assert run_paths(tmp_path, "hover", 0)[0].stat().st_mtime_ns == untouched
    load_run(tmp_path, "hover", 1, config=CFG)  # stored afresh, valid
    _sweep(tmp_path, ["hover"], runs=2, steps=6)
    assert capsys.readouterr().err == ""  # nothing left to recompute


def test_a_damaged_run_read_directly_raises_naming_the_file(tmp_path):
    _sweep(tmp_path, ["hover"], runs=1, steps=6)
    npz, js = run_paths(tmp_path, "hover", 0)
    _edit_record(js, served_fraction=7.5)
    for read in (
        lambda: load_run(tmp_path, "hover", 0),
        lambda: load_record(tmp_path, "hover", 0),
        lambda: harness.summarise(tmp_path, CFG, ["hover"], runs=1, steps=6, seed=7),
    ):
        with pytest.raises(store.StoredRunError, match=re.escape(f"{js}: served_fraction=7.5")):
            read()
    assert issubclass(store.StoredRunError, ValueError)


def test_records_carry_a_schema_version_and_a_checksum(tmp_path):
    _sweep(tmp_path, ["hover"], runs=1, steps=5)
    npz, js = run_paths(tmp_path, "hover", 0)
    record = _strict_json(js)
    assert record["schema"] == "mapopt.run"
    assert record["schema_version"] == store.RUN_SCHEMA_VERSION
    assert (record["steps"], record["n_maps"], record["k_max"]) == (5, CFG.n_maps, CFG.n_ues)
    with np.load(npz) as data:
        arrays = {k: data[k] for k in data.files}
    assert record["arrays_sha256"] == store.arrays_digest(arrays)
    changed = dict(arrays, coverage=np.nextafter(arrays["coverage"], 2))  # one ulp
    assert store.arrays_digest(changed) != record["arrays_sha256"]


def test_outputs_are_strict_json_with_null_for_missing_values(tmp_path):
    _sweep(tmp_path, ["hover", "random"], runs=1, steps=4)  # one run: no interval, no spread
    data = _strict_json(tmp_path / "summary.json")
    for p in ("hover", "random"):
        assert data["policies"][p]["ci95_mbps"] is None
        assert data["policies"][p]["sum_rate_std_mbps"] is None
    assert data["config"]["observation"]["sensing_range_m"] == "inf"  # not Infinity
    assert store.config_from_json(data["config"]) == CFG
    assert store.config_from_json(_strict_json(tmp_path / "sweep.json")["config"]) == CFG
    for js in (tmp_path / "runs").rglob("*.json"):
        _strict_json(js)
    with pytest.raises(ValueError, match="not JSON compliant"):
        store.write_json(tmp_path / "x.json", {"a": float("nan")})
    assert not (tmp_path / "x.json").exists()


# -- one writer per output directory -----------------------------------------------------------

_HOLD_SWEEP = """
import json, sys, time
from pathlib import Path
from evaluation import harness
from mapopt import ScenarioConfig
out, gate = Path(sys.argv[1]), Path(sys.argv[2])
original = harness.run_episode
def run_episode(*args):
    print("running", flush=True)  # the lock is held from here on
    while not gate.exists():
        time.sleep(0.05)
    return original(*args)
harness.run_episode = run_episode
cfg = ScenarioConfig.from_dict(json.loads(sys.argv[3]))
harness.run_sweep(cfg, ["hover"], runs=1, steps=3, seed=7, out_dir=out, progress=False,
                  plots=False)
"""


def test_a_second_sweep_on_the_same_directory_refuses(tmp_path, capsys):
    from evaluation import cli

    out, gate = tmp_path / "out", tmp_path / "gate"
    cfg = CFG
    first = subprocess.Popen(
        [sys.executable, "-c", _HOLD_SWEEP, str(out), str(gate), json.dumps(cfg.to_dict())],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert first.stdout.readline().strip() == "running", first.stderr.read()
        with pytest.raises(ValueError, match=rf"{re.escape(str(out))} .*pid {first.pid}\)"):
            run_sweep(cfg, ["hover"], runs=1, steps=3, seed=7, out_dir=out, progress=False)
        assert not run_paths(out, "hover", 0)[1].exists()  # the second one computed nothing
        # the CLI: exit 2 and one line naming the directory and the holder
        rc = cli.main(["compare", "--policies", "hover", "--runs", "1", "--steps", "3",
                       "--out", str(out), "--no-progress", "--no-plots"])  # fmt: skip
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, err
        assert str(out) in err[0] and f"pid {first.pid}" in err[0]
    finally:
        gate.touch()
        assert first.wait(timeout=60) == 0, first.stderr.read()
    first.stdout.close()
    first.stderr.close()
    # released at the end: the next sweep goes ahead and finds the run done
    stamp = run_paths(out, "hover", 0)[1].stat().st_mtime_ns
    run_sweep(cfg, ["hover"], runs=1, steps=3, seed=7, out_dir=out, progress=False, plots=False)
    assert run_paths(out, "hover", 0)[1].stat().st_mtime_ns == stamp


def test_the_lock_dies_with_its_holder(tmp_path):
    from evaluation.store import DirectoryBusy, DirectoryLock

    script = (
        "import sys, time\nfrom evaluation.store import DirectoryLock\n"
        "DirectoryLock(sys.argv[1]).acquire()\nprint('held', flush=True)\ntime.sleep(60)\n"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", script, str(tmp_path)], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(DirectoryBusy, match=f"pid {holder.pid}"):
            DirectoryLock(tmp_path).acquire()
    finally:
        holder.kill()  # SIGKILL: no clean-up runs, the system drops the lock
        holder.wait(timeout=30)
        holder.stdout.close()
    with DirectoryLock(tmp_path):  # free again; and the same process may take it again after
        pass
    with DirectoryLock(tmp_path):
        with pytest.raises(DirectoryBusy):
            DirectoryLock(tmp_path).acquire()  # one writer even within a process


# -- planner identity --------------------------------------------------------------------


class _Versioned:
    """The random planner under a name whose ``identity`` (a weights version) can change."""

    name = "versioned"
    version = {"weights": "v1"}
    played: list[str] = []

    def __init__(self):
        self._inner = REGISTRY["random"]()

    @property
    def identity(self):
        return dict(_Versioned.version)

    def reset(self, initial_state, rng):
        _Versioned.played.append(_Versioned.version["weights"])
        self._inner.reset(initial_state, rng)

    def act(self, state):
        return self._inner.act(state)


def test_a_stored_run_of_another_planner_identity_is_named_and_played_again(
    monkeypatch, tmp_path, capsys
):
    monkeypatch.setitem(REGISTRY, "versioned", _Versioned)
    monkeypatch.setattr(_Versioned, "version", {"weights": "v1"})
    monkeypatch.setattr(_Versioned, "played", [])
    _sweep(tmp_path, ["versioned", "hover"], runs=2, steps=4)
    assert load_record(tmp_path, "versioned", 1)["planner_identity"] == {"weights": "v1"}
    assert load_record(tmp_path, "hover", 1)["planner_identity"] is None
    assert store.run_is_stored(tmp_path, "versioned", 1, {"weights": "v1"})
    _sweep(tmp_path, ["versioned", "hover"], runs=2, steps=4)  # same identity: nothing played
    assert _Versioned.played == ["v1", "v1"]
    capsys.readouterr()

    _Versioned.version = {"weights": "v2"}  # retrained under the same policy string
    assert not store.run_is_stored(tmp_path, "versioned", 1, {"weights": "v2"})
    _sweep(tmp_path, ["versioned", "hover"], runs=2, steps=4)
    err = capsys.readouterr().err.strip().splitlines()
    assert _Versioned.played == ["v1", "v1", "v2", "v2"]  # hover's runs were kept
    assert len(err) == 2 and all(
        line.endswith("played by another 'versioned' (weights: 'v1' -> 'v2'); recomputing")
        for line in err
    ), err
    assert load_record(tmp_path, "versioned", 0)["planner_identity"] == {"weights": "v2"}


def test_a_record_without_an_identity_is_played_again(monkeypatch, tmp_path, capsys):
    # schema 2 requires planner_identity: a record without one (older layouts are
    # recomputed by their version) cannot tell which weights played it
    monkeypatch.setitem(REGISTRY, "versioned", _Versioned)
    monkeypatch.setattr(_Versioned, "version", {"weights": "v1"})
    monkeypatch.setattr(_Versioned, "played", [])
    _sweep(tmp_path, ["versioned"], runs=1, steps=4)
    js = run_paths(tmp_path, "versioned", 0)[1]
    _edit_record(js, planner_identity=None)  # drops it, checksum made to match
    _Versioned.version = {"weights": "v2"}
    assert not store.run_is_stored(tmp_path, "versioned", 0, {"weights": "v2"})
    capsys.readouterr()
    _sweep(tmp_path, ["versioned"], runs=1, steps=4)
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"{js}: planner_identity=None is invalid: must be present (None for a "
                   "planner without an identity); recomputing"], err  # fmt: skip
    assert _Versioned.played == ["v1", "v2"]
    assert load_record(tmp_path, "versioned", 0)["planner_identity"] == {"weights": "v2"}


def test_all_cores_become_the_most_runs_that_fit_in_memory(tmp_path, monkeypatch, capsys):
    """jobs=-1 on a machine whose memory holds two runs at once but not four: the sweep runs
    two at a time (and says so) instead of being refused; an explicit 4 is still refused."""
    args = (CFG, ["hover"], 4, 4)  # runs, steps; no bound (its estimate is the same per job)
    two = harness.estimate_sweep(*args, jobs=2).memory_bytes
    three = harness.estimate_sweep(*args, jobs=3).memory_bytes
    monkeypatch.setattr(harness, "cores", lambda: 4)
    monkeypatch.setattr(harness, "available_memory_bytes", lambda: (two + three) // 2)
    assert harness.fitting_jobs(*args, jobs=-1) == 2
    assert harness.fitting_jobs(*args, jobs=4) == 4  # the caller's count is kept...
    with pytest.raises(ValueError, match="fewer jobs"):  # ...and refused
        _sweep(tmp_path / "four", ["hover"], runs=4, steps=4, jobs=4)
    given = []

    def in_process(tasks, jobs, done):  # the pool the sweep asks for, played here
        given.append(jobs)
        for task in tasks:
            done(harness._task(*task))

    monkeypatch.setattr(harness, "_execute_loky", in_process)
    _sweep(tmp_path / "all", ["hover"], runs=4, steps=4, jobs=-1, bound_slots=0)
    assert given == [2] and "2 runs at once of 4 cores" in capsys.readouterr().err
    assert len(load_runs(tmp_path / "all").records) == 4
    monkeypatch.setattr(harness, "available_memory_bytes", lambda: 1)
    assert harness.fitting_jobs(*args, jobs=-1) == -1  # nothing fits: refused as before
