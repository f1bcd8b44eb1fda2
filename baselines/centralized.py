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
and C5 by construction. Dijkstra's path on this graph has a closed form (x
moves, then y, then z; proof in :func:`lattice_path`), so the default costs no
graph search: at M = 20, K = 1000 a slot's decision is the KMeans alone
(``benchmarks/scale_planners.py``).

With ``map_aware=True`` and a scenario that has a city (``config.city``), the planner reads
the map: each target is the candidate near its cluster's that sees most of the cluster
(:func:`mapopt.targets.map_aware_targets`), and the paths avoid the buildings (a lattice
edge whose segment meets a building is removed from the graph; the closed-form path is
kept where it is clear, else a breadth-first search finds a shortest clear one). Without
a city, or with ``map_aware=False`` (the default), it is the paper's planner, bit for bit.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal

import networkx as nx
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order

from baselines.checks import MAX_KMEANS_INIT, Episode, check_act, check_reset
from mapopt.city import City, los_mask, scenario_city
from mapopt.config import ScenarioConfig
from mapopt.kinematics import HOVER, lattice_axes, unit_moves
from mapopt.planning import PlannerState
from mapopt.targets import (
    assign_targets,
    centroid_targets,
    kmeans_batched,
    kmeans_sklearn,
    map_aware_targets,
)
from mapopt.validation import (
    Boolean,
    InstanceOf,
    Integer,
    Options,
    Validated,
    Vector,
    as_float_array,
    invalid,
    validate,
)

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
#: Radial factor on a snapping move that would be longer than ``step_m``: C5 holds despite
#: rounding (as the receding horizon's ``STEP_SAFETY``).
_SNAP_SAFETY = 1.0 - 1e-9
#: Largest lattice ``search="astar"`` builds a networkx graph of: about 1.3 kB and 65 us of
#: build per node (measured at the default 41 x 41 x 23), so 10**6 nodes is over a gigabyte
#: and a minute; the default ``"dijkstra"`` builds no graph and has no such bound.
MAX_ASTAR_NODES = 10**6
#: Largest M x (n_x + n_y + n_z) of a zone's lattice: the int64 paths of all MAPs, each up
#: to that many nodes long, take 24 bytes a node (2.4 GB here; 306 nodes by default).
MAX_PATH_NODES = 10**8


@lru_cache(maxsize=1)
def _warm_sklearn() -> None:
    """Run one tiny scikit-learn KMeans so that its one-off loading cost is paid once."""
    kmeans_sklearn(np.arange(4.0).reshape(2, 2), 1, seed=0, n_init=1)


_CONFIG = InstanceOf(ScenarioConfig)


def lattice_shape(config: ScenarioConfig) -> tuple[int, int, int]:
    """Number of lattice nodes along x, y and z of the zone (41 x 41 x 23 by default)."""
    validate("config", config, _CONFIG)
    xs, ys, zs = lattice_axes(config)
    return xs.size, ys.size, zs.size


def _check_shape(shape: Any) -> tuple[int, int, int]:
    """``shape`` as a tuple of 3 ints >= 1, or a ValueError naming ``shape``."""
    return validate("shape", shape, Vector(3, Integer(1)))


def lattice_graph(shape: tuple[int, int, int]) -> nx.Graph:
    """The zone's lattice as an undirected graph, cached per lattice shape.

    Nodes are flat indices ``np.ravel_multi_index((i, j, k), shape)``; edges
    join nodes one step apart along one axis, with ``weight`` 1 (one slot).
    All edges weigh the same, so the graph depends on the shape alone and one
    cached copy serves every zone of that shape. Do not mutate the result.
    ``shape`` is 3 ints >= 1 with at most ``MAX_ASTAR_NODES`` nodes in all.
    """
    shape = _check_shape(shape)
    nodes = math.prod(shape)
    if nodes > MAX_ASTAR_NODES:
        raise invalid(
            "shape",
            shape,
            f"a lattice of at most MAX_ASTAR_NODES={MAX_ASTAR_NODES:g} nodes (this one has "
            f"{nodes:.3g}: about {nodes * 1.3e3 / 1e9:.3g} GB as a networkx graph)",
        )
    return _lattice_graph(shape)


