"""Issue 22: every public callable, fed hostile values one argument at a time.

Which callables: the public API is every function and class named in the ``__all__``
of one of the four packages (mapopt, baselines, learned, evaluation) or of one of their
public modules (no part of the dotted name starts with ``_``); a public module without
``__all__`` contributes the functions and classes it defines whose names do not start
with ``_``. A callable reached under several names is swept once, under the module that
defines it; names re-exported from other libraries (CasADi's ``exp`` in
``baselines.casadi_ops``), exception classes and ``typing.Protocol`` classes are not
constructors of this API and are left out. The list is discovered at collection, so a
new public function is swept (or this file fails until it is listed in ``NOT_SWEPT``
with a reason) without editing the test.

How: every parameter in turn gets hostile values of its sample's kind (huge, tiny,
NaN, inf, wrong-typed, wrong-shaped; for a scenario config, one with an absurd size
field), the others keep valid samples (the defaults, or ``SAMPLES``). Each call runs in
a worker process (``python3 tests/test_api_sweep.py --worker``) under an address-space
limit (``MEMORY_LIMIT_BYTES``), with warnings turned into errors and a per-call timer
(``CALL_TIMEOUT_S``); the parent kills and restarts a worker that stops answering.

Accepted outcomes: a ValueError or TypeError whose message names the argument (or, for
a config, the config field that was made absurd), or a result in which every float is
finite (a non-finite value already in the valid call's result at the same place, such
as ``ObservationConfig.sensing_range_m = inf``, is the model's own). Anything else
fails: another exception, a message not naming the argument, a NaN/inf the valid call
did not have, a warning, a MemoryError, a timeout. Nothing is marked xfail.

``python3 tests/test_api_sweep.py --list`` prints the cases; ``studies/hostile.py``
runs the same table (:func:`sweep_cases`) and counts the outcomes.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import importlib
import inspect
import json
import math
import os
import pkgutil
import re
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mapopt", "baselines", "learned", "evaluation")

#: Seconds one call may take before it counts as a hang (absurd sizes must be refused
#: up front, not attempted).
CALL_TIMEOUT_S = 3.0
#: Seconds past the timer after which the parent kills a worker stuck in C code.
KILL_GRACE_S = 4.0
#: Seconds a worker may take to import the packages and build its samples.
STARTUP_TIMEOUT_S = 120.0
#: Address-space limit of the worker: far below the machine, far above a valid call.
MEMORY_LIMIT_BYTES = 3 * 2**30

OUTCOMES = ("clear", "correct", "silent", "crash", "hang")
ACCEPTED = ("clear", "correct")

# -- callables that are not swept, each with the reason -------------------------------------
_RECORD = "plain record: stores what the code that fills it computed; its producers are swept"
_LONG = "a valid call runs an experiment (seconds to hours); its settings class is swept"
_ENTRY = "command-line entry point (argv); studies/hostile.py and test_cli run the CLI"
_FIGURE = "draws a matplotlib figure from stored per-slot arrays (checked by load_run)"
_SYMBOLIC = "CasADi shim for the surrogate's symbolic graph, not a numeric entry point"
_TRAINING = "needs a live optimizer/rollout of a training run; train() is the entry point"
_STORED = "needs a reproduce or robustness result directory that only a long run writes"

NOT_SWEPT: dict[str, str] = {
    "mapopt.snapshot.SnapshotResult": _RECORD,
    "mapopt.network.NetworkState": _RECORD,
    "mapopt.network.ChannelDraws": _RECORD,
    "mapopt.planning.Rollout": _RECORD,
    "mapopt.planning.EpisodeFuture": _RECORD,  # made by episode_future, which is swept
    "mapopt.city.City": _RECORD,  # made by generate_city and read_footprints, both swept
    "mapopt.scenario.UEPopulation": _RECORD,
    "learned.train.TrainResult": _RECORD,
    "evaluation.stats.Interval": _RECORD,
    "evaluation.harness.Scores": _RECORD,
    "evaluation.harness.Summary": _RECORD,
    "evaluation.policies.PolicySpec": _RECORD,
    "evaluation.study.Experiment": _RECORD,
    "evaluation.harness.SweepEstimate": _RECORD,
    "baselines.bound.BoundResult": _RECORD,
    "baselines.bound.EpisodeBound": _RECORD,
    "evaluation.harness.BoundSummary": _RECORD,
    "evaluation.study.StudyResult": _RECORD,
    "evaluation.plots.Line": _RECORD,
    "evaluation.plots.Bars": _RECORD,
    "evaluation.plots.Marks": _RECORD,
    "evaluation.plots.Dots": _RECORD,
    "evaluation.plots.Points": _RECORD,
    "evaluation.plots.Panel": _RECORD,
    "baselines.checks.check_act": "episode=None is the Planner protocol's act before reset "
    "(a RuntimeError, tested per planner in test_hardening_baselines)",
    # built by every slot of rollout; check_planner_state is its validator (swept)
    "mapopt.planning.PlannerState": _RECORD,
    "evaluation.policies.LazyFactory": "registry plumbing: imports a module named in REGISTRY",
    "learned.train.train": _LONG,
    "evaluation.harness.run_sweep": _LONG,
    "evaluation.study.run": _LONG,
    "evaluation.study.learned_goals": _STORED,
    "evaluation.study.orderings": _STORED,
    "evaluation.plots.main": _ENTRY,
    "evaluation.plots.training_figure": _FIGURE,
    "evaluation.plots.panels_figure": _FIGURE,
    "evaluation.plots.top_view": _FIGURE,
    "evaluation.cli.main": _ENTRY,
    "evaluation.plots.draw_band": _FIGURE,
    "evaluation.plots.legend_below": _FIGURE,
    "evaluation.plots.legend_right": _FIGURE,
    "evaluation.plots.load_figure": _FIGURE,
    "evaluation.plots.save_png": _FIGURE,
    "evaluation.plots.sum_rate_figure": _FIGURE,
    "evaluation.plots.trajectories_figure": _FIGURE,
    "evaluation.plots.write_figures": _FIGURE,
    "baselines.casadi_ops.asarray": _SYMBOLIC,
    "baselines.casadi_ops.degrees": _SYMBOLIC,
    "baselines.casadi_ops.where": _SYMBOLIC,
    "baselines.casadi_ops.zeros_like": _SYMBOLIC,
    "learned.train.collect_runs": _TRAINING,
    "learned.policy.upgrade_checkpoint": "needs a checkpoint of the previous format version",
    "learned.train.ppo_update": _TRAINING,
}

#: Parameters left at their sample: an array-namespace hook (numpy or casadi_ops) is
#: duck-typed by design, and a progress/log callback is the caller's own code.
FIXED_PARAMETERS = {"xp", "log"}


#: Functions (or modules of them) told by an argument what to call a value in a message:
#: that argument's sample counts as naming it.
NAMED_BY_ARGUMENT = {
    "mapopt.validation": "sample_name",  # the ``name`` argument
    "mapopt.validation.check_memory": "f(n=3)",  # the ``what`` argument
    "mapopt.storage.as_path": "out_dir",  # the ``name`` argument
}


def _owned(obj: Any) -> bool:
    return (getattr(obj, "__module__", None) or "").split(".")[0] in PACKAGES


def _is_protocol(obj: Any) -> bool:
    return inspect.isclass(obj) and bool(getattr(obj, "_is_protocol", False))


def public_callables() -> dict[str, Any]:
    """Qualified name (defining module + name) -> the callable, by the rule at the top."""
    found: dict[str, Any] = {}
    for pkg_name in PACKAGES:
        pkg = importlib.import_module(pkg_name)
        names = [pkg_name] + [
            info.name
            for info in pkgutil.walk_packages(pkg.__path__, pkg_name + ".")
            if not any(part.startswith("_") for part in info.name.split("."))
        ]
        for module_name in names:
            module = importlib.import_module(module_name)
            if hasattr(module, "__all__"):
                public = list(module.__all__)
            else:
                public = [
                    n
                    for n, o in vars(module).items()
                    if not n.startswith("_")
                    and (inspect.isfunction(o) or inspect.isclass(o))
                    and getattr(o, "__module__", None) == module_name
                ]
            for name in public:
                obj = getattr(module, name, None)
                if not callable(obj) or not _owned(obj):
                    continue
                if inspect.isclass(obj) and (issubclass(obj, BaseException) or _is_protocol(obj)):
                    continue
                found.setdefault(f"{obj.__module__}.{obj.__qualname__}", obj)
    return dict(sorted(found.items()))


# -- valid samples ---------------------------------------------------------------------------
def _small_config() -> Any:
    from mapopt import ScenarioConfig

    return ScenarioConfig(n_maps=2, n_ues=6, episode_length_slots=4)


def _rng() -> np.random.Generator:
    return np.random.default_rng(0)


def _positions(batch: tuple[int, ...] = ()) -> np.ndarray:
    return np.broadcast_to(
        np.array([[60.0, 60.0, 30.0], [140.0, 120.0, 40.0]]), (*batch, 2, 3)
    ).copy()


def _ues(dims: int = 2, batch: tuple[int, ...] = ()) -> np.ndarray:
    xy = np.array([[50, 50], [60, 55], [70, 40], [150, 130], [140, 120], [130, 140]], float)
    if dims == 3:
        xy = np.concatenate([xy, np.full((6, 1), 1.5)], axis=1)
    return np.broadcast_to(xy, (*batch, *xy.shape)).copy()


def _trajectory() -> np.ndarray:
    # (T+1, M, 3): two MAPs, three slot boundaries
    return np.stack([_positions(), _positions() + [5.0, 0.0, 0.0], _positions() + [5.0, 5.0, 0.0]])


def _model_config() -> Any:
    from learned.model import ModelConfig

    return ModelConfig()


def _model() -> Any:
    from learned.model import ActorCritic

    return ActorCritic(_model_config())


def _env() -> Any:
    from mapopt.env import VectorEnv

    env = VectorEnv(_small_config(), num_envs=1)
    env.reset(seed=0)
    return env


def _observation() -> dict[str, np.ndarray]:
    return _env().reset(seed=0)


def _planner_state() -> Any:
    from mapopt.planning import planner_state

    env = _env()
    return planner_state(env, 0, env.reset(seed=0))


def _new_checkpoint(kind: str = "policy", **training: Any) -> dict[str, Any]:
    from learned.policy import make_checkpoint

    # made here rather than read from learned/checkpoints: the sweep is about this code
    return make_checkpoint(
        kind=kind,
        model=_model(),
        algo="da-ppo",
        scenario_config=_small_config(),
        train_config={},
        seed=0,
        updates_done=1,
        runs_done=1,
        agent_steps=1,
        training_wall_s=1.0,
        final_metrics={},
        commit=None,
        **training,
    )


def _checkpoint() -> dict[str, Any]:
    from learned.policy import load_checkpoint

    return load_checkpoint(_checkpoint_path())


def _hover() -> Any:
    from baselines import HoverPlanner

    return HoverPlanner()


def _settings() -> Any:
    from evaluation.study import study_settings

    return study_settings("reproduce", quick=True)


def _sweep_dir() -> str:
    return str(_Stored.sweep())


def _shape_config() -> Any:
    return _small_config()


class _Stored:
    """A tiny stored sweep (hover and random, one run of two slots), written once per worker."""

    _dir: Path | None = None

    @classmethod
    def sweep(cls) -> Path:
        if cls._dir is None:
            from evaluation.harness import run_sweep

            out = Path(_temporary("sweep-")) / "runs"
            run_sweep(
                _small_config(), ["hover", "random"], 2, 2, 0, out, progress=False, plots=False
            )
            cls._dir = out
        return cls._dir


def _record() -> Any:
    from evaluation.store import load_run

    return load_run(_sweep_dir(), "hover", 0)


def _metrics_csv() -> str:
    return str(ROOT / "learned" / "checkpoints" / "da-ppo-metrics.csv")


def _ue_file() -> str:
    path = Path(_temporary("ues-")) / "ues.csv"
    path.write_text("x,y,demand_bps\n50,50,1e8\n60,55,1e8\n")
    return str(path)


def _checkpoint_path() -> str:
    from learned.policy import save_checkpoint

    path = Path(_out_dir()) / "policy.pt"
    save_checkpoint(_new_checkpoint(), path)
    return str(path)


_TEMPORARY: list[str] = []


@atexit.register
def _remove_temporary() -> None:
    for path in _TEMPORARY:
        shutil.rmtree(path, ignore_errors=True)


def _temporary(prefix: str) -> str:
    path = tempfile.mkdtemp(prefix=prefix)
    _TEMPORARY.append(path)
    return path


def _out_dir() -> str:
    return _temporary("out-")


def _tensor(*shape: int) -> Callable[[], Any]:
    def make() -> Any:
        import torch

        return torch.linspace(0.1, 1.0, int(np.prod(shape))).reshape(shape)

    return make


def _bool_tensor(*shape: int) -> Callable[[], Any]:
    def make() -> Any:
        import torch

        return torch.ones(shape, dtype=torch.bool)

    return make


def _ppo_config() -> Any:
    from learned.ppo import PPOConfig

    return PPOConfig()


def _rotary() -> Any:
    from mapopt.energy import RotaryWingConfig

    return RotaryWingConfig()


def _side_json() -> dict[str, Any]:
    from evaluation.store import config_to_json

    return config_to_json(_small_config())


def _sweep_estimate() -> Any:
    from evaluation.harness import estimate_sweep

    return estimate_sweep(_small_config(), ["hover"], runs=2, steps=5)


def _experiments() -> list[Any]:
    from evaluation.study import plan

    return plan(_settings())[:1]


def _const(value: Any) -> Callable[[], Any]:
    return lambda: value


def _array(values: Any, dtype: Any = float) -> Callable[[], np.ndarray]:
    return lambda: np.array(values, dtype=dtype)


#: Valid samples of the required parameters, by name (module-specific tables first).
SAMPLES: dict[str, Callable[[], Any]] = {
    "map_positions_m": _positions,
    "ue_positions_m": _ues,
    "demands_bps": lambda: np.full(6, 1e8),
    "config": _small_config,
    "cfg": _small_config,
    "rng": _rng,
    "seed": _const(0),
    "steps": _const(2),
    "runs": _const(1),
    "run": _const(0),
    "batch": _const(1),
    "num_envs": _const(1),
    "sinr": _array([0.1, 1.0, 100.0]),
    "n_maps": _const(2),
    "n_ues": _const(6),
    "n_clusters": _const(2),
    "positions_m": _positions,
    "targets_m": _positions,
    "carrier_hz": _const(28e9),
    "distance_m": _array([10.0, 100.0]),
    "elevation_deg": _array([10.0, 45.0, 90.0]),
    "elevation_deg_": _array([10.0, 45.0, 90.0]),
    "a": _const(9.61),
    "b": _const(0.16),
    "p_los": _array([0.2, 0.9]),
    "los_db": _array([100.0, 110.0]),
    "nlos_db": _array([120.0, 130.0]),
    "alpha": _const(2.0),
    "beta": _const(31.4),
    "gamma": _const(2.1),
    "horizontal_m": _array([10.0, 100.0]),
    "vertical_m": _array([30.0, 30.0]),
    "alpha_db": _const(10.37),
    "beta_per_deg": _const(0.05),
    "sigma_los_db": _array([2.0, 3.0]),
    "sigma_nlos_db": _array([6.0, 8.0]),
    "eta_los_db": _const(1.0),
    "eta_nlos_db": _const(20.0),
    "distance_2d_m": _array([10.0, 100.0]),
    "distance_3d_m": _array([40.0, 120.0]),
    "height_m": _array([30.0, 60.0]),
    "scenario": _const("uma_av"),
    "radius_m": _array([10.0, 25.0]),
    "aperture_deg": _const(90.0),
    "ue_height_m": _const(1.5),
    "height_above_ue_m": _array([20.0, 40.0]),
    "mainlobe_dbi": _const(3.0),
    "sidelobe_dbi": _const(-10.0),
    "environment": _const("urban"),
    "max_path_loss_db": _const(110.0),
    "slot_duration_s": _const(1.0),
    "speed_mps": _array([0.0, 5.0, 20.0]),
    "vertical_speed_mps": _array([-2.0, 0.0, 2.0]),
    "horizontal_speed2_m2_s2": _array([0.0, 25.0, 400.0]),
    "d0_m": _const(10.0),
    "drop": _const(0.9),
    "slope_per_m": _const(0.06),
    "actions": _array([0, 3], dtype=np.int64),
    "step_m": _const(5.0),
    "displacements_m": lambda: np.array([[[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]]),
    "env": _env,
    "index": _const(0),
    "observation": _observation,
    "state": _planner_state,
    "planner": _hover,
    "shape": _const((1, 6)),
    "points": lambda: _ues(batch=(1,)),
    "mask": lambda: np.ones((1, 6), bool),
    "centroids": lambda: _ues(batch=(1,))[:, [0, 3]],
    "labels": _array([[0, 0, 0, 1, 1, 1]], dtype=np.int64),
    "centroids_xy": lambda: _ues(batch=(1,))[:, [0, 3]],
    "ue_xy": lambda: _ues(batch=(1,)),
    "n_points": _const(6),
    "previous_targets_m": lambda: _positions(batch=(1,)),
    "value_db": _array([-10.0, 0.0, 30.0]),
    "value": _array([0.1, 1.0, 1000.0]),
    "power_dbm": _array([0.0, 30.0]),
    "power_w": _array([0.001, 1.0]),
    "bandwidth_hz": _const(5e8),
    "name": _const("x"),
    "lo": _const(0),
    "cls": _const(int),
    "inner": lambda: importlib.import_module("mapopt.validation").Real(0, 1),
    "options": _const(("a", "b")),
    "length": _const(3),
    "allowed": _const("a number"),
    "constraint": lambda: importlib.import_module("mapopt.validation").Real(0, 1),
    "obj": _rotary,
    "table": lambda: type(_rotary())._parameter_constraints,
    "ue_positions_m_batch": lambda: _ues(dims=3, batch=(1,)),
    "ues": _ues,
    "indices": _array([[0, 0, 0], [1, 1, 1]], dtype=np.int64),
    "start_index": _array([0, 0, 0], dtype=np.int64),
    "goal_index": _array([2, 1, 0], dtype=np.int64),
    "path_indices": _array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], dtype=np.int64),
    "points_m": _positions,
    "horizon": _const(2),
    "ipopt_options": lambda: {"max_iter": 20},
    "move_weight": _const(0.0),
    "p0": _positions,
    "d": lambda: np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "model": _model,
    "algo": _const("da-ppo"),
    "path": _checkpoint_path,
    "checkpoint": _checkpoint_path,
    "ckpt": _checkpoint,
    "query": _tensor(1, 1, 8),
    "keys": _tensor(1, 3, 8),
    "values": _tensor(1, 3, 8),
    "obs": _observation,
    "logits": _tensor(2, 7),
    "feasible": _bool_tensor(2, 7),
    "rewards": _tensor(4, 2),
    "next_values": _tensor(4, 2),
    "episode_end": lambda: importlib.import_module("torch").zeros((4, 2), dtype=bool),
    "lam": _const(0.95),
    "new_logp": _tensor(8),
    "old_logp": _tensor(8),
    "advantages": _tensor(8),
    "new_values": _tensor(8),
    "old_values": _tensor(8),
    "returns": _tensor(8),
    "entropy": _tensor(8),
    "n_agents": _const(2),
    "rollout_block": _const(1),
    "policies": _const(["hover"]),
    "seconds": _const(75.0),
    "scenario_name": _const("static"),
    "x": lambda: np.linspace(0.0, 1.0, 12),
    "window": _const(3),
    "area_m": _const(200.0),
    "out_dir": _sweep_dir,
    "policy": _const("hover"),
    "reference": _const("random"),
    "identity": _const(None),
    "arrays": lambda: dict(_record()[1]) if isinstance(_record(), tuple) else {},
    "samples": _array([1.0, 2.0, 4.0]),
    "data": _side_json,
    "energy": _rotary,
    "mean": _const(1.0),
    "ci95": _const(0.1),
    "n": _const(3),
    "s": _settings,
    "experiments": _experiments,
    "jobs": _const(1),
    "figures": _const("3"),
    "text": _const("hover"),
    "verdicts": _const(["holds", "holds"]),
    "retrained": _const(False),
    "preset": _const("paper"),
    "rows": _const([]),
    "width_in": _const(4.0),
    "height_in": _const(3.0),
}


#: Module-specific samples where a name means something else there.
def _city() -> Any:
    from mapopt.city import generate_city

    return generate_city("urban", 200.0, 0)


def _footprints() -> dict[str, Any]:
    square = [[[20.0, 20.0], [40.0, 20.0], [40.0, 40.0], [20.0, 40.0], [20.0, 20.0]]]
    feature = {"type": "Feature", "properties": {"height_m": 12.0},
               "geometry": {"type": "Polygon", "coordinates": square}}  # fmt: skip
    return {"type": "FeatureCollection", "features": [feature]}


MODULE_SAMPLES: dict[str, dict[str, Callable[[], Any]]] = {
    "mapopt.city": {
        "city": _city,
        "environment": _const("urban"),
        "area_size_m": _const(200.0),
        "source": _footprints,
        "tx_m": _positions,
        "rx_m": lambda: _ues(dims=3)[:2],
        "points_m": lambda: _ues(dims=3),
        "values": _array([[10.0, 10.0], [30.0, 30.0]]),
        "anchors": _const(0.0),
        "draw": _const(lambda n: np.full((n, 2), 5.0)),
    },
    "mapopt.energy": {"positions_m": _trajectory, "config": _rotary},
    "mapopt.units": {"value": _array([0.1, 1.0, 1000.0])},
    "mapopt.targets": {
        "ue_positions_m": lambda: _ues(dims=3, batch=(1,)),
        "map_positions_m": lambda: _positions(batch=(1,)),
        "targets_m": lambda: _positions(batch=(1,)),
    },
    "mapopt.kinematics": {"positions_m": lambda: _positions(batch=(1,))},
    "mapopt.validation": {"value": _positions, "name": _const("sample_name")},
    "learned.model": {"cfg": _model_config, "mask": _bool_tensor(1, 3)},
    "baselines.centralized": {"shape": _const((3, 3, 2))},
    "mapopt.channel": {"elevation_deg_": _array([10.0, 45.0])},
    "mapopt.storage": {"path": lambda: str(Path(_out_dir()) / "new")},
    "learned.ppo": {"cfg": _ppo_config, "values": _tensor(4, 2)},
    "evaluation.study": {"scenario": _const("static"), "study": _const("reproduce")},
    "evaluation.stats": {"x": _array([1.0, 2.0, 4.0])},
    "evaluation.policies": {"name": _const("hover")},
    "evaluation.cli": {"path": _ue_file, "cfg": _small_config},
    "evaluation.plots": {"path": _metrics_csv},
    "learned.train": {"checkpoint": _checkpoint_path, "batch": _const(4)},
}

#: Whole calls where the per-name samples do not fit (qualified name -> {param: factory}).
CALL_SAMPLES: dict[str, dict[str, Callable[[], Any]]] = {
    "mapopt.validation.as_demands": {"value": lambda: np.full(6, 1e8)},
    "learned.train.derived_seed": {"stream": _const(1)},
    # gae's gamma is a discount in [0, 1], not the ABG model's exponent of SAMPLES
    "learned.ppo.gae": {"gamma": _const(0.6), "lam": _const(0.95)},
    "evaluation.stats.at_least": {"low": _const(1.02), "high": _const(1.04), "target": _const(1.0)},
    "mapopt.storage.as_path": {"name": _const("out_dir"), "value": _const("runs")},
    "baselines.checks.Episode": {"n_ue_slots": _const(6)},
    "baselines.bound.reachable_region": {"start_m": _positions, "slot": _const(0)},
    # every slot that is not proven runs to the budget: a short one keeps valid calls short
    "baselines.bound.bound_episode": {"time_budget_s": _const(0.2)},
    # run 0 of the tiny stored sweep, replayed on its own scenario seed
    "evaluation.view.replay_serving": {
        "arrays": lambda: _record_arrays(),
        "seed": lambda: _run0_seed(),
    },
    "baselines.checks.check_reset": {"initial_state": _planner_state},
    "mapopt.validation.as_generator": {"rng": _rng},
    "mapopt.validation.check_int": {"value": _const(3)},
    "mapopt.validation.invalid": {"value": _const(3)},
    "mapopt.validation.validate": {"value": _const(0.5)},
    "mapopt.validation.as_float_array": {"value": _array([1.0, 2.0])},
    "mapopt.validation.Vector": {"length": _const(3)},
    "mapopt.targets.kmeans_sklearn": {"points": _ues},
    "mapopt.targets.assign_targets": {},
    "mapopt.targets.lloyd": {},
    "mapopt.targets.cluster_counts": {},
    "evaluation.harness.run_energy_j": {"arrays": lambda: _record_arrays()},
    "evaluation.store.arrays_digest": {"arrays": lambda: _record_arrays()},
    "evaluation.store.config_from_json": {"data": _side_json},
    "evaluation.harness.write_outputs": {"summary": lambda: _summary()},
    "evaluation.harness.planner_seed": {},
    "evaluation.harness.run_episode": {"scenario_seed": _const(0), "planner_seed": _const(1)},
    "evaluation.stats.paired": {"a": _array([1.0, 2.0, 3.0]), "b": _array([1.5, 2.5, 2.0])},
    "evaluation.stats.paired_ratio": {
        "a": _array([1.0, 2.0, 3.0]),
        "b": _array([1.5, 2.5, 2.0]),
    },
    "mapopt.channel.evaluate_law": {
        "name": _const("free_space_path_loss_db"),
        "args": _const((100.0, 28e9)),
    },
    "evaluation.harness.summarise": {"policies": _const(["hover"])},
    "evaluation.cli.simulate": {},
    "evaluation.study.label": {"policy": _const("da-ppo")},
    "evaluation.plots.label_spots": {"xs": _array([1.0, 2.0, 2.05]), "ys": _array([1.0, 2.0, 2.0])},
    "evaluation.harness.check_fits": {"estimate": lambda: _sweep_estimate()},
    "evaluation.study.estimate": {"out_dir": _out_dir},
    "learned.LearnedPlanner": {},
    "learned.policy.make_checkpoint": {
        "kind": _const("policy"),
        "scenario_config": _small_config,
        "train_config": _const({}),
        "updates_done": _const(1),
        "runs_done": _const(1),
        "agent_steps": _const(1),
        "training_wall_s": _const(1.0),
        "final_metrics": _const({}),
        "commit": _const(None),
    },
    "learned.policy.save_checkpoint": {"path": lambda: str(Path(_out_dir()) / "p.pt")},
    "learned.policy.shipped_path": {"name": _const("da-ppo")},
    "learned.policy.load_checkpoint": {"path": _checkpoint_path},
    "learned.train.resume_config": {"checkpoint": lambda: _training_checkpoint_path()},
    "evaluation.study.combine": {},
    "mapopt.scenario.step_ues": {"pop": lambda: _population()},
    "evaluation.store.record_digest": {"record": lambda: _raw_record()},
    "mapopt.storage.atomic_write": {
        "path": lambda: str(Path(_out_dir()) / "f.bin"),
        "write": _const(lambda f: f.write(b"x")),
    },
    "mapopt.validation.check_memory": {
        "what": _const("f(n=3)"),
        "needed_bytes": _const(1e3),
        "hint": _const("use a smaller n"),
    },
    # one snapshot (K, 3), not the batched kernels' (B, K, 3): two clusters, their anchors
    "mapopt.targets.map_aware_targets": {
        "city": _city,
        "ue_positions_m": lambda: _ues(dims=3),
        "labels": _array([0, 0, 0, 1, 1, 1], dtype=np.int64),
        "anchors_m": _positions,
    },
}


def _training_checkpoint_path() -> str:
    import torch

    from learned.policy import save_checkpoint

    model = _model()
    ckpt = _new_checkpoint(
        "training",
        optimizer_state=torch.optim.Adam(model.parameters()).state_dict(),
        torch_rng_state=torch.Generator().manual_seed(0).get_state(),
    )
    path = Path(_out_dir()) / "training.pt"
    save_checkpoint(ckpt, path)
    return str(path)


def _population() -> Any:
    from mapopt.scenario import deploy_ues

    return deploy_ues(_rng(), 1, _small_config())


def _raw_record() -> dict[str, Any]:
    from evaluation.store import load_record

    return dict(load_record(_sweep_dir(), "hover", 0))


def _record_arrays() -> dict[str, np.ndarray]:
    record = _record()
    arrays = record[0] if isinstance(record, tuple) else record
    return {k: np.array(v) for k, v in dict(arrays).items()}


def _run0_seed() -> int:
    from evaluation.harness import scenario_seed

    return scenario_seed(0, 0)


def _summary() -> Any:
    from evaluation.harness import summarise

    return summarise(_sweep_dir(), _small_config(), ["hover"], 1, 2, 0)


def sample_for(target: str, obj: Any, param: inspect.Parameter) -> Callable[[], Any] | None:
    """The factory of a valid value of ``param``; None where none is known."""
    call = CALL_SAMPLES.get(target, {})
    if param.name in call:
        return call[param.name]
    module = obj.__module__
    if param.name in MODULE_SAMPLES.get(module, {}):
        return MODULE_SAMPLES[module][param.name]
    if param.default is not inspect.Parameter.empty:
        default = param.default
        return lambda: _copy(default)
    annotation = str(param.annotation)
    if param.name in ("config", "cfg") and "RotaryWing" in annotation:
        return _rotary
    if param.name in ("config", "cfg") and "TrainConfig" in annotation:
        return lambda: importlib.import_module("learned.train").TrainConfig()
    if param.name == "cfg" and "ModelConfig" in annotation:
        return _model_config
    if param.name == "cfg" and "PPOConfig" in annotation:
        return _ppo_config
    return SAMPLES.get(param.name)


def _copy(value: Any) -> Any:
    return value.copy() if isinstance(value, np.ndarray) else value


# -- hostile values -------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Case:
    """One call: ``target`` with ``param`` replaced by the hostile value ``label``."""

    target: str
    param: str
    label: str
    #: the names a clear message may carry (the argument, or a config field)
    names: tuple[str, ...]

    @property
    def id(self) -> str:
        return f"{self.target}|{self.param}|{self.label}"


_NAN, _INF = float("nan"), float("inf")

#: Sizes that would need absurd memory or time: a config must refuse them or the callee must.
CONFIG_SIZES: dict[str, Any] = {
    "n_maps": 10**30,
    "n_ues": 10**9,
    "episode_length_slots": 10**13,
    "step_m": 1e-300,
    "area_size_m": 1e308,
    "max_altitude_m": 1e308,
    "cluster_radius_m": 1e-300,
}


def hostile_values(sample: Any) -> dict[str, Callable[[], Any]]:
    """Label -> factory of each hostile value for a parameter whose valid value is ``sample``."""
    out: dict[str, Callable[[], Any]] = {
        "None": _const(None),
        "str": _const("abc"),
        "object": lambda: object(),
    }
    if isinstance(sample, bool | np.bool_):
        out.update({"nan": _const(_NAN), "int2": _const(2), "str-true": _const("yes")})
    elif isinstance(sample, int | np.integer):
        out.update(
            {
                "huge-int": _const(10**30),
                "big-int": _const(10**12),
                "minus-one": _const(-1),
                "zero": _const(0),
                "fraction": _const(2.5),
                "nan": _const(_NAN),
                "inf": _const(_INF),
                "bool": _const(True),
            }
        )
    elif isinstance(sample, float | np.floating):
        out.update(
            {
                "huge": _const(1e308),
                "tiny": _const(1e-300),
                "minus-huge": _const(-1e308),
                "zero": _const(0.0),
                "minus-one": _const(-1.0),
                "nan": _const(_NAN),
                "inf": _const(_INF),
                "minus-inf": _const(-_INF),
                "complex": _const(1 + 1j),
            }
        )
    elif isinstance(sample, str):
        out.update({"empty": _const(""), "unknown": _const("no-such-name"), "float": _const(1.5)})
    elif isinstance(sample, np.ndarray) and sample.dtype.kind == "f" and sample.size:
        out.update(_array_variants(sample))
    elif isinstance(sample, np.ndarray) and sample.dtype.kind in "iub" and sample.size:
        arr = sample
        out.update(
            {
                "nan": _const(np.full(arr.shape, _NAN)),
                "huge-int": _const(np.full(arr.shape, 2**62, dtype=np.int64)),
                "minus": _const(np.full(arr.shape, -7, dtype=np.int64)),
                "float-dtype": _const(arr.astype(float) + 0.5),
                "wrong-shape": _const(arr.reshape(-1)[:-1] if arr.size > 1 else arr[:0]),
                "extra-dim": _const(arr[None, None]),
                "empty": _const(arr[:0]),
                "ragged": _const([[1, 2], [3]]),
            }
        )
    elif (
        isinstance(sample, tuple | list)
        and sample
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in sample)
    ):
        out.update(
            {
                "nan-item": _const(type(sample)([_NAN, *sample[1:]])),
                "huge-item": _const(type(sample)([10**30, *sample[1:]])),
                "empty": _const(type(sample)()),
                "ragged": _const([[1, 2], [3]]),
            }
        )
    elif _is_torch_tensor(sample):
        out.update(_tensor_variants(sample))
    return out


def _array_variants(arr: np.ndarray) -> dict[str, Callable[[], Any]]:
    def with_value(v: float) -> Callable[[], np.ndarray]:
        def make() -> np.ndarray:
            out = arr.copy()
            out.reshape(-1)[-1] = v
            return out

        return make

    return {
        "nan-item": with_value(_NAN),
        "inf-item": with_value(_INF),
        "huge-item": with_value(1e300),
        "tiny-scale": lambda: arr * 1e-300,
        "wrong-shape": lambda: arr[..., :-1] if arr.shape[-1] > 1 else arr[..., None, None],
        "extra-dim": lambda: arr[None, None].copy(),
        "flat": lambda: arr.reshape(-1).copy(),
        "empty": lambda: arr[:0].copy(),
        "ragged": _const([[1.0, 2.0], [3.0]]),
        "complex": lambda: arr.astype(complex) + 1j,
        "strings": lambda: arr.astype(str),
    }


def _is_torch_tensor(value: Any) -> bool:
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(value, torch.Tensor)


def _tensor_variants(t: Any) -> dict[str, Callable[[], Any]]:
    import torch

    def with_value(v: float) -> Callable[[], Any]:
        def make() -> Any:
            out = t.clone().to(torch.float32)
            out.view(-1)[-1] = v
            return out

        return make

    return {
        "nan-item": with_value(_NAN),
        "inf-item": with_value(_INF),
        "wrong-shape": lambda: t.reshape(-1)[:-1].clone(),
        "empty": lambda: t[:0].clone(),
        "numpy": lambda: t.numpy().copy(),
    }


def _config_variants(sample: Any) -> dict[str, tuple[Callable[[], Any], str]]:
    """A ScenarioConfig with one size field made absurd: label -> (factory, field)."""
    from mapopt import ScenarioConfig

    if not isinstance(sample, ScenarioConfig):
        return {}
    out = {}
    for field, value in CONFIG_SIZES.items():

        def make(field: str = field, value: Any = value) -> Any:
            return dataclasses.replace(sample, **{field: value})

        out[f"config.{field}={value:g}"] = (make, field)
    return out


def _parameters(obj: Any) -> list[inspect.Parameter]:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return []
    return [
        p
        for p in sig.parameters.values()
        if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and p.name != "self"
    ]


def missing_samples(callables: Mapping[str, Any]) -> dict[str, list[str]]:
    """Swept callables with a required parameter that has no sample."""
    out = {}
    for target, obj in callables.items():
        if target in NOT_SWEPT:
            continue
        lacking = [p.name for p in _parameters(obj) if sample_for(target, obj, p) is None]
        if lacking:
            out[target] = lacking
    return out


def _sample_value(factory: Callable[[], Any]) -> Any:
    with contextlib.suppress(Exception):
        return factory()
    return None


def sweep_cases(callables: Mapping[str, Any] | None = None) -> dict[str, list[Case]]:
    """Target -> its cases, the first being the valid call (label ``valid``)."""
    callables = public_callables() if callables is None else callables
    table: dict[str, list[Case]] = {}
    for target, obj in callables.items():
        if target in NOT_SWEPT or target in missing_samples({target: obj}):
            continue
        cases = [Case(target, "", "valid", ())]
        # the validation helpers name a value by the ``name`` they are given, not "value"
        own_name = NAMED_BY_ARGUMENT.get(target, NAMED_BY_ARGUMENT.get(target.rsplit(".", 1)[0]))
        for param in _parameters(obj):
            if param.name in FIXED_PARAMETERS:
                continue
            names = (param.name, param.name.rstrip("_"))
            if own_name is not None and param.name not in ("name", "what"):
                names = (*names, own_name)
            sample = _sample_value(sample_for(target, obj, param))
            for label in hostile_values(sample):
                cases.append(Case(target, param.name, label, names))
            for label, (_, field) in _config_variants(sample).items():
                cases.append(Case(target, param.name, label, (*names, field)))
        table[target] = cases
    return table


# -- running one case (in the worker) -------------------------------------------------------
class _Timeout(BaseException):
    """Raised by the call timer; a BaseException so that ``except Exception`` lets it by."""


def _on_alarm(signum: int, frame: Any) -> None:
    raise _Timeout


def _case_kwargs(case: Case, obj: Any) -> dict[str, Any]:
    kwargs = {}
    for param in _parameters(obj):
        factory = sample_for(case.target, obj, param)
        if param.name == case.param:
            variants = _config_variants(_sample_value(factory))
            if case.label in variants:
                kwargs[param.name] = variants[case.label][0]()
            else:
                kwargs[param.name] = hostile_values(_sample_value(factory))[case.label]()
        elif param.default is inspect.Parameter.empty or param.name in CALL_SAMPLES.get(
            case.target, {}
        ):
            kwargs[param.name] = factory()
    return kwargs


def _nonfinite(value: Any, path: str, out: dict[str, int], seen: set[int], depth: int) -> None:
    """Count the NaN and inf floats of ``value`` per place (``path``) into ``out``."""
    if depth > 6 or id(value) in seen:
        return
    if isinstance(value, bool | int | str | bytes | type(None) | Path):
        return
    if isinstance(value, float | complex | np.floating | np.complexfloating):
        if not np.isfinite(value):
            out[path] = out.get(path, 0) + 1
        return
    seen.add(id(value))
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "fc":
            bad = int(value.size - np.count_nonzero(np.isfinite(value)))
            if bad:
                out[path] = out.get(path, 0) + bad
        elif value.dtype.kind == "O":
            for i, item in enumerate(value.reshape(-1)[:1000]):
                _nonfinite(item, f"{path}[{i}]", out, seen, depth + 1)
        return
    torch = sys.modules.get("torch")
    if torch is not None and isinstance(value, torch.Tensor):
        if value.is_floating_point():
            bad = int(value.numel() - torch.isfinite(value).sum())
            if bad:
                out[path] = out.get(path, 0) + bad
        return
    if torch is not None and isinstance(value, torch.nn.Module):
        for name, tensor in value.state_dict().items():
            _nonfinite(tensor, f"{path}.{name}", out, seen, depth + 1)
        return
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for field in dataclasses.fields(value):
            _nonfinite(
                getattr(value, field.name, None), f"{path}.{field.name}", out, seen, depth + 1
            )
        return
    if isinstance(value, Mapping):
        for key, item in list(value.items())[:10000]:
            _nonfinite(item, f"{path}[{key!r}]", out, seen, depth + 1)
        return
    if isinstance(value, list | tuple | set | frozenset):
        for i, item in enumerate(list(value)[:10000]):
            _nonfinite(item, f"{path}[{i}]", out, seen, depth + 1)
        return
    if _owned(type(value)) and hasattr(value, "__dict__"):
        for key, item in vars(value).items():
            if not (callable(item) or inspect.ismodule(item)):
                _nonfinite(item, f"{path}.{key}", out, seen, depth + 1)


def names_in(message: str, names: tuple[str, ...]) -> bool:
    """Whether ``message`` names one of ``names`` as a word (``name=``, ``'name'``, ...)."""
    for name in names:
        if not name:
            continue
        if len(name) < 3:
            # a one-letter name is a word of any sentence: it must read as a name
            word = re.escape(name)
            pattern = rf"(?<![\w.]){word}(?=[=\[']|\s+(?:is|must|contains)\b)|'{word}'"
        else:
            # ``n_ues`` names ``ues`` (reproduce.scenario_config's ``ues`` is the config's n_ues)
            pattern = rf"(?<![\w.])(?:[a-z]+_)?{re.escape(name)}(?!\w)"
        if re.search(pattern, message):
            return True
    return False


def _short(text: str, limit: int = 240) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def run_case(case: Case, callables: Mapping[str, Any], baseline: dict[str, int] | None) -> dict:
    """Call one case here and classify it; the caller guards memory and the process."""
    obj = callables[case.target]
    outcome, detail = "correct", ""
    counts: dict[str, int] = {}
    signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, CALL_TIMEOUT_S)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            for category in (DeprecationWarning, PendingDeprecationWarning):
                warnings.simplefilter("ignore", category)
            kwargs = _case_kwargs(case, obj)
            result = obj(**kwargs)
            _nonfinite(result, "result", counts, set(), 0)
        new = {k: n for k, n in counts.items() if n > (baseline or {}).get(k, 0)}
        if case.label != "valid" and new:
            outcome, detail = "silent", f"non-finite in {', '.join(sorted(new)[:4])}"
    except _Timeout:
        outcome, detail = "hang", f"no answer in {CALL_TIMEOUT_S:g} s"
    except MemoryError as exc:
        outcome, detail = "crash", _short(f"MemoryError: {exc}")
    except (ValueError, TypeError) as exc:
        message = str(exc)
        if case.label == "valid":
            outcome, detail = "crash", _short(f"valid call raised {type(exc).__name__}: {message}")
        elif names_in(message, case.names):
            outcome, detail = "clear", _short(f"{type(exc).__name__}: {message}")
        else:
            outcome = "crash"
            detail = _short(f"{type(exc).__name__} not naming {case.param}: {message}")
    except Warning as exc:
        outcome, detail = "silent", _short(f"{type(exc).__name__}: {exc}")
    except BaseException as exc:  # noqa: BLE001 - every other exception is the finding
        if isinstance(exc, KeyboardInterrupt):
            raise
        outcome, detail = "crash", _short(f"{type(exc).__name__}: {exc}")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    return {"id": case.id, "outcome": outcome, "detail": detail, "counts": counts}


def _limit_memory() -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))


def worker_main() -> None:
    """Read case ids on stdin, answer one JSON line each on the original stdout."""
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # what the callables print must not corrupt the answers
    _limit_memory()
    os.chdir(_temporary("api-sweep-"))
    import matplotlib

    matplotlib.use("Agg")
    cases = {c.id: c for cs in _CASES.values() for c in cs}
    cases.update({c.id: c for c in SELF_TEST_CASES})
    callables = {**_CALLABLES, **SELF_TEST_CALLABLES}
    baselines: dict[str, dict[str, int]] = {}
    proto.write(json.dumps({"ready": len(cases)}) + "\n")
    for line in sys.stdin:
        case = cases.get(line.strip())
        if case is None:
            proto.write(json.dumps({"id": line.strip(), "outcome": "crash", "detail": "unknown"}))
            proto.write("\n")
            continue
        if case.label != "valid" and case.target not in baselines:
            valid = run_case(Case(case.target, "", "valid", ()), callables, None)
            baselines[case.target] = valid["counts"]
        result = run_case(case, callables, baselines.get(case.target))
        if case.label == "valid":
            baselines[case.target] = result["counts"]
        proto.write(json.dumps(result) + "\n")


# -- the parent side ------------------------------------------------------------------------
class Runner:
    """A worker process that runs cases; restarted after a hang it could not interrupt."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        self.env = dict(os.environ if env is None else env)
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            self.env.setdefault(var, "1")
        self.env.setdefault("MPLBACKEND", "Agg")
        self.proc: subprocess.Popen | None = None
        self.restarts = 0

    def _start(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=self.env,
            cwd=_temporary("api-sweep-cwd-"),  # a relative path a case writes lands there
            text=True,
            bufsize=1,
            start_new_session=True,
        )
        ready = self._read(STARTUP_TIMEOUT_S)
        if ready is None or "ready" not in ready:
            self.close()
            raise RuntimeError(f"the sweep worker did not start: {ready}")

    def _read(self, timeout_s: float) -> dict | None:
        assert self.proc is not None and self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        if not ready:
            return None
        line = self.proc.stdout.readline()
        return json.loads(line) if line else None

    def run(self, case: Case) -> dict:
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        assert self.proc is not None and self.proc.stdin is not None
        try:
            self.proc.stdin.write(case.id + "\n")
            self.proc.stdin.flush()
        except BrokenPipeError:
            pass
        # the valid call may run first in the worker: twice the timer, and the grace
        answer = self._read(2 * CALL_TIMEOUT_S + KILL_GRACE_S)
        if answer is not None:
            return answer
        died = self.proc.poll()
        self.close()
        self.restarts += 1
        if died is None:
            return {"id": case.id, "outcome": "hang", "detail": "killed: ignored the timer"}
        why = f"worker died (exit {died}; {-died if died < 0 else 0} is the signal)"
        return {"id": case.id, "outcome": "crash", "detail": why}

    def close(self) -> None:
        if self.proc is None:
            return
        with contextlib.suppress(OSError, subprocess.TimeoutExpired):
            # end of input: a worker that answers exits and removes its temporary files
            self.proc.stdin.close()
            self.proc.wait(timeout=5)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        self.proc = None


