"""Propulsion energy of the rotary-wing MAPs (issue 12, item 4).

Level flight follows Zeng, Xu, Zhang, "Energy minimization for wireless
communication with rotary-wing UAV", IEEE TWC 2019, Eq. (12), with the
parameters of its Table I (:class:`RotaryWingConfig`). Vertical motion adds a
gravity term chosen by ``RotaryWingConfig.vertical_model`` (see
``docs/model.md``, section 19). Slot energies come from each slot's
displacement: the horizontal speed drives Eq. (12), the vertical speed the
gravity term::

    >>> import numpy as np
    >>> cfg = RotaryWingConfig()
    >>> round(level_flight_power_w(0.0, cfg), 2)  # hover: P0 + Pi
    168.48
    >>> path = np.zeros((3, 1, 3))  # one MAP hovering for 2 slots
    >>> energy_per_map_kj(path, 1.0, cfg).round(4).tolist()
    [0.337]

The power of a slot is one law, :func:`slot_power_w`, written over an array
namespace ``xp`` (numpy by default) like the laws of :mod:`mapopt.channel`: the
harness's energy scores (``evaluation.harness.run_energy_j``) evaluate it with
numpy, the receding-horizon optimizer's energy term (``baselines.receding_horizon``,
``energy_weight_bits_per_j``) builds it in CasADi. The module itself imports numpy
only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from mapopt.config import SLOT_DURATION_RANGE_S
from mapopt.validation import (
    MAX_COORDINATE_M,
    InstanceOf,
    Options,
    Real,
    Validated,
    as_float_array,
    invalid,
    validate,
)

__all__ = [
    "MAX_SPEED_MPS",
    "SLOT_DURATION_RANGE_S",
    "VERTICAL_MODELS",
    "RotaryWingConfig",
    "energy_per_map_kj",
    "level_flight_power_w",
    "slot_energy_j",
    "vertical_power_w",
]

#: How vertical motion is charged: ``climb_only`` adds W v_z when climbing and nothing when
#: descending (no energy recovered); ``signed`` adds W v_z both ways (descent earns back the
#: potential energy, total power floored at 0); ``none`` ignores vertical motion.
VERTICAL_MODELS = ("climb_only", "signed", "none")

#: Largest speed, m/s, horizontal or vertical, at which a power is computed: above every
#: speed a scenario makes (a move within the coordinate bound over the shortest slot of
#: ``SLOT_DURATION_RANGE_S`` is below 3.5e9 m/s), and with every parameter of
#: :class:`RotaryWingConfig` inside its bounds Eq. (12) stays below about 1e60 W up to it
#: (1e200 m/s overflowed V^3 to inf).
MAX_SPEED_MPS = 1e10

_SLOT_DURATION = Real(*SLOT_DURATION_RANGE_S)


def _between(lo: float, hi: float) -> Real:
    return Real(lo, hi)


def _up_to(hi: float) -> Real:
    return Real(0, hi, closed="right")


# ``xp`` is numpy or a module with the same names (``baselines.casadi_ops``), as in channel.py
Namespace = ModuleType
Array = Any


@dataclass(frozen=True)
class RotaryWingConfig(Validated):
    """Rotary-wing propulsion parameters (Zeng, Xu, Zhang, IEEE TWC 2019, Table I).

    >>> cfg = RotaryWingConfig()
    >>> round(cfg.blade_profile_power_w, 2), round(cfg.induced_power_w, 2), cfg.tip_speed_mps
    (79.86, 88.63, 120.0)
    >>> RotaryWingConfig(weight_n=0)
    Traceback (most recent call last):
    ...
    ValueError: weight_n=0 is invalid: must be a finite number in [1e-06, 10000000.0]

    Each parameter lies in a range that holds every rotorcraft from a gram-scale drone to
    a heavy-lift helicopter with a wide margin (Table I's values sit well inside), chosen
    so that the derived powers, and Eq. (12) up to :data:`MAX_SPEED_MPS`, stay finite:
    a parameter at 1e308 overflowed them to inf, or raised OverflowError (``weight_n``).
    Every factor of a derived power has a positive lower bound, so that neither a
    division by it nor their product (P0) reaches 0; the induced-power correction ``k``
    and the fuselage drag ratio ``d0`` enter as ``1 + k`` and a term of their own, and
    may be as small as any positive number.
    """

    profile_drag_coefficient: float = 0.012
    """delta, profile drag coefficient, dimensionless (Table I)."""
    air_density_kg_m3: float = 1.225
    """rho, air density, kg/m^3 (Table I)."""
    rotor_solidity: float = 0.05
    """s, rotor solidity (blade area / disc area), dimensionless (Table I)."""
    rotor_disc_area_m2: float = 0.503
    """A, rotor disc area, m^2 (Table I)."""
    blade_angular_velocity_rad_s: float = 300.0
    """Omega, blade angular velocity, rad/s (Table I)."""
    rotor_radius_m: float = 0.4
    """R, rotor radius, m (Table I)."""
    induced_power_correction: float = 0.1
    """k, incremental correction factor to the induced power, dimensionless (Table I)."""
    weight_n: float = 20.0
    """W, aircraft weight, N (Table I)."""
    fuselage_drag_ratio: float = 0.6
    """d0, fuselage drag ratio, dimensionless (Table I)."""
    vertical_model: str = "climb_only"
    """Charge for vertical motion, one of :data:`VERTICAL_MODELS` (assumption: the paper
    treats level flight only; ``climb_only`` is the conservative minimum work against
    gravity, see docs/model.md section 19)."""

    _parameter_constraints = {
        "profile_drag_coefficient": _between(1e-6, 1.0),
        "air_density_kg_m3": _between(1e-6, 1e3),
        "rotor_solidity": _between(1e-6, 1.0),
        "rotor_disc_area_m2": _between(1e-6, 1e4),
        "blade_angular_velocity_rad_s": _between(1e-3, 1e5),
        "rotor_radius_m": _between(1e-3, 1e2),
        "induced_power_correction": _up_to(10.0),
        "weight_n": _between(1e-6, 1e7),
        "fuselage_drag_ratio": _up_to(100.0),
        "vertical_model": Options(VERTICAL_MODELS),
    }

    def _check(self) -> None:
        # a positive, finite parameter can still overflow the derived powers (Omega^3 R^3)
        for name in ("blade_profile_power_w", "induced_power_w", "mean_induced_velocity_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise invalid(name, value, "finite and positive (a parameter is out of range)")

    @property
    def blade_profile_power_w(self) -> float:
        """P0 = (delta / 8) rho s A Omega^3 R^3, W: blade profile power in hover."""
        return (
            self.profile_drag_coefficient
            / 8.0
            * self.air_density_kg_m3
            * self.rotor_solidity
            * self.rotor_disc_area_m2
            * self.blade_angular_velocity_rad_s**3
            * self.rotor_radius_m**3
        )

    @property
    def induced_power_w(self) -> float:
        """Pi = (1 + k) W^1.5 / sqrt(2 rho A), W: induced power in hover."""
        return (
            (1.0 + self.induced_power_correction)
            * self.weight_n**1.5
            / math.sqrt(2.0 * self.air_density_kg_m3 * self.rotor_disc_area_m2)
        )

    @property
    def tip_speed_mps(self) -> float:
        """U_tip = Omega R, m/s: tip speed of the rotor blade."""
        return self.blade_angular_velocity_rad_s * self.rotor_radius_m

    @property
    def mean_induced_velocity_mps(self) -> float:
        """v0 = sqrt(W / (2 rho A)), m/s: mean rotor induced velocity in hover."""
        return math.sqrt(self.weight_n / (2.0 * self.air_density_kg_m3 * self.rotor_disc_area_m2))

    @property
    def hover_power_w(self) -> float:
        """P0 + Pi, W: the power of Eq. (12) at V = 0."""
        return self.blade_profile_power_w + self.induced_power_w


_CONFIG = InstanceOf(RotaryWingConfig)


def _config(config: Any) -> RotaryWingConfig:
    return RotaryWingConfig() if config is None else validate("config", config, _CONFIG)


def _check_speeds(name: str, speed_mps: np.ndarray, cause: str = "") -> None:
    """Refuse the first speed beyond :data:`MAX_SPEED_MPS` in magnitude, naming it."""
    fast = np.flatnonzero(np.abs(speed_mps).ravel() > MAX_SPEED_MPS)
    if fast.size:
        i = int(fast[0])
        where = f"{name}[{i}]" if speed_mps.ndim else name
        raise invalid(
            where,
            float(speed_mps.ravel()[i]),
            f"at most {MAX_SPEED_MPS:g} m/s in magnitude (MAX_SPEED_MPS){cause}",
        )


def _level_power(v2: Array, cfg: RotaryWingConfig, xp: Namespace) -> Array:
    """Eq. (12) at the squared horizontal speed ``v2`` (m^2/s^2), element-wise."""
    p0, pi, utip = cfg.blade_profile_power_w, cfg.induced_power_w, cfg.tip_speed_mps
    v0 = cfg.mean_induced_velocity_mps
    blade = p0 * (1.0 + 3.0 * v2 / utip**2)
    # sqrt(1 + x^2) - x with x = V^2 / (2 v0^2), written as 1 / (sqrt(1 + x^2) + x): the
    # same value without the cancellation at high speed
    x = v2 / (2.0 * v0**2)
    induced = pi * xp.sqrt(1.0 / (xp.sqrt(1.0 + x * x) + x))
    # V^3 as V^2 sqrt(V^2): numpy gives the bits of V^2 V (sqrt(V * V) is V exactly in
    # binary floating point), and the law needs V^2 only, which is smooth in the positions
    parasite = 0.5 * cfg.fuselage_drag_ratio * cfg.air_density_kg_m3
    return (
        blade
        + induced
        + parasite * (cfg.rotor_solidity * cfg.rotor_disc_area_m2 * v2 * xp.sqrt(v2))
    )


def level_flight_power_w(speed_mps: Any, config: RotaryWingConfig | None = None) -> Any:
    """Propulsion power (W) in straight level flight at ``speed_mps`` (Zeng 2019, Eq. (12)).

    P(V) = P0 (1 + 3 V^2 / U_tip^2) + Pi (sqrt(1 + V^4 / (4 v0^4)) - V^2 / (2 v0^2))^(1/2)
    + d0 rho s A V^3 / 2, element-wise; a scalar gives a float. Speeds must be finite and
    non-negative.

    >>> p = level_flight_power_w([0.0, 10.0, 18.0, 30.0])
    >>> p.round(1).tolist()
    [168.5, 126.0, 159.0, 356.3]
    """
    cfg = _config(config)
    v = as_float_array("speed_mps", speed_mps)
    if np.any(v < 0):
        raise ValueError("speed_mps must be non-negative")
    _check_speeds("speed_mps", v)
    power = _level_power(v * v, cfg, np)
    return float(power) if power.ndim == 0 else power


def _vertical_power(
    vz: Array, cfg: RotaryWingConfig, xp: Namespace, climb_smoothing_mps: float = 0.0
) -> Array:
    """The gravity term of ``cfg.vertical_model`` at the vertical speed ``vz`` (m/s)."""
    if cfg.vertical_model == "none":
        return xp.zeros_like(vz)
    if cfg.vertical_model == "climb_only":
        if climb_smoothing_mps > 0:  # max(v, 0) < 0.5 (v + sqrt(v^2 + w^2)) <= max(v, 0) + w / 2
            w2 = climb_smoothing_mps * climb_smoothing_mps
            return cfg.weight_n * (0.5 * (vz + xp.sqrt(vz * vz + w2)))
        return cfg.weight_n * xp.maximum(vz, 0.0)
    return cfg.weight_n * vz


def vertical_power_w(vertical_speed_mps: Any, config: RotaryWingConfig | None = None) -> Any:
    """Power (W) added by vertical motion at ``vertical_speed_mps`` (positive: climbing).

    ``climb_only``: W max(v_z, 0); ``signed``: W v_z (negative when descending; the slot
    total is floored at 0 by :func:`slot_energy_j`); ``none``: 0.

    >>> vertical_power_w([-2.0, 0.0, 1.5]).tolist()
    [0.0, 0.0, 30.0]
    >>> vertical_power_w(-2.0, RotaryWingConfig(vertical_model="signed"))
    -40.0
    """
    cfg = _config(config)
    vz = as_float_array("vertical_speed_mps", vertical_speed_mps)
    _check_speeds("vertical_speed_mps", vz)
    power = _vertical_power(vz, cfg, np)
    return float(power) if power.ndim == 0 else power


def slot_power_w(
    horizontal_speed2_m2_s2: Array,
    vertical_speed_mps: Array,
    config: RotaryWingConfig,
    *,
    xp: Namespace = np,
    climb_smoothing_mps: float = 0.0,
) -> Array:
    """Propulsion power (W) of a slot flown at constant velocity: the one law of the module.

    Eq. (12) at the squared horizontal speed ``horizontal_speed2_m2_s2`` (V^2, m^2/s^2)
    plus the gravity term of ``config.vertical_model`` at ``vertical_speed_mps`` (v_z,
    positive climbing), floored at 0; element-wise, both arguments of one shape (or
    broadcastable). Written over the array namespace ``xp`` (numpy, or the CasADi one of
    ``baselines.casadi_ops``, as the laws of :mod:`mapopt.channel`), so the receding
    horizon's NLP differentiates this very formula. Its argument is V^2, not V, because
    V^2 is smooth in the positions where V is not (hover); the NLP adds a small floor
    under V^2, since V^3 = V^2 sqrt(V^2) still has no second derivative at 0.
    ``climb_smoothing_mps`` w > 0 replaces the kink of ``climb_only``, W max(v_z, 0), by
    W (v_z + sqrt(v_z^2 + w^2)) / 2, above it by at most W w / 2 (at v_z = 0) and by
    about W w^2 / (4 |v_z|) away from 0; 0 (the default) is the exact law. No input
    checks: it is a kernel evaluated over numpy and CasADi symbols, public but out of
    ``__all__``; its validated entry points are :func:`slot_energy_j` (which checks its
    positions and duration) and ``baselines.receding_horizon`` (validated settings);
    ``tests/test_kernels.py`` checks finite in-range inputs give a finite power.

    >>> cfg = RotaryWingConfig()
    >>> round(float(slot_power_w(100.0, 2.0, cfg)), 1)  # 10 m/s level, 2 m/s climb
    166.0
    >>> round(float(slot_power_w(0.0, 0.0, cfg, climb_smoothing_mps=0.1)), 2)  # hover + W w/2
    169.48
    """
    v2 = xp.asarray(horizontal_speed2_m2_s2, dtype=float)
    vz = xp.asarray(vertical_speed_mps, dtype=float)
    power = _level_power(v2, config, xp) + _vertical_power(vz, config, xp, climb_smoothing_mps)
    return xp.maximum(power, 0.0)


def slot_energy_j(
    positions_m: Any, slot_duration_s: float, config: RotaryWingConfig | None = None
) -> np.ndarray:
    """Propulsion energy (J) of every MAP in every slot, shape (..., T, M).

    ``positions_m`` holds the MAPs' positions at the slot boundaries, shape (T+1, M, 3)
    or (B, T+1, M, 3), in metres. Slot t moves each MAP from row t to row t+1 at constant
    velocity: its horizontal speed (horizontal distance / ``slot_duration_s``) enters
    Eq. (12) and its vertical speed the gravity term of ``config.vertical_model``; the
    energy is the sum times ``slot_duration_s``, floored at 0.

    >>> path = np.array([[[0.0, 0.0, 100.0]], [[10.0, 0.0, 100.0]], [[10.0, 0.0, 102.0]]])
    >>> slot_energy_j(path, 1.0).round(1).tolist()  # 10 m/s level, then a 2 m/s climb
    [[126.0], [208.5]]
    """
    cfg = _config(config)
    duration = validate("slot_duration_s", slot_duration_s, _SLOT_DURATION)
    pos = as_float_array("positions_m", positions_m, shape_tail=(3,))
    if pos.ndim not in (3, 4):
        raise ValueError(
            f"positions_m must have shape (T+1, M, 3) or (B, T+1, M, 3), got {pos.shape}"
        )
    if pos.shape[-3] < 2:
        raise ValueError(f"positions_m needs at least 2 time rows (one slot), got {pos.shape}")
    if np.any(np.abs(pos) > MAX_COORDINATE_M):
        raise ValueError(
            f"positions_m must lie within +-{MAX_COORDINATE_M:g} m on every axis (MAX_COORDINATE_M)"
        )
    step = np.diff(pos, axis=-3)  # (..., T, M, 3)
    horizontal = np.hypot(step[..., 0], step[..., 1]) / duration
    vertical = step[..., 2] / duration
    return slot_power_w(horizontal * horizontal, vertical, cfg) * duration


def energy_per_map_kj(
    positions_m: Any, slot_duration_s: float, config: RotaryWingConfig | None = None
) -> np.ndarray:
    """Total propulsion energy (kJ) of every MAP over the trajectory, shape (..., M).

    The sum over slots of :func:`slot_energy_j`, divided by 1000; with a batch axis the
    result is (B, M).

    >>> energy_per_map_kj(np.zeros((11, 2, 3)), 1.0).round(3).tolist()  # 10 s of hover
    [1.685, 1.685]
    """
    return slot_energy_j(positions_m, slot_duration_s, config).sum(axis=-2) / 1000.0
