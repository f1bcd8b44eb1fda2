"""Evaluate one placement snapshot: the public face of :mod:`mapopt.network`."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from mapopt.config import ScenarioConfig
from mapopt.network import NetworkModel, SpatialShadowingField, draw_channel
from mapopt.validation import InstanceOf, as_demands, as_generator, as_positions, validate


@dataclass(frozen=True)
class SnapshotResult:
    """Network outcome at fixed positions; K UEs and M MAPs."""

    serving: np.ndarray
    """(K,) int: serving MAP index, or -1 for the MBS."""
    sinr_db: np.ndarray
    """(K,) SINR of each UE's serving link, dB."""
    rate_bps: np.ndarray
    """(K,) Shannon rate of the serving link, Eq. (1)."""
    served_bps: np.ndarray
    """(K,) demand-limited rate min(D_j, R_ij)."""
    sum_rate_bps: float
    """R(t), Eq. (6)."""
    load: np.ndarray
    """(M,) fraction of the UEs each MAP serves."""
    snr_db: np.ndarray
    """(K, M + 1) SNR the association used for every candidate link (last column: MBS):
    large-scale, or including fast fading when ``link.association_uses_fading``."""


def evaluate_snapshot(
    map_positions_m: Any,
    ue_positions_m: Any,
    demands_bps: Any,
    config: ScenarioConfig | None = None,
    *,
    rng: np.random.Generator | None = None,
) -> SnapshotResult:
    """Association, SINR and sum-rate of M MAPs and K UEs at given positions.

    ``map_positions_m`` (M, 3); ``ue_positions_m`` (K, 3), or (K, 2) placed at
    the config's UE height; ``demands_bps`` (K,) in [0, ``MAX_DEMAND_BPS``] (1e15).
    Arrays hold integers or reals (strings, booleans and complex numbers are
    refused), every coordinate within +-``MAX_COORDINATE_M`` (1e6 m) on each axis
    (both bounds in :mod:`mapopt.validation`); UEs outside the zone are evaluated
    where they are (nothing is clipped). The counts come from the arrays, not the
    config. The result does not depend on the order of the UEs: exact SNR ties at a
    MAP's capacity go to the larger demand (then the larger x, y, z).
    ``rng=None`` evaluates the mean channel (no shadowing, no fading:
    deterministic); a ``numpy.random.Generator`` draws shadowing and fading for
    this one slot (in ``link.shadowing_correlation='field'`` a field, drawn after the
    slot's other draws, gives the shadowing of these positions).

    >>> import numpy as np
    >>> res = evaluate_snapshot([[50, 50, 30]], [[50, 50], [55, 45], [180, 20]], [1e9, 1e9, 1e9])
    >>> res.serving.tolist()
    [0, 0, -1]
    >>> 2e9 <= res.sum_rate_bps <= 3e9
    True
    """
    cfg = _default_config() if config is None else config
    validate("config", cfg, InstanceOf(ScenarioConfig))
    maps = as_positions("map_positions_m", map_positions_m)
    ues = as_positions("ue_positions_m", ue_positions_m, default_height_m=cfg.link.ue_height_m)
    demand = as_demands("demands_bps", demands_bps, ues.shape[0])
    if maps.shape[0] == 0:
        raise ValueError("map_positions_m must hold at least one MAP")
    if ues.shape[0] and np.min(maps[:, 2]) <= np.max(ues[:, 2]):
        raise ValueError("map_positions_m: every MAP must fly above every UE (MAP z > UE z)")
    gen = as_generator("rng", rng)
    model = _model_for(cfg)
    draws = None if gen is None else draw_channel(gen, 1, ues.shape[0], maps.shape[0], cfg)
    if draws is not None and cfg.link.shadowing_correlation == "field":
        field = SpatialShadowingField(cfg)  # the shadowing of these positions in a new field
        field.reset(np.ones(1, bool), gen)
        draws = field.advance(draws, maps[None], ues[None])
    state = model.evaluate(maps[None], ues[None], demand[None], None, draws)
    return SnapshotResult(
        serving=state.serving[0],
        sinr_db=state.sinr_db[0],
        rate_bps=state.rate_bps[0],
        served_bps=state.served_bps[0],
        sum_rate_bps=float(state.sum_rate_bps[0]),
        load=state.load[0],
        snr_db=state.snr_db[0],
    )


@lru_cache(maxsize=32)
def _model_for(config: ScenarioConfig) -> NetworkModel:
    """One NetworkModel per (frozen, hashable) config: its constants are computed once."""
    return NetworkModel(config)


@lru_cache(maxsize=1)
def _default_config() -> ScenarioConfig:
    return ScenarioConfig()
