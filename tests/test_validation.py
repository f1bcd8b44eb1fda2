"""mapopt.validation: the constraint objects, their messages, and the bugs they fixed in configs."""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import pkgutil
from fractions import Fraction

import numpy as np
import pytest

from mapopt import ScenarioConfig, evaluate_snapshot
from mapopt.config import (
    MAX_LATTICE_STEPS,
    POISSON_LAM_MAX,
    MBSConfig,
    TrafficConfig,
)
from mapopt.kinematics import lattice_axes, random_deployment
from mapopt.scenario import draw_demands
from mapopt.validation import (
    MAX_COORDINATE_M,
    MAX_DEMAND_BPS,
    AnyOf,
    Boolean,
    InstanceOf,
    Integer,
    Optional,
    Options,
    Real,
    Validated,
    Vector,
    as_generator,
    check_int,
    invalid,
    validate,
    validate_fields,
)

# ---------------------------------------------------------------------------
# the constraints, table-driven
# ---------------------------------------------------------------------------

ACCEPTED = [
    # (constraint, value, stored value, stored type)
    (Integer(1, None), 3, 3, int),
    (Integer(1, None), np.int64(3), 3, int),
    (Integer(0, 6), np.uint8(6), 6, int),
    (Integer(0, 6), np.array(2), 2, int),
    (Integer(None, None), -(10**30), -(10**30), int),
    (Real(0, None), np.float32(200), 200.0, float),
    (Real(0, None), np.float64(0.5), 0.5, float),
    (Real(0, None), np.int32(7), 7, int),
    (Real(0, None), 7, 7, int),  # an int stays an int: configs serialise as before
    (Real(0, None), Fraction(1, 4), 0.25, float),
    (Real(0, None), np.array(2.5), 2.5, float),
    (Real(0, 1), 0, 0, int),
    (Real(0, 1), 1.0, 1.0, float),
    (Real(0, None, closed="neither", allow_inf=True), math.inf, math.inf, float),
    (Real(None, None, allow_inf=True), -np.inf, -math.inf, float),
    (Boolean(), True, True, bool),
    (Boolean(), np.bool_(False), False, bool),
    (Options(("full", "shared")), "shared", "shared", str),
    (Options(("full", "shared")), np.str_("full"), "full", str),
    (Vector(2, Real()), [1.5, 2], (1.5, 2), tuple),
    (Vector(2, Real()), (np.float32(1.5), np.int64(2)), (1.5, 2), tuple),
    (Vector(2, Real()), np.array([1.0, 2.0]), (1.0, 2.0), tuple),
    (Vector(None, Integer(0, None)), [], (), tuple),
    (Optional(Integer(1, None)), None, None, type(None)),
    (Optional(Integer(1, None)), np.int16(4), 4, int),
    (AnyOf(Options(("auto",)), Integer(1, None)), "auto", "auto", str),
    (AnyOf(Options(("auto",)), Integer(1, None)), 5, 5, int),
]


@pytest.mark.parametrize(("constraint", "value", "stored", "kind"), ACCEPTED)
def test_accepted_values_are_normalised_to_python_types(constraint, value, stored, kind):
    out = validate("x", value, constraint)
    assert type(out) is kind
    assert out == stored
    if kind is tuple:
        assert all(type(v) in (int, float) for v in out)
    json.dumps(out)  # plain Python: serialisable


REFUSED = [
    (Integer(1, None), 0),
    (Integer(1, None), True),  # bools are not numbers
    (Integer(1, None), np.bool_(True)),
    (Integer(1, None), 3.0),  # an integral float is still a float
    (Integer(1, None), "3"),
    (Integer(1, None), None),
    (Integer(1, None), np.array([3])),
    (Integer(0, 6), 7),
    (Real(0, None), True),
    (Real(0, None), False),
    (Real(0, None), "50"),  # strings are not numbers
    (Real(0, None), 1 + 0j),  # nor complex numbers
    (Real(0, None), np.complex128(1)),
    (Real(0, None), math.nan),
    (Real(0, None), np.float32("nan")),
    (Real(0, None), math.inf),  # inf only where allow_inf
    (Real(0, None), 10**400),  # beyond the float range
    (Real(0, None), -1e-300),
    (Real(0, None), None),
    (Real(0, None), [1.0]),
    (Real(0, None, closed="neither"), 0.0),
    (Real(0, 180, closed="neither"), 180),
    (Real(0, 1, closed="left"), 1),
    (Real(0, 1, closed="right"), 0),
    (Real(0, None, closed="neither", allow_inf=True), -math.inf),
    (Real(0, 10, allow_inf=True), math.inf),  # inf above a finite upper bound
    (Boolean(), 1),
    (Boolean(), "True"),
    (Boolean(), None),
    (Options(("full", "shared")), "bogus"),
    (Options(("full", "shared")), ["full"]),
    (Options(("full", "shared")), np.array(["full", "shared"])),
    (Options(("full", "shared")), None),
    (Options((1, 2)), True),  # True == 1, but it is not the option 1
    (Options((1, 2)), "1"),
    (Vector(2, Real()), (1.0, 2.0, 3.0)),
    (Vector(2, Real()), (1.0, math.nan)),
    (Vector(2, Real()), (1.0, True)),
    (Vector(2, Real()), "ab"),  # a string is not a vector
    (Vector(2, Real()), {1.0, 2.0}),  # nor is an (unordered) set
    (Vector(2, Real()), np.zeros((1, 2))),
    (Vector(2, Real()), 3.0),
    (Optional(Integer(1, None)), 0),
    (InstanceOf(np.random.Generator), 42),
    (AnyOf(Options(("auto",)), Integer(1, None)), 0),
]