@lru_cache(maxsize=8)
def _lattice_graph(shape: tuple[int, int, int]) -> nx.Graph:
    idx = np.arange(int(np.prod(shape))).reshape(shape)
    graph = nx.Graph()
    graph.add_nodes_from(range(idx.size))
    for axis in range(3):
        along = np.moveaxis(idx, axis, 0)
        u, v = along[:-1].ravel().tolist(), along[1:].ravel().tolist()
        graph.add_edges_from(zip(u, v, strict=True), weight=1.0)
    return graph


# the cache is the checked function's: clear and inspect it through lattice_graph
lattice_graph.cache_clear = _lattice_graph.cache_clear  # type: ignore[attr-defined]
lattice_graph.cache_info = _lattice_graph.cache_info  # type: ignore[attr-defined]


def snap_to_lattice(points_m: np.ndarray, config: ScenarioConfig) -> np.ndarray:
    """(..., 3) int indices of the lattice node nearest to each point (clipped to the zone).

    ``points_m`` (..., 3) finite; any finite point, however far, gets its nearest node.
    """
    shape = np.asarray(lattice_shape(config))
    points = as_float_array("points_m", points_m, shape_tail=(3,))
    lo = np.asarray(config.zone_low_m)
    # clip before the cast: a far point's index may not fit an int64 (same ints otherwise)
    idx = np.clip(np.rint((points - lo) / config.step_m), 0, shape - 1)
    return idx.astype(np.int64)


def lattice_positions(indices: np.ndarray, config: ScenarioConfig) -> np.ndarray:
    """(..., 3) positions in metres of lattice nodes given by int indices (..., 3)."""
    shape = lattice_shape(config)
    axes = lattice_axes(config)
    arr = _int_array("indices", indices, "an integer array (..., 3) of lattice nodes")
    if (
        arr.dtype.kind not in "iu"
        or arr.ndim < 1
        or arr.shape[-1] != 3
        or np.any(arr < 0)
        or np.any(arr >= np.asarray(shape))
    ):
        nx_, ny_, nz_ = shape
        raise invalid(
            "indices",
            _shown(arr),
            f"an integer array (..., 3) of nodes i, j, k with 0 <= i < {nx_}, 0 <= j < {ny_}, "
            f"0 <= k < {nz_}",
        )
    indices = arr.astype(np.int64, copy=False)
    return np.stack([axes[a][indices[..., a]] for a in range(3)], axis=-1)


@lru_cache(maxsize=8)
def _l1_heuristic(shape: tuple[int, int, int]):
    """A* heuristic on :func:`lattice_graph`: L1 distance in steps (admissible, consistent)."""
    coords = np.stack(np.unravel_index(np.arange(int(np.prod(shape))), shape), axis=1).tolist()

    def h(a: int, b: int) -> int:
        u, v = coords[a], coords[b]
        return abs(u[0] - v[0]) + abs(u[1] - v[1]) + abs(u[2] - v[2])

    return h


def _lattice_node(name: str, index: Any, shape: tuple[int, int, int]) -> np.ndarray:
    """``index`` as (3,) int64 node indices inside ``shape``, or ValueError naming ``name``."""
    node = _int_array(name, index, "3 integers i, j, k of a lattice node")
    if (
        node.shape != (3,)
        or node.dtype.kind not in "iu"
        or np.any(node < 0)
        or np.any(node >= np.asarray(shape))
    ):
        shown = node.tolist() if node.size <= 6 else f"array of shape {node.shape}"
        nx_, ny_, nz_ = shape
        allowed = f"3 integers i, j, k with 0 <= i < {nx_}, 0 <= j < {ny_}, 0 <= k < {nz_}"
        raise invalid(name, shown, allowed)
    return node.astype(np.int64)


