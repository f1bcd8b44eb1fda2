"""UE deployment, group mobility, arrivals and departures, and traffic (Section IV).

UEs sit in clusters: each cluster centre is drawn uniformly in the area (kept
``cluster_radius_m`` from the border) and each UE at a uniform point of the
disc around its centre. Under ``group_random_waypoint`` mobility every centre
walks to uniformly drawn waypoints at ``ue_speed_mps`` and its UEs keep their
offsets (reference-point group mobility), so no UE ever leaves the area.

Arrays are batched: (B, K_max, ...) with a mask of active UEs, K_max the
config's ``ue_capacity``; K(t) is the mask's row sum.

With a city (``config.city``, :func:`mapopt.city.scenario_city`) the UEs stay in its
streets: cluster centres, waypoints and UE offsets that fall inside a footprint are drawn
again (rejection sampling, :func:`mapopt.city.redraw_inside`); a UE whose step would
cross or enter a building, or leave the area, slides along the wall (it keeps the x part
of the move, else the y part, whichever is clear) or holds its position, and its offset
from the centre takes up the difference. The centres themselves are points of reference
and may cross buildings. :func:`deploy_maps` draws the MAPs' start outside the prisms.

:func:`deploy_ues`, :func:`step_ues` and :func:`draw_demands` are the environment's
per-reset and per-step kernels: :class:`mapopt.env.VectorEnv` calls them with its
validated config, batch size and generator, so they do not check again. They stay public
but out of ``__all__``; ``tests/test_kernels.py`` checks their outputs are finite and in
the area for valid configs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapopt.city import MAX_REDRAWS, City, los_mask, redraw_inside, scenario_city
from mapopt.config import ScenarioConfig
from mapopt.kinematics import lattice_axes, random_deployment

__all__ = ["UEPopulation"]


@dataclass
class UEPopulation:
    """Mutable state of the UEs of B scenarios."""

    centres_m: np.ndarray
    """(B, C, 2) cluster centres."""
    waypoints_m: np.ndarray
    """(B, C, 2) the waypoint each centre walks to."""
    pause_left: np.ndarray
    """(B, C) int: slots a centre still waits at its waypoint."""
    cluster: np.ndarray
    """(B, K_max) int: cluster of each UE slot."""
    offsets_m: np.ndarray
    """(B, K_max, 2) offset of each UE from its cluster centre."""
    active: np.ndarray
    """(B, K_max) bool: slot holds a UE."""

    def positions_m(self, ue_height_m: float) -> np.ndarray:
        """(B, K_max, 3) UE positions (inactive slots included; mask them)."""
        xy = np.take_along_axis(self.centres_m, self.cluster[..., None], axis=1) + self.offsets_m
        z = np.full(xy.shape[:-1] + (1,), ue_height_m)
        return np.concatenate([xy, z], axis=-1)


def _uniform_in_area(rng: np.random.Generator, shape: tuple[int, ...], cfg: ScenarioConfig):
    r = cfg.cluster_radius_m
    return rng.uniform(r, cfg.area_size_m - r, shape + (2,))


def _disc_offsets(rng: np.random.Generator, shape: tuple[int, ...], radius_m: float):
    rho = radius_m * np.sqrt(rng.random(shape))
    phi = rng.uniform(0.0, 2.0 * np.pi, shape)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi)], axis=-1)


def _no_room(what: str, left: int) -> ValueError:
    return ValueError(
        f"city: the streets leave no room for the {what}: {left} still inside a building "
        f"after {MAX_REDRAWS} rounds of redrawing (docs/city.md)"
    )


def _street_points(
    rng: np.random.Generator, points: np.ndarray, cfg: ScenarioConfig, city: City, what: str
) -> np.ndarray:
    """``points`` (..., 2) uniform in the area, those inside a footprint drawn again."""
    flat, left = redraw_inside(
        city, points.reshape(-1, 2), 0.0, lambda n: _uniform_in_area(rng, (n,), cfg)
    )
    if left.size:
        raise _no_room(what, left.size)
    return flat.reshape(points.shape)


def _street_offsets(
    rng: np.random.Generator, offsets: np.ndarray, anchors: np.ndarray, cfg, city: City
) -> tuple[np.ndarray, np.ndarray]:
    """Disc ``offsets`` (N, 2) with ``anchors + offset`` inside a footprint drawn again;
    also the indices still inside after the last round."""
    return redraw_inside(
        city, offsets, anchors, lambda n: _disc_offsets(rng, (n,), cfg.cluster_radius_m)
    )


#: The ``city`` default of the kernels below: the config's own (:func:`scenario_city`). The
#: environment passes the one its network model holds, so that the walls the UEs and MAPs
#: keep to are the ones the links see for the whole episode.
_CONFIGS_CITY = object()


def _city(cfg: ScenarioConfig, city: City | None | object) -> City | None:
    return scenario_city(cfg) if city is _CONFIGS_CITY else city  # type: ignore[return-value]


def deploy_maps(
    rng: np.random.Generator,
    batch: int,
    n_maps: int,
    cfg: ScenarioConfig,
    *,
    city: City | None | object = _CONFIGS_CITY,
) -> np.ndarray:
    """(B, M, 3) MAP start positions uniform on the zone's lattice (Algorithm 1,
    :func:`mapopt.kinematics.random_deployment`); with a city, those inside a building's
    prism are drawn again from the lattice."""
    positions = random_deployment(rng, batch, n_maps, cfg)
    city = _city(cfg, city)
    if city is None:
        return positions
    xs, ys, zs = lattice_axes(cfg)

    def draw(n: int) -> np.ndarray:
        ix, iy, iz = (rng.integers(0, a.size, n) for a in (xs, ys, zs))
        return np.stack([xs[ix], ys[iy], zs[iz]], axis=-1)

    flat, left = redraw_inside(city, positions.reshape(-1, 3), 0.0, draw)
    if left.size:
        raise _no_room("MAPs' start positions", left.size)
    return flat.reshape(positions.shape)


def deploy_ues(
    rng: np.random.Generator,
    batch: int,
    cfg: ScenarioConfig,
    *,
    city: City | None | object = _CONFIGS_CITY,
) -> UEPopulation:
    """Draw B fresh deployments of the config's clustered UEs (in the streets of its
    city, if any)."""
    c, k_max = cfg.clusters, cfg.ue_capacity
    city = _city(cfg, city)
    centres = _uniform_in_area(rng, (batch, c), cfg)
    if city is not None:
        centres = _street_points(rng, centres, cfg, city, "cluster centres")
    waypoints = _uniform_in_area(rng, (batch, c), cfg)
    if city is not None:
        waypoints = _street_points(rng, waypoints, cfg, city, "waypoints")
    if cfg.mobility.cluster_split == "even":
        cluster = np.broadcast_to(np.arange(k_max) % c, (batch, k_max)).copy()
    else:
        cluster = rng.integers(0, c, (batch, k_max))
    offsets = _disc_offsets(rng, (batch, k_max), cfg.cluster_radius_m)
    if city is not None:
        anchors = np.take_along_axis(centres, cluster[..., None], axis=1)
        flat, left = _street_offsets(rng, offsets.reshape(-1, 2), anchors.reshape(-1, 2), cfg, city)
        if left.size:
            raise _no_room("UEs", left.size)
        offsets = flat.reshape(offsets.shape)
    active = np.broadcast_to(np.arange(k_max) < cfg.n_ues, (batch, k_max)).copy()
    return UEPopulation(
        centres_m=centres,
        waypoints_m=waypoints,
        pause_left=np.zeros((batch, c), dtype=np.int64),
        cluster=cluster,
        offsets_m=offsets,
        active=active,
    )


def _blocked(city: City, start: np.ndarray, end: np.ndarray, side_m: float) -> np.ndarray:
    """Whether each ground walk ``start -> end`` ((N, 2)) crosses or enters a building
    (its open footprint: the segment at height 0, ``los_mask``) or ends outside the area."""
    ground = np.zeros((start.shape[0], 1))
    clear = los_mask(city, np.hstack([start, ground]), np.hstack([end, ground]))
    return ~clear | np.any((end < 0.0) | (end > side_m), axis=1)


def _walk_in_streets(city: City, pop: UEPopulation, before: np.ndarray, side_m: float) -> None:
    """Keep each UE's step (from ``before``, (B, K, 2)) out of the buildings: a blocked
    step keeps its x part, else its y part, else nothing; the offsets take the change."""
    anchors = np.take_along_axis(pop.centres_m, pop.cluster[..., None], axis=1)
    start = before.reshape(-1, 2)
    end = (anchors + pop.offsets_m).reshape(-1, 2)
    stuck = np.flatnonzero(_blocked(city, start, end, side_m))
    if not stuck.size:
        return
    move = end[stuck] - start[stuck]
    final = start[stuck].copy()  # hold, unless a slide along a wall is clear
    left = np.arange(stuck.size)
    for axis in (0, 1):
        slide = start[stuck[left]].copy()
        slide[:, axis] += move[left, axis]
        ok = ~_blocked(city, start[stuck[left]], slide, side_m)
        final[left[ok]] = slide[ok]
        left = left[~ok]
    offsets = pop.offsets_m.reshape(-1, 2).copy()
    offsets[stuck] = final - anchors.reshape(-1, 2)[stuck]
    pop.offsets_m = offsets.reshape(pop.offsets_m.shape)


def step_ues(
    rng: np.random.Generator,
    pop: UEPopulation,
    cfg: ScenarioConfig,
    *,
    city: City | None | object = _CONFIGS_CITY,
) -> None:
    """Advance the UEs of every scenario by one slot, in place (in the streets of the
    config's city, if any: see the module's docstring)."""
    mob = cfg.mobility
    city = _city(cfg, city)
    if mob.model == "group_random_waypoint" and mob.ue_speed_mps > 0:
        if city is not None:
            before = pop.positions_m(0.0)[..., :2]
        stride = mob.ue_speed_mps * cfg.slot_duration_s
        to_go = pop.waypoints_m - pop.centres_m
        dist = np.linalg.norm(to_go, axis=-1)
        moving = pop.pause_left == 0
        arrive = moving & (dist <= stride)
        frac = np.where(dist > 0, stride / np.maximum(dist, 1e-300), 0.0)
        walk = moving & ~arrive
        pop.centres_m = np.where(
            walk[..., None], pop.centres_m + to_go * frac[..., None], pop.centres_m
        )
        pop.centres_m = np.where(arrive[..., None], pop.waypoints_m, pop.centres_m)
        pop.pause_left = np.where(moving, pop.pause_left, pop.pause_left - 1)
        n_new = int(arrive.sum())
        if n_new:
            fresh = _uniform_in_area(rng, (n_new,), cfg)
            if city is not None:
                fresh = _street_points(rng, fresh, cfg, city, "waypoints")
            pop.waypoints_m[arrive] = fresh
            pop.pause_left[arrive] = mob.pause_slots
        if city is not None:
            _walk_in_streets(city, pop, before, cfg.area_size_m)
    if mob.join_probability > 0 or mob.leave_probability > 0:
        u = rng.random(pop.active.shape)
        leave = pop.active & (u < mob.leave_probability)
        join = ~pop.active & (u < mob.join_probability)
        n_join = int(join.sum())
        if n_join:
            pop.cluster[join] = rng.integers(0, pop.centres_m.shape[1], n_join)
            offsets = _disc_offsets(rng, (n_join,), cfg.cluster_radius_m)
            if city is not None:
                # a centre may stand in a building; a join with no street near it is dropped
                anchors = np.take_along_axis(pop.centres_m, pop.cluster[..., None], axis=1)
                offsets, left = _street_offsets(rng, offsets, anchors[join], cfg, city)
                if left.size:
                    rows, cols = np.nonzero(join)
                    join[rows[left], cols[left]] = False
                    offsets = np.delete(offsets, left, axis=0)
            pop.offsets_m[join] = offsets
        pop.active = (pop.active & ~leave) | join


def draw_demands(
    rng: np.random.Generator, shape: tuple[int, ...], cfg: ScenarioConfig
) -> np.ndarray:
    """Demand D_j(t) in bit/s: ``unit * Poisson(mean / unit)`` (Section IV)."""
    traffic = cfg.traffic
    if traffic.distribution == "constant":
        return np.full(shape, traffic.demand_mean_bps)
    lam = traffic.demand_mean_bps / traffic.demand_unit_bps
    return rng.poisson(lam, shape) * traffic.demand_unit_bps
