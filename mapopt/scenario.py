"""UE deployment, group mobility, arrivals and departures, and traffic (Section IV).

UEs sit in clusters: each cluster centre is drawn uniformly in the area (kept
``cluster_radius_m`` from the border) and each UE at a uniform point of the
disc around its centre. Under ``group_random_waypoint`` mobility every centre
walks to uniformly drawn waypoints at ``ue_speed_mps`` and its UEs keep their
offsets (reference-point group mobility), so no UE ever leaves the area.

Arrays are batched: (B, K_max, ...) with a mask of active UEs, K_max the
config's ``ue_capacity``; K(t) is the mask's row sum.

:func:`deploy_ues`, :func:`step_ues` and :func:`draw_demands` are the environment's
per-reset and per-step kernels: :class:`mapopt.env.VectorEnv` calls them with its
validated config, batch size and generator, so they do not check again. They stay public
but out of ``__all__``; ``tests/test_kernels.py`` checks their outputs are finite and in
the area for valid configs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapopt.config import ScenarioConfig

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


def deploy_ues(rng: np.random.Generator, batch: int, cfg: ScenarioConfig) -> UEPopulation:
    """Draw B fresh deployments of the config's clustered UEs."""
    c, k_max = cfg.clusters, cfg.ue_capacity
    centres = _uniform_in_area(rng, (batch, c), cfg)
    waypoints = _uniform_in_area(rng, (batch, c), cfg)
    if cfg.mobility.cluster_split == "even":
        cluster = np.broadcast_to(np.arange(k_max) % c, (batch, k_max)).copy()
    else:
        cluster = rng.integers(0, c, (batch, k_max))
    offsets = _disc_offsets(rng, (batch, k_max), cfg.cluster_radius_m)
    active = np.broadcast_to(np.arange(k_max) < cfg.n_ues, (batch, k_max)).copy()
    return UEPopulation(
        centres_m=centres,
        waypoints_m=waypoints,
        pause_left=np.zeros((batch, c), dtype=np.int64),
        cluster=cluster,
        offsets_m=offsets,
        active=active,
    )


def step_ues(rng: np.random.Generator, pop: UEPopulation, cfg: ScenarioConfig) -> None:
    """Advance the UEs of every scenario by one slot, in place."""
    mob = cfg.mobility
    if mob.model == "group_random_waypoint" and mob.ue_speed_mps > 0:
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
            pop.waypoints_m[arrive] = _uniform_in_area(rng, (n_new,), cfg)
            pop.pause_left[arrive] = mob.pause_slots
    if mob.join_probability > 0 or mob.leave_probability > 0:
        u = rng.random(pop.active.shape)
        leave = pop.active & (u < mob.leave_probability)
        join = ~pop.active & (u < mob.join_probability)
        n_join = int(join.sum())
        if n_join:
            pop.cluster[join] = rng.integers(0, pop.centres_m.shape[1], n_join)
            pop.offsets_m[join] = _disc_offsets(rng, (n_join,), cfg.cluster_radius_m)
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
