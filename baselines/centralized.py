"""The paper's centralized benchmark: KMeans targets, Hungarian assignment, Dijkstra paths.

Section IV ("Centralized Ben."): a central coordinator clusters the UEs with
KMeans, assigns each centroid to a MAP and plans the MAP's trajectory with
Dijkstra's algorithm. The clustering is refreshed every ``tau_c`` slots; in
between the MAPs fly their planned paths, one lattice edge per slot, then
hover, so the information they act on ages with ``tau_c`` (Figs. 4-5 of the
paper: tau_c = 1 tracks moving UEs, tau_c = 200 falls behind).

The path graph is the 3D lattice of the operating zone (``step_m`` spacing,
:func:`mapopt.kinematics.lattice_axes`) with the six axis moves as edges, so a
path is a sequence of the paper's discrete actions and every move meets C4
and C5 by construction.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal

import networkx as nx
import numpy as np

from mapopt.config import ScenarioConfig
from mapopt.kinematics import HOVER, lattice_axes, unit_moves
from mapopt.planning import PlannerState
from mapopt.targets import assign_targets, centroid_targets, kmeans_batched, kmeans_sklearn
from mapopt.validation import Integer, Options, Validated, as_positions, invalid

KMEANS_BACKENDS = ("sklearn", "batched")
SEARCHES = ("dijkstra", "astar")

# lattice step (dx, dy, dz) in {-1, 0, 1}^3, coded 9 (dx+1) + 3 (dy+1) + (dz+1) -> action
# index in ACTION_NAMES order; -1 for steps that are not one axis move (hover excluded)
_STEP_WEIGHTS = np.array([9, 3, 1])


def _step_code_table() -> np.ndarray:
    table = np.full(27, -1, dtype=np.int64)
    for action, unit in enumerate(unit_moves().astype(np.int64)):
        if action != HOVER:
            table[int((unit + 1) @ _STEP_WEIGHTS)] = action
    return table


_STEP_CODE_TO_ACTION = _step_code_table()
# |position - node| below this fraction of step_m counts as "on the node"
_ON_NODE_TOLERANCE = 1e-6


def lattice_shape(config: ScenarioConfig) -> tuple[int, int, int]:
    """Number of lattice nodes along x, y and z of the zone (41 x 41 x 23 by default)."""
    xs, ys, zs = lattice_axes(config)
    return xs.size, ys.size, zs.size


@lru_cache(maxsize=8)
def lattice_graph(shape: tuple[int, int, int]) -> nx.Graph:
    """The zone's lattice as an undirected graph, cached per lattice shape.

    Nodes are flat indices ``np.ravel_multi_index((i, j, k), shape)``; edges
    join nodes one step apart along one axis, with ``weight`` 1 (one slot).
    All edges weigh the same, so the graph depends on the shape alone and one
    cached copy serves every zone of that shape. Do not mutate the result.
    """
    idx = np.arange(int(np.prod(shape))).reshape(shape)
    graph = nx.Graph()
    graph.add_nodes_from(range(idx.size))
    for axis in range(3):
        along = np.moveaxis(idx, axis, 0)
        u, v = along[:-1].ravel().tolist(), along[1:].ravel().tolist()
        graph.add_edges_from(zip(u, v, strict=True), weight=1.0)
    return graph


def snap_to_lattice(points_m: np.ndarray, config: ScenarioConfig) -> np.ndarray:
    """(..., 3) int indices of the lattice node nearest to each point (clipped to the zone)."""
    lo = np.asarray(config.zone_low_m)
    shape = np.asarray(lattice_shape(config))
    idx = np.rint((np.asarray(points_m, dtype=float) - lo) / config.step_m).astype(np.int64)
    return np.clip(idx, 0, shape - 1)


def lattice_positions(indices: np.ndarray, config: ScenarioConfig) -> np.ndarray:
    """(..., 3) positions in metres of lattice nodes given by int indices (..., 3)."""
    axes = lattice_axes(config)
    indices = np.asarray(indices, dtype=np.int64)
    return np.stack([axes[a][indices[..., a]] for a in range(3)], axis=-1)


@lru_cache(maxsize=8)
def _l1_heuristic(shape: tuple[int, int, int]):
    """A* heuristic on :func:`lattice_graph`: L1 distance in steps (admissible, consistent)."""
    coords = np.stack(np.unravel_index(np.arange(int(np.prod(shape))), shape), axis=1).tolist()

    def h(a: int, b: int) -> int:
        u, v = coords[a], coords[b]
        return abs(u[0] - v[0]) + abs(u[1] - v[1]) + abs(u[2] - v[2])

    return h


def lattice_path(
    start_index: np.ndarray,
    goal_index: np.ndarray,
    shape: tuple[int, int, int],
    search: Literal["dijkstra", "astar"] = "dijkstra",
) -> np.ndarray:
    """(P + 1, 3) int node indices of a shortest lattice path, both ends included.

    ``search="dijkstra"`` (the paper's) runs :func:`networkx.dijkstra_path` on
    :func:`lattice_graph`; ``"astar"`` runs :func:`networkx.astar_path` with the
    L1 heuristic, which is exact on this graph (admissible) and faster on
    long paths (docs/performance.md). Either way the length P is the L1
    distance in steps; among the many shortest paths each picks one,
    deterministically (they may pick different ones).

    >>> lattice_path(np.array([0, 0, 0]), np.array([1, 0, 2]), (3, 3, 3)).tolist()
    [[0, 0, 0], [1, 0, 0], [1, 0, 1], [1, 0, 2]]
    """
    s = int(np.ravel_multi_index(tuple(int(c) for c in start_index), shape))
    g = int(np.ravel_multi_index(tuple(int(c) for c in goal_index), shape))
    graph = lattice_graph(shape)
    if search == "dijkstra":
        nodes = nx.dijkstra_path(graph, s, g, weight="weight")
    elif search == "astar":
        nodes = nx.astar_path(graph, s, g, heuristic=_l1_heuristic(shape), weight="weight")
    else:
        raise invalid("search", search, Options(SEARCHES).describe())
    return np.stack(np.unravel_index(np.asarray(nodes, dtype=np.int64), shape), axis=-1)


def path_actions(path_indices: np.ndarray) -> np.ndarray:
    """(..., P) action indices (:data:`mapopt.kinematics.ACTION_NAMES`) that fly lattice paths.

    ``path_indices`` (..., P + 1, 3) int node indices; every consecutive pair
    must differ by one step along one axis.

    >>> path_actions(np.array([[0, 0, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1]])).tolist()
    [2, 0, 4]
    """
    steps = np.diff(np.asarray(path_indices, dtype=np.int64), axis=-2)
    code = np.full(steps.shape[:-1], -1, dtype=np.int64)
    if np.all(np.abs(steps) <= 1):
        code = _STEP_CODE_TO_ACTION[(steps + 1) @ _STEP_WEIGHTS]
    if np.any(code < 0):
        bad = steps[code < 0][0].tolist()
        raise ValueError(f"path has a step {bad} that is not one axis move")
    return code


@dataclass(frozen=True)
class CentralizedSettings(Validated):
    """The settings of :class:`CentralizedPlanner`, each checked when it is built.

    >>> CentralizedSettings(tau_c=np.int64(200)).tau_c
    200
    >>> CentralizedSettings(search="bfs")
    Traceback (most recent call last):
    ...
    ValueError: search='bfs' is invalid: must be one of dijkstra, astar
    """

    tau_c: int = 1
    """Slots between two re-clusterings (the paper's tau_c)."""
    kmeans_backend: Literal["sklearn", "batched"] = "sklearn"
    """``"sklearn"`` (scikit-learn's KMeans) or ``"batched"`` (the numpy KMeans of
    :mod:`mapopt.targets`: k-means++ and Lloyd)."""
    n_init: int = 10
    """KMeans restarts per re-clustering."""
    search: Literal["dijkstra", "astar"] = "dijkstra"
    """Shortest-path search on the lattice: the paper's Dijkstra, or A* with the L1
    heuristic (equally short paths, possibly other ones among the ties)."""

    _parameter_constraints = {
        "tau_c": Integer(1),
        "kmeans_backend": Options(KMEANS_BACKENDS),
        "n_init": Integer(1),
        "search": Options(SEARCHES),
    }


class CentralizedPlanner:
    """Centralized benchmark: re-cluster every ``tau_c`` slots, fly Dijkstra paths, hover.

    At slots 0, tau_c, 2 tau_c, ... (counted in ``act`` calls since
    ``reset``) it clusters the active UEs' xy with KMeans into
    ``config.clusters`` clusters (seeded from the planner's rng), takes
    :func:`~mapopt.targets.centroid_targets` (centroid xy, minimal covering
    altitude clipped to the zone), snaps them to the nearest lattice node,
    assigns them one-to-one to the MAPs (:func:`~mapopt.targets.assign_targets`,
    Hungarian on distances) and plans each MAP's shortest lattice path
    (:func:`lattice_path`). Between re-plans each MAP takes one edge of its path
    per slot and hovers at its end. With no active UE a due re-plan waits for
    the first slot that has one, and the old plan is kept meanwhile.

    A MAP off the lattice (after float moves of another planner) first moves
    straight to its nearest node; that displacement is at most
    ``step_m * sqrt(3) / 2`` long (C5) and ends inside the zone (C4). Only
    then, and only if every MAP sits exactly on a node, the moves are ints
    (M,); otherwise that slot's moves are displacements (M, 3). On the env's
    lattice deployment the moves are always ints.

    ``stats`` records ``decision_s`` (wall time of each ``act``, re-planning
    included), ``replans`` (KMeans + paths runs) and ``repaths`` (paths
    re-planned because a MAP was not where its plan said). ``targets_m`` (C, 3)
    and ``assignment`` (M,) hold the last plan's snapped targets and matching.

    The keywords are the fields of :class:`CentralizedSettings` (checked there,
    kept in ``settings``); ``search="astar"`` swaps the paper's Dijkstra for A*,
    which finds equally short paths with less CPU (measured in docs/performance.md).

    >>> from mapopt import ScenarioConfig
    >>> from mapopt.planning import rollout
    >>> planner = CentralizedPlanner(tau_c=10)
    >>> run = rollout(planner, ScenarioConfig(), seed=0, steps=20)
    >>> planner.name, planner.stats["replans"], int(run.violations.sum())
    ('centralized:tau=10', 2, 0)
    """

    def __init__(
        self,
        tau_c: int = 1,
        kmeans_backend: Literal["sklearn", "batched"] = "sklearn",
        n_init: int = 10,
        search: Literal["dijkstra", "astar"] = "dijkstra",
    ) -> None:
        self.settings = CentralizedSettings(tau_c, kmeans_backend, n_init, search)
        self.name = f"centralized:tau={self.settings.tau_c}"
        self.stats: dict[str, Any] = {"decision_s": [], "replans": 0, "repaths": 0}
        self.targets_m: np.ndarray | None = None
        self.assignment: np.ndarray | None = None

    # -- episode -----------------------------------------------------------------
    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        """Start an episode: forget the plan; the first ``act`` re-plans."""
        _validate(initial_state)
        self._rng = rng
        self._config = initial_state.config
        self._shape = lattice_shape(self._config)
        # build (or fetch) the graph outside the timed slots: it is set-up, not decision time
        lattice_graph(self._shape)
        _l1_heuristic(self._shape)
        m = initial_state.map_positions_m.shape[0]
        self._slot = 0
        self._paths: list[np.ndarray] = [np.zeros((1, 3), np.int64)] * m
        self._cursor = np.zeros(m, dtype=np.int64)
        self._goal = np.zeros((m, 3), dtype=np.int64)
        self._planned = False
        self._due = True
        self.stats = {"decision_s": [], "replans": 0, "repaths": 0}
        self.targets_m = None
        self.assignment = None

    def act(self, state: PlannerState) -> np.ndarray:
        """Moves of all MAPs: ints (M,), or displacements (M, 3) while snapping to the lattice."""
        t0 = time.perf_counter()
        _validate(state)
        cfg = self._config
        pos = np.asarray(state.map_positions_m, dtype=float)
        node = snap_to_lattice(pos, cfg)
        node_m = lattice_positions(node, cfg)
        on_node = np.all(np.abs(pos - node_m) <= _ON_NODE_TOLERANCE * cfg.step_m, axis=1)
        if self._slot % self.settings.tau_c == 0:
            self._due = True
        if self._due and np.any(state.ue_mask):
            self._replan(state, node)
            self._due = False
        nxt = node.copy()
        for i in np.flatnonzero(on_node & self._planned):
            path, c = self._paths[i], self._cursor[i]
            if not np.array_equal(path[c], node[i]):
                # not where the plan says (moved by someone else): re-path to the same goal
                self._paths[i] = path = self._path(node[i], self._goal[i])
                self._cursor[i] = c = 0
                self.stats["repaths"] += 1
            if c + 1 < len(path):
                nxt[i] = path[c + 1]
                self._cursor[i] = c + 1
        self._slot += 1
        if np.array_equal(pos, node_m):  # every MAP exactly on a node: discrete moves
            moves = np.full(pos.shape[0], HOVER, dtype=np.int64)
            moving = np.any(nxt != node, axis=1)
            if moving.any():
                pairs = np.stack([node[moving], nxt[moving]], axis=1)  # (n, 2, 3)
                moves[moving] = path_actions(pairs)[:, 0]
        else:  # snap off-lattice MAPs onto their node, the others step along their paths
            moves = lattice_positions(nxt, cfg) - pos
        self.stats["decision_s"].append(time.perf_counter() - t0)
        return moves

    # -- planning ----------------------------------------------------------------
    def _path(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return lattice_path(start, goal, self._shape, self.settings.search)

    def _replan(self, state: PlannerState, node: np.ndarray) -> None:
        cfg = self._config
        xy = np.asarray(state.ue_positions_m)[np.asarray(state.ue_mask, bool), :2]
        c = cfg.clusters
        if self.settings.kmeans_backend == "sklearn":
            seed = int(self._rng.integers(2**31 - 1))
            cent, labels = kmeans_sklearn(xy, c, seed=seed, n_init=self.settings.n_init)
        else:
            cent_b, labels_b = kmeans_batched(xy[None], None, c, self._rng, self.settings.n_init)
            cent, labels = cent_b[0], labels_b[0]
        targets = centroid_targets(cent[None], labels[None], xy[None], cfg)[0]
        goal = snap_to_lattice(targets, cfg)
        # round the altitude up, not to the nearest level: a MAP below the
        # covering altitude would leave the cluster's edge outside its aperture
        lo_z = cfg.zone_low_m[2]
        up = np.ceil((targets[:, 2] - lo_z) / cfg.step_m - 1e-9).astype(np.int64)
        goal[:, 2] = np.clip(up, 0, self._shape[2] - 1)
        goal_m = lattice_positions(goal, cfg)
        # assign from the MAPs' lattice nodes: the paths start there
        assignment = assign_targets(lattice_positions(node, cfg)[None], goal_m[None])[0]
        self._goal = goal[assignment]
        self._paths = [self._path(node[i], self._goal[i]) for i in range(node.shape[0])]
        self._cursor = np.zeros(node.shape[0], dtype=np.int64)
        self._planned = True
        self.targets_m = goal_m
        self.assignment = assignment
        self.stats["replans"] += 1


def _validate(state: PlannerState) -> None:
    """Reject states the planner cannot act on, naming the offending field."""
    as_positions("map_positions_m", state.map_positions_m)
    ues = np.asarray(state.ue_positions_m, dtype=float)
    mask = np.asarray(state.ue_mask, dtype=bool)
    if ues.ndim != 2 or ues.shape[1] != 3 or mask.shape != ues.shape[:1]:
        raise ValueError(
            f"ue_positions_m (K, 3) and ue_mask (K,) disagree: {ues.shape}, {mask.shape}"
        )
    # inactive rows are placeholders: only active UEs must have finite positions
    as_positions("ue_positions_m", ues[mask])


__all__ = [
    "CentralizedPlanner",
    "CentralizedSettings",
    "lattice_graph",
    "lattice_path",
    "lattice_positions",
    "lattice_shape",
    "path_actions",
    "snap_to_lattice",
]