@pytest.mark.parametrize(("constraint", "value"), REFUSED)
def test_refused_values_name_argument_value_and_allowed(constraint, value):
    with pytest.raises(ValueError) as err:
        validate("some.arg", value, constraint)
    assert str(err.value) == f"some.arg={value!r} is invalid: must be {constraint.describe()}"


@pytest.mark.parametrize(
    ("constraint", "text"),
    [
        (Integer(1, None), "an integer in [1, inf]"),
        (Integer(0, 6), "an integer in [0, 6]"),
        (Integer(None, 0), "an integer in [-inf, 0]"),
        (Integer(), "an integer"),
        (Real(), "a finite number"),
        (Real(0, None), "a finite number in [0, inf)"),
        (Real(0, None, closed="neither"), "a finite number in (0, inf)"),
        (Real(0, None, closed="neither", allow_inf=True), "a number in (0, inf]"),
        (Real(-50, 90), "a finite number in [-50, 90]"),
        (Real(0, 180, closed="neither"), "a finite number in (0, 180)"),
        (Real(0, 100, closed="right"), "a finite number in (0, 100]"),
        (Real(0, 1, closed="left"), "a finite number in [0, 1)"),
        (Boolean(), "True or False"),
        (Options(("a", "b")), "one of a, b"),
        (Options((1, None)), "one of 1, None"),
        (Vector(2, Real()), "a list or tuple of 2 finite numbers"),
        (Vector(None, Real(0, 1)), "a list or tuple of finite numbers in [0, 1]"),
        (Optional(Vector(2, Real())), "None or a list or tuple of 2 finite numbers"),
        (InstanceOf(MBSConfig), "a MBSConfig"),
        (InstanceOf((int, str)), "a int or a str"),
        (InstanceOf(dict, "a mapping"), "a mapping"),
        (AnyOf(Options(("auto",)), Integer(1, None)), "one of auto or an integer in [1, inf]"),
    ],
)
def test_descriptions(constraint, text):
    assert constraint.describe() == text


def test_real_refuses_an_unknown_closed_argument():
    with pytest.raises(ValueError, match="closed='both ends'"):
        Real(0, 1, closed="both ends")  # type: ignore[arg-type]


def test_invalid_is_the_one_message_format():
    err = invalid("n_maps", np.int64(0), "an integer in [1, inf]")
    assert isinstance(err, ValueError)
    assert str(err) == "n_maps=np.int64(0) is invalid: must be an integer in [1, inf]"


def test_check_int_and_as_generator():
    assert check_int("seed", np.int64(4), 0) == 4 and type(check_int("seed", 4, 0)) is int
    for bad in (-1, True, 1.0, "1"):
        with pytest.raises(
            ValueError, match=r"^seed=.* is invalid: must be an integer in \[0, 9\]"
        ):
            check_int("seed", bad, 0, 9)
    gen = np.random.default_rng(0)
    assert as_generator("rng", gen) is gen and as_generator("rng", None) is None
    for bad in (0, np.random.RandomState(0), "rng"):
        with pytest.raises(ValueError, match=r"^rng=.* must be None or a numpy\.random\.Generator"):
            as_generator("rng", bad)


# ---------------------------------------------------------------------------
# validate_fields and the Validated mixin
# ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Antenna(Validated):
    gain_dbi: float = 8.0
    elements: int = 4
    offset_m: tuple[float, float] | None = None
    _parameter_constraints = {
        "gain_dbi": Real(-50, 60),
        "elements": Integer(1, 64),
        "offset_m": Optional(Vector(2, Real())),
    }

    def _check(self) -> None:
        if self.elements > 8 and self.gain_dbi < 0:
            raise invalid("gain_dbi", self.gain_dbi, ">= 0 with more than 8 elements")