def describe(case: Case, answer: dict) -> str:
    what = "valid call" if case.label == "valid" else f"{case.param}={case.label}"
    return f"{case.target}({what}): {answer['outcome']}: {answer['detail']}"


# -- self-test: the checker itself must be able to fail --------------------------------------
def _st_clear(n: int = 1) -> int:
    if n != 1:
        raise ValueError(f"n={n!r} is invalid: must be 1")
    return n


def _st_poor(n: int = 1) -> int:
    if n != 1:
        raise ValueError("something went wrong")
    return n


def _st_nan(n: float = 1.0) -> float:
    return float(n) * 0.0 if math.isfinite(n) else float("nan")


def _st_hang(n: int = 1) -> int:
    while n != 1:
        pass
    return n


def _st_memory(n: int = 1) -> int:
    # 6 GiB of address space, never touched: only the worker's limit refuses it
    return int(np.empty(6 * 2**30, dtype=np.uint8).size) if n != 1 else n


def _st_warn(n: float = 1.0) -> float:
    return float(np.float64(n) * np.float64(1e308)) if n != 1 else n


SELF_TEST_CALLABLES: dict[str, Any] = {
    "selftest.clear": _st_clear,
    "selftest.poor": _st_poor,
    "selftest.nan": _st_nan,
    "selftest.hang": _st_hang,
    "selftest.memory": _st_memory,
    "selftest.warn": _st_warn,
}
SELF_TEST_EXPECTED = {
    ("selftest.clear", "zero"): "clear",
    ("selftest.poor", "zero"): "crash",
    ("selftest.nan", "inf"): "silent",
    ("selftest.hang", "zero"): "hang",
    ("selftest.memory", "zero"): "crash",
    ("selftest.warn", "huge"): "silent",
}
SELF_TEST_CASES = [Case(target, "n", label, ("n",)) for (target, label) in SELF_TEST_EXPECTED]