def _x_then_y_then_z(start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(P + 1, 3) the monotone lattice path that moves along x, then y, then z."""
    delta = goal - start
    n = np.abs(delta)
    path = np.empty((int(n.sum()) + 1, 3), dtype=np.int64)
    path[:] = goal  # every axis ends at the goal: fill the axes not moved yet below
    path[0] = start
    row = 1
    for axis in range(3):
        steps = np.arange(1, n[axis] + 1, dtype=np.int64) * np.sign(delta[axis])
        path[row : row + n[axis], axis] = start[axis] + steps
        path[row : row + n[axis], axis + 1 :] = start[axis + 1 :]
        row += n[axis]
    return path


def lattice_path(
    start_index: np.ndarray,
    goal_index: np.ndarray,
    shape: tuple[int, int, int],
    search: Literal["dijkstra", "astar"] = "dijkstra",
) -> np.ndarray:
    """(P + 1, 3) int node indices of a shortest lattice path, both ends included.

    ``search="dijkstra"`` (the paper's, the default) returns the path that
    :func:`networkx.dijkstra_path` finds on :func:`lattice_graph`, node for
    node, without searching: all x moves first, then all y, then all z. The
    length P is the L1 distance in steps, and the choice among the many
    shortest paths is networkx's. Why it is networkx's: with unit weights its
    Dijkstra pops the nodes breadth first, equal distances in the order they
    were reached, and each node keeps as predecessor the first node that
    reached it. Every node's neighbours are visited in the order the edges
    were added, -x, +x, -y, +y, -z, +z, so by induction on the distance the
    path it keeps to a node is, among the shortest ones (which stay in the
    start-goal box and move one way per axis), the first in lexicographic
    order of its move sequence: x moves before y moves before z moves.
    ``tests/test_centralized.py`` checks it against networkx on random pairs.
    It costs O(P), against a graph search over up to the whole lattice.

    ``"astar"`` runs :func:`networkx.astar_path` with the L1 heuristic
    (admissible, so its paths are as short, but it may pick another of the
    ties); it is kept for comparison and is slower than the closed form.

    >>> lattice_path(np.array([0, 0, 0]), np.array([1, 0, 2]), (3, 3, 3)).tolist()
    [[0, 0, 0], [1, 0, 0], [1, 0, 1], [1, 0, 2]]
    """
    shape = _check_shape(shape)
    start = _lattice_node("start_index", start_index, shape)
    goal = _lattice_node("goal_index", goal_index, shape)
    if search == "dijkstra":
        return _x_then_y_then_z(start, goal)
    if search == "astar":
        s, g = (int(np.ravel_multi_index(tuple(n.tolist()), shape)) for n in (start, goal))
        graph = lattice_graph(shape)  # refuses a lattice beyond MAX_ASTAR_NODES
        nodes = nx.astar_path(graph, s, g, heuristic=_l1_heuristic(shape), weight="weight")
        return np.stack(np.unravel_index(np.asarray(nodes, dtype=np.int64), shape), axis=-1)
    raise invalid("search", search, Options(SEARCHES).describe())


def path_actions(path_indices: np.ndarray) -> np.ndarray:
    """(..., P) action indices (:data:`mapopt.kinematics.ACTION_NAMES`) that fly lattice paths.

    ``path_indices`` (..., P + 1, 3) int node indices; every consecutive pair
    must differ by one step along one axis.

    >>> path_actions(np.array([[0, 0, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1]])).tolist()
    [2, 0, 4]
    """
    allowed = "an integer array (..., P + 1, 3) of lattice nodes"
    arr = _int_array("path_indices", path_indices, allowed)
    if arr.dtype.kind not in "iu" or arr.ndim < 2 or arr.shape[-1] != 3 or arr.shape[-2] < 1:
        raise invalid("path_indices", _shown(arr), allowed)
    steps = np.diff(arr.astype(np.int64, copy=False), axis=-2)
    code = np.full(steps.shape[:-1], -1, dtype=np.int64)
    if np.all(np.abs(steps) <= 1):
        code = _STEP_CODE_TO_ACTION[(steps + 1) @ _STEP_WEIGHTS]
    if np.any(code < 0):
        bad = steps[code < 0][0].tolist()
        raise invalid(
            "path_indices",
            _shown(arr),
            f"a lattice path whose consecutive nodes are one axis move apart (it has a step "
            f"{bad} that is not one axis move)",
        )
    return code


def _shown(arr: np.ndarray) -> Any:
    """``arr`` as a message shows it: its values when short, else its shape."""
    return arr.tolist() if arr.size <= 6 else f"<array of shape {arr.shape}>"


def _int_array(name: str, value: Any, allowed: str) -> np.ndarray:
    """``np.asarray(value)``, or a ValueError naming ``name`` where numpy cannot make an
    array of it (ragged nested lists); the dtype and shape are the caller's to check."""
    try:
        return np.asarray(value)
    except (TypeError, ValueError, OverflowError):
        raise invalid(name, value, allowed) from None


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
    """KMeans restarts per re-clustering (at most ``MAX_KMEANS_INIT``, 1000)."""
    search: Literal["dijkstra", "astar"] = "dijkstra"
    """Shortest paths on the lattice: ``"dijkstra"``, the paper's (networkx
    Dijkstra's path, node for node, in closed form: :func:`lattice_path`), or
    ``"astar"``, networkx A* with the L1 heuristic (equally short paths, possibly
    other ones among the ties, and slower)."""
    map_aware: bool = False
    """Read the scenario's city (when it has one): targets that see their clusters
    (mapopt.targets.map_aware_targets) and lattice paths around the buildings; False: the
    paper's planner, blind to the buildings."""

    _parameter_constraints = {
        "tau_c": Integer(1),
        "kmeans_backend": Options(KMEANS_BACKENDS),
        "n_init": Integer(1, MAX_KMEANS_INIT),
        "search": Options(SEARCHES),
        "map_aware": Boolean(),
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
    ``step_m * sqrt(3) / 2`` long (C5) and ends inside the zone (C4) when the
    zone's sides are multiples of ``step_m``. Where one is not, the nearest node
    to a MAP near its upper face may lie up to a step away per axis; a move
    longer than ``step_m`` is then shortened to just under it (C5) along the same
    line, and the MAP snaps on a later slot. Only once every MAP sits exactly on
    a node the moves are ints (M,); otherwise that slot's moves are
    displacements (M, 3). On the env's lattice deployment the moves are always
    ints. So every move is at most one step long and ends in the zone.

    The states it plans for are those :mod:`baselines.checks` accepts, as every
    planner of :mod:`baselines`: every MAP in the zone (no move can meet C4 and C5
    for a MAP farther out; the environment never produces one), the M and the
    config of the state ``reset`` was given, and ``reset`` before ``act``.
    ``reset`` also refuses a lattice too large to plan on (``MAX_PATH_NODES``;
    ``MAX_ASTAR_NODES`` for ``"astar"``).

    ``stats`` records ``decision_s`` (wall time of each ``act``, re-planning
    included), ``replans`` (KMeans + paths runs) and ``repaths`` (paths
    re-planned because a MAP was not where its plan said). ``targets_m`` (C, 3)
    and ``assignment`` (M,) hold the last plan's snapped targets and matching.

    The keywords are the fields of :class:`CentralizedSettings` (checked there,
    kept in ``settings``). The default ``search="dijkstra"`` flies the paths
    networkx's Dijkstra finds, computed without a graph search (see
    :func:`lattice_path`); ``"astar"`` runs networkx A*, equally short paths
    that may differ among the ties. ``reset`` pays the one-off set-up (the
    graph for ``"astar"``, scikit-learn's first KMeans) outside the timed slots.

    ``map_aware=True`` on a scenario with a city: each snapped target is replaced by the
    lattice node near it that sees most of its cluster in LoS and in the aperture
    (:func:`~mapopt.targets.map_aware_targets`, anchored at the paper's target), and each
    path is the paper's where every edge of it is clear of the buildings, else a shortest
    clear path (breadth first on the lattice less the edges that meet a building; a goal it
    cannot reach is replaced by the reachable node nearest to it). ``reset`` then also
    builds the table of clear edges (one :func:`~mapopt.city.los_mask` call over the
    lattice, cached per config). Its moves never meet a building, so the environment holds
    none of them. Without a city the option changes nothing.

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
        map_aware: bool = False,
    ) -> None:
        self.settings = CentralizedSettings(tau_c, kmeans_backend, n_init, search, map_aware)
        self._episode: Episode | None = None
        self.name = f"centralized:tau={self.settings.tau_c}"
        if self.settings.map_aware:
            self.name += ",map_aware=true"
        self.stats: dict[str, Any] = {"decision_s": [], "replans": 0, "repaths": 0}
        self.targets_m: np.ndarray | None = None
        self.assignment: np.ndarray | None = None

    # -- episode -----------------------------------------------------------------
    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        """Start an episode: forget the plan; the first ``act`` re-plans."""
        episode = check_reset(initial_state, rng)
        shape = lattice_shape(initial_state.config)
        _check_lattice_size(initial_state.config, shape, episode.n_maps, self.settings.search)
        if self.settings.map_aware and initial_state.config.city.model != "none":
            _check_clear_lattice_size(shape)
        self._episode = episode
        self._rng = rng
        self._config = initial_state.config
        self._shape = shape
        # the map, when asked for and there is one; its clear edges are the one-off set-up
        self._city = scenario_city(initial_state.config) if self.settings.map_aware else None
        self._clear: _ClearLattice | None = None
        if self._city is not None:
            self._clear = _clear_lattice(initial_state.config)
        # one-off set-up outside the timed slots, not decision time: the graph
        # of the networkx search, and scikit-learn's first KMeans (imports and
        # thread-pool discovery, about a second), run on dummy points with a
        # fixed seed so that the planner's rng is not touched
        if self.settings.search == "astar":
            lattice_graph(self._shape)
            _l1_heuristic(self._shape)
        if self.settings.kmeans_backend == "sklearn":
            _warm_sklearn()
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
        check_act(state, self._episode)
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
            # a node beyond a step (near an upper face off the lattice): go part way (C5)
            length = np.linalg.norm(moves, axis=1)
            far = length > cfg.step_m
            if far.any():
                moves[far] *= (cfg.step_m * _SNAP_SAFETY / length[far])[:, None]
        self.stats["decision_s"].append(time.perf_counter() - t0)
        return moves

    # -- planning ----------------------------------------------------------------
    def _path(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        path = lattice_path(start, goal, self._shape, self.settings.search)
        if self._clear is None or self._clear.clear_path(path):
            return path
        return self._clear.search(start, goal)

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
        if self._city is not None:  # the candidate near each target that sees its cluster
            ues = np.asarray(state.ue_positions_m)[np.asarray(state.ue_mask, bool)]
            seen = map_aware_targets(self._city, ues, labels, lattice_positions(goal, cfg), cfg)
            goal = snap_to_lattice(seen, cfg)  # lattice nodes already: snapping is exact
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


class _ClearLattice:
    """The zone's lattice with every edge whose segment meets a building removed.

    ``free[a]`` (shape less one along axis ``a``) says whether the edge from node ``i`` to
    ``i + e_a`` is clear (:func:`mapopt.city.los_mask` of its two ends: the test the
    environment applies to a move). ``graph`` is the symmetric CSR adjacency of the clear
    edges, searched breadth first (unit weights: a shortest path in slots).
    """

    def __init__(self, config: ScenarioConfig, city: City) -> None:
        shape = lattice_shape(config)
        self.shape = shape
        idx = np.arange(math.prod(shape)).reshape(shape)
        pos = lattice_positions(np.stack(np.unravel_index(idx, shape), axis=-1), config)
        self.free: list[np.ndarray] = []
        rows, cols = [], []
        for axis in range(3):
            lo = [slice(None)] * 3
            hi = [slice(None)] * 3
            lo[axis], hi[axis] = slice(None, -1), slice(1, None)
            ok = los_mask(city, pos[tuple(lo)], pos[tuple(hi)])
            self.free.append(ok)
            rows.append(idx[tuple(lo)][ok])
            cols.append(idx[tuple(hi)][ok])
        u, v = np.concatenate(rows), np.concatenate(cols)
        n = idx.size
        data = np.ones(2 * u.size, dtype=np.int8)
        both = (np.concatenate([u, v]), np.concatenate([v, u]))
        self.graph = coo_matrix((data, both), shape=(n, n)).tocsr()

    def clear_path(self, path: np.ndarray) -> bool:
        """Whether every edge of ``path`` (P + 1, 3) is clear."""
        if path.shape[0] < 2:
            return True
        low = np.minimum(path[:-1], path[1:])
        axis = np.argmax(path[1:] != path[:-1], axis=1)
        return all(bool(self.free[a][tuple(n)]) for a, n in zip(axis, low, strict=True))

    def search(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """A shortest clear path from ``start`` to ``goal``; with none, to the reachable node
        nearest to ``goal`` (L1 in steps, then the first reached): never through a wall."""
        s = int(np.ravel_multi_index(tuple(start.tolist()), self.shape))
        g = int(np.ravel_multi_index(tuple(goal.tolist()), self.shape))
        order, pred = breadth_first_order(self.graph, s, directed=False, return_predecessors=True)
        if pred[g] < 0 and g != s:
            reached = np.stack(np.unravel_index(order, self.shape), axis=-1)
            g = int(order[np.argmin(np.abs(reached - goal).sum(axis=1))])
        nodes = [g]
        while nodes[-1] != s:
            nodes.append(int(pred[nodes[-1]]))
        return np.stack(np.unravel_index(np.asarray(nodes[::-1]), self.shape), axis=-1)


@lru_cache(maxsize=4)
def _clear_lattice(config: ScenarioConfig) -> _ClearLattice:
    """:class:`_ClearLattice` of a config with a city, built once per config."""
    return _ClearLattice(config, scenario_city(config))


def _check_clear_lattice_size(shape: tuple[int, int, int]) -> None:
    """Refuse a lattice too large for the map-aware planner's table of clear edges."""
    nodes = math.prod(shape)
    if nodes > MAX_ASTAR_NODES:
        raise invalid(
            "map_aware",
            True,
            f"False on a lattice of {shape[0]} x {shape[1]} x {shape[2]} = {nodes:.3g} nodes: "
            f"its clear edges are checked and searched on at most MAX_ASTAR_NODES="
            f"{MAX_ASTAR_NODES:g} nodes (or a coarser step_m)",
        )


def _check_lattice_size(
    config: ScenarioConfig, shape: tuple[int, int, int], n_maps: int, search: str
) -> None:
    """Refuse a zone whose lattice paths (or A* graph) would take absurd memory."""
    nodes = int(np.prod(shape))
    if search == "astar" and nodes > MAX_ASTAR_NODES:
        raise invalid(
            "search",
            search,
            f"'dijkstra' on a lattice of {shape[0]} x {shape[1]} x {shape[2]} = {nodes:.3g} "
            f"nodes: 'astar' builds a graph of at most MAX_ASTAR_NODES={MAX_ASTAR_NODES:g} "
            f"(this one would take about {nodes * 1.3e3 / 1e9:.3g} GB)",
        )
    path_nodes = n_maps * sum(shape)
    if path_nodes > MAX_PATH_NODES:
        raise invalid(
            "config.step_m",
            config.step_m,
            f"large enough that the lattice paths fit: a {shape[0]} x {shape[1]} x {shape[2]} "
            f"lattice and M={n_maps} give M x (n_x + n_y + n_z) = {path_nodes:.3g} path nodes, "
            f"beyond MAX_PATH_NODES={MAX_PATH_NODES:g} (24 bytes a node: "
            f"{path_nodes * 24 / 1e9:.3g} GB); or a smaller zone, or fewer MAPs",
        )


__all__ = [
    "MAX_ASTAR_NODES",
    "MAX_PATH_NODES",
    "CentralizedPlanner",
    "CentralizedSettings",
    "lattice_graph",
    "lattice_path",
    "lattice_positions",
    "lattice_shape",
    "path_actions",
    "snap_to_lattice",
]