def test_validated_mixin_normalises_a_frozen_dataclass():
    a = _Antenna(gain_dbi=np.float32(2.5), elements=np.int64(8), offset_m=[1, np.float64(2)])
    assert (a.gain_dbi, a.elements, a.offset_m) == (2.5, 8, (1, 2.0))
    assert type(a.gain_dbi) is float and type(a.elements) is int and type(a.offset_m) is tuple
    assert a == _Antenna(2.5, 8, (1, 2.0)) and hash(a) == hash(_Antenna(2.5, 8, (1, 2.0)))
    assert "_parameter_constraints" not in {f.name for f in dataclasses.fields(a)}
    with pytest.raises(
        ValueError, match=r"^elements=65 is invalid: must be an integer in \[1, 64\]$"
    ):
        _Antenna(elements=65)
    with pytest.raises(ValueError, match=r"^gain_dbi=-1\.0 is invalid: must be >= 0 with more"):
        _Antenna(gain_dbi=-1.0, elements=9)  # the cross-field check runs after the table


def test_validate_fields_prefixes_names():
    a = _Antenna()
    object.__setattr__(a, "elements", 0)
    with pytest.raises(ValueError, match=r"^radio\.elements=0 is invalid"):
        validate_fields(a, _Antenna._parameter_constraints, prefix="radio.")


def _validated_classes() -> list[type]:
    """Every Validated dataclass of the four packages (so a new one is checked without a list)."""
    for package in ("mapopt", "baselines", "learned", "evaluation"):
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, prefix=f"{package}."):
            importlib.import_module(info.name)
    found, todo = [], list(Validated.__subclasses__())
    while todo:
        cls = todo.pop()
        todo.extend(cls.__subclasses__())
        if dataclasses.is_dataclass(cls) and cls.__module__.split(".")[0] in (
            "mapopt",
            "baselines",
            "learned",
            "evaluation",
        ):
            found.append(cls)
    return sorted(set(found), key=lambda c: (c.__module__, c.__name__))


VALIDATED = _validated_classes()


def test_the_discovery_finds_the_settings_of_every_layer():
    names = {c.__name__ for c in VALIDATED}
    expected = {"ScenarioConfig", "MBSConfig", "RecedingHorizonSettings", "CentralizedSettings"}
    assert expected | {"TrainConfig", "PPOConfig", "ModelConfig", "StudySettings"} <= names


@pytest.mark.parametrize("cls", VALIDATED, ids=lambda c: f"{c.__module__}.{c.__name__}")
def test_every_field_has_a_constraint(cls):
    assert set(cls._parameter_constraints) == {f.name for f in dataclasses.fields(cls)}


def _numeric_fields():
    for cls in VALIDATED:
        default = cls()
        for name, constraint in cls._parameter_constraints.items():
            value = getattr(default, name)
            if isinstance(constraint, Optional):
                constraint = constraint.inner
            if isinstance(constraint, (Integer, Real)) and value is not None:
                yield pytest.param(cls, name, value, id=f"{cls.__name__}.{name}")


@pytest.mark.parametrize(("cls", "name", "value"), list(_numeric_fields()))
def test_numbers_accept_numpy_scalars_and_refuse_bools_and_strings(cls, name, value):
    numpy_value = np.int64(value) if isinstance(value, int) else np.float64(value)
    cfg = cls(**{name: numpy_value})
    assert getattr(cfg, name) == value and type(getattr(cfg, name)) is type(value)
    assert cfg == cls() and hash(cfg) == hash(cls())
    if hasattr(cfg, "to_dict"):
        json.dumps(cfg.to_dict())
    for bad in (True, str(value), complex(value)):
        with pytest.raises(ValueError, match=f"^{name}=.* is invalid: must be "):
            cls(**{name: bad})


# ---------------------------------------------------------------------------
# the reported bugs
# ---------------------------------------------------------------------------


def test_numpy_scalars_are_numbers_in_scenario_config():
    cfg = ScenarioConfig(n_maps=np.int64(3), area_size_m=np.float32(200))
    assert cfg == ScenarioConfig()
    assert type(cfg.n_maps) is int and type(cfg.area_size_m) is float
    assert json.dumps(cfg.to_dict()) == json.dumps(ScenarioConfig().to_dict())
    # and through replace, with dotted names
    cfg = ScenarioConfig().replace(n_ues=np.int32(10), **{"link.ue_height_m": np.float64(2.0)})
    assert (cfg.n_ues, cfg.link.ue_height_m) == (10, 2.0) and type(cfg.n_ues) is int


def test_bools_and_strings_are_not_numbers_in_scenario_config():
    with pytest.raises(
        ValueError, match=r"^n_maps=True is invalid: must be an integer in \[1, 1000000\]$"
    ):
        ScenarioConfig(n_maps=True)
    with pytest.raises(ValueError, match=r"^area_size_m='50' is invalid: must be a finite number"):
        ScenarioConfig(area_size_m="50")
    with pytest.raises(ValueError, match=r"^link\.fading=1 is invalid: must be True or False$"):
        ScenarioConfig().replace(**{"link.fading": 1})