# -- the tests ------------------------------------------------------------------------------
_CALLABLES = public_callables()
_CASES = sweep_cases(_CALLABLES)


@pytest.fixture(scope="module")
def runner() -> Iterator[Runner]:
    r = Runner()
    yield r
    r.close()


def test_every_public_callable_is_swept_or_listed_with_a_reason():
    lacking = missing_samples(_CALLABLES)
    assert not lacking, f"public callables without a sample (add one or list it): {lacking}"
    assert set(_CASES) | (set(NOT_SWEPT) & set(_CALLABLES)) == set(_CALLABLES)
    assert len(_CASES) > 100  # the discovery found the API, not a handful


def test_not_swept_names_only_existing_callables():
    gone = sorted(set(NOT_SWEPT) - set(_CALLABLES))
    assert not gone, f"NOT_SWEPT names callables that are no longer public: {gone}"


def test_the_sweep_classifies_a_clear_error_a_poor_one_a_nan_a_hang_and_memory(runner):
    for case in SELF_TEST_CASES:
        expected = SELF_TEST_EXPECTED[(case.target, case.label)]
        answer = runner.run(case)
        assert answer["outcome"] == expected, describe(case, answer)


def test_names_in_reads_a_name_as_a_word():
    assert names_in("n_maps=10 is invalid: must be", ("n_maps",))
    assert not names_in("n_maps_total=10 is invalid", ("n_maps",))
    assert not names_in("must be a number", ("a",))
    assert names_in("n_ues='abc' is invalid: must be an integer", ("ues",))
    assert not names_in("gamma=2.1 is invalid: must be a finite number in [0, 1]", ("lam",))
    assert names_in("a=nan is invalid: must be a finite number", ("a",))
    assert names_in("p0 must be a numeric array (integers or reals)", ("p0",))


@pytest.mark.parametrize("target", sorted(_CASES))
def test_hostile_values_are_refused_by_name_or_give_finite_results(runner, target):
    bad = []
    for case in _CASES[target]:
        answer = runner.run(case)
        if answer["outcome"] not in ACCEPTED:
            bad.append(describe(case, answer))
    assert not bad, f"{len(bad)} of {len(_CASES[target])} cases:\n" + "\n".join(bad)


def _list() -> None:
    for cases in _CASES.values():
        for case in cases:
            print(case.id)
    lacking = missing_samples(_CALLABLES)
    print(f"# {sum(map(len, _CASES.values()))} cases, {len(_CASES)} callables; lacking {lacking}")


if __name__ == "__main__":
    if sys.argv[1:] == ["--worker"]:
        worker_main()
    elif sys.argv[1:] == ["--list"]:
        _list()
    else:
        sys.exit("usage: python3 tests/test_api_sweep.py --worker | --list")