def test_mbs_position_as_a_list_is_stored_as_a_tuple_and_evaluates():
    cfg = ScenarioConfig().replace(**{"mbs.position_xy_m": [20, 180.0]})
    assert cfg.mbs.position_xy_m == (20, 180.0) and isinstance(cfg.mbs.position_xy_m, tuple)
    assert cfg == ScenarioConfig().replace(**{"mbs.position_xy_m": (20, 180.0)})
    hash(cfg)  # a list inside made the frozen config unhashable
    res = evaluate_snapshot([[50, 50, 30]], [[50, 50], [180, 20]], [1e9, 1e9], cfg)
    assert res.serving.tolist() == [0, -1]
    assert MBSConfig(position_xy_m=np.array([1.0, 2.0])).position_xy_m == (1.0, 2.0)
    with pytest.raises(ValueError, match=r"^mbs\.position_xy_m=\[1\.0\] is invalid: must be None"):
        ScenarioConfig().replace(**{"mbs.position_xy_m": [1.0]})


@pytest.mark.parametrize("data", [[("n_maps", 3)], 3, "n_maps", None])
def test_from_dict_of_a_non_mapping_is_a_value_error(data):
    with pytest.raises(ValueError, match=r"^data=.* is invalid: must be a mapping"):
        ScenarioConfig.from_dict(data)


def test_poisson_mean_beyond_numpy_is_refused_at_the_door():
    rng = np.random.default_rng(0)
    # the bound is numpy's own: at it the draw works, just above it numpy refuses
    # (a unit of 1e-4 bit/s keeps the mean at the limit within MAX_DEMAND_BPS)
    at_limit = ScenarioConfig().replace(
        **{"traffic.demand_mean_bps": POISSON_LAM_MAX * 1e-4, "traffic.demand_unit_bps": 1e-4}
    )
    assert np.all(draw_demands(rng, (3,), at_limit) > 0)
    with pytest.raises(ValueError, match="lam value too large"):
        rng.poisson(np.nextafter(POISSON_LAM_MAX, math.inf))
    with pytest.raises(ValueError, match=r"^traffic\.demand_mean_bps=1e\+25 is invalid"):
        ScenarioConfig().replace(**{"traffic.demand_mean_bps": 1e25})
    with pytest.raises(ValueError, match=r"^demand_mean_bps=1e\+19 is invalid"):
        TrafficConfig(demand_mean_bps=1e19, demand_unit_bps=1.0)
    with pytest.raises(ValueError, match=r"^traffic\.demand_mean_bps=1000000000\.0 is invalid"):
        ScenarioConfig().replace(**{"traffic.demand_unit_bps": 1e-300})
    # constant demands never reach the Poisson draw: only the API's demand bound applies
    constant = TrafficConfig(demand_mean_bps=MAX_DEMAND_BPS, distribution="constant")
    assert constant.demand_mean_bps == MAX_DEMAND_BPS
    beyond = r"^demand_mean_bps=1e\+25 is invalid: must be .*1000000000000000\.0\]"
    with pytest.raises(ValueError, match=beyond):
        TrafficConfig(demand_mean_bps=1e25, distribution="constant")


def test_a_lattice_too_large_to_deploy_on_is_refused_at_the_door():
    step = 1.0  # the widest zone is both MAX_LATTICE_STEPS steps and MAX_COORDINATE_M wide
    assert MAX_LATTICE_STEPS * step == MAX_COORDINATE_M
    widest = ScenarioConfig(area_size_m=MAX_LATTICE_STEPS * step, step_m=step)
    xs, _, _ = lattice_axes(widest)
    assert xs.size == MAX_LATTICE_STEPS + 1
    assert random_deployment(np.random.default_rng(0), 1, 3, widest).shape == (1, 3, 3)
    for changes, field in [
        ({"step_m": 1e-5}, "area_size_m"),
        ({"area_size_m": 1e6, "step_m": 0.5}, "area_size_m"),
        ({"max_altitude_m": 1e6, "step_m": 0.5}, "max_altitude_m"),
    ]:
        with pytest.raises(ValueError, match=f"^{field}=.* is invalid: .*step_m"):
            ScenarioConfig().replace(**changes)
    # beyond the API's coordinate bound the zone is refused whatever step_m
    for changes, field in [
        ({"area_size_m": 1e12, "step_m": 1e6}, "area_size_m"),
        ({"max_altitude_m": 1e9, "step_m": 1e6}, "max_altitude_m"),
        ({"mbs.position_xy_m": (2e6, 0.0)}, "mbs.position_xy_m"),
    ]:
        with pytest.raises(ValueError, match=rf"^{field}=.* is invalid: .*1000000\.0\]"):
            ScenarioConfig().replace(**changes)
