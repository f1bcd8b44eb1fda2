"""Input checks of the public API: one idiom, each failure a ValueError naming the argument.

A check is a *constraint* object; :func:`validate` applies one to one value and
returns the value normalised to a plain Python type (``int``, ``float``,
``bool``, ``str``, ``tuple``), so that stored settings compare, hash and
serialise to JSON exactly like hand-typed ones. A frozen dataclass declares a
table ``{field name: constraint}`` (as scikit-learn's ``_parameter_constraints``)
and inherits :class:`Validated`, whose ``__post_init__`` applies it; checks that
relate two fields go in ``_check`` and raise :func:`invalid`, so that every
message reads alike::

    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Antenna(Validated):
    ...     gain_dbi: float = 8.0
    ...     elements: int = 4
    ...     offset_m: tuple[float, float] = (0.0, 0.0)
    ...     _parameter_constraints = {
    ...         "gain_dbi": Real(-50, 60),
    ...         "elements": Integer(1, None),
    ...         "offset_m": Vector(2, Real()),
    ...     }
    ...     def _check(self) -> None:
    ...         if self.elements > 64 and self.gain_dbi < 0:
    ...             raise invalid("gain_dbi", self.gain_dbi, ">= 0 with more than 64 elements")
    >>> import numpy as np
    >>> Antenna(elements=np.int64(8), offset_m=[1, 2.5])
    Antenna(gain_dbi=8.0, elements=8, offset_m=(1, 2.5))
    >>> Antenna(elements=0)
    Traceback (most recent call last):
    ...
    ValueError: elements=0 is invalid: must be an integer in [1, inf]

Outside dataclasses, ``validate("rng_seed", seed, Integer(0, None))`` checks one
argument and returns it normalised.

The rules: numpy scalars (and 0-d arrays) are numbers, ``bool`` is not;
strings and complex numbers are not numbers; NaN is never a number; vectors may
be lists, tuples or 1-d arrays and are stored as tuples. A ``Real`` keeps an
``int`` as ``int`` (``np.int64(3)`` becomes ``3``, ``np.float32(2)`` becomes
``2.0``), so configurations written with ints serialise as before; an int beyond
+-2**53 (:data:`MAX_EXACT_INT`) becomes a float, since numpy cannot compute with an int
beyond int64.

The constraints and helpers check their own arguments too (a bound that is not a
number, a class that is not a class, a table that is not a mapping): a TypeError or
ValueError naming that argument, at construction, so that a mistake in a table shows up
when its module is imported, not as an AttributeError from deep inside a later check.
These checks are a few ``isinstance`` tests each: configurations are built often.

Sizes: :func:`check_memory` refuses, before anything is allocated, a request whose
estimated working memory exceeds what the machine has available, with the estimate in
the message (as the command line does before a sweep).
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Mapping
from typing import Any, ClassVar, Literal

import numpy as np

__all__ = [
    "AnyOf",
    "Boolean",
    "Constraint",
    "InstanceOf",
    "Integer",
    "MAX_COORDINATE_M",
    "MAX_DEMAND_BPS",
    "MAX_EXACT_INT",
    "Optional",
    "Options",
    "REJECT",
    "Real",
    "Validated",
    "Vector",
    "as_demands",
    "as_float_array",
    "as_generator",
    "as_positions",
    "available_memory_bytes",
    "check_int",
    "check_memory",
    "invalid",
    "invalid_type",
    "validate",
    "validate_fields",
]


class _Rejected:
    """Sentinel: what a constraint's ``convert`` returns for a value it refuses."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "<REJECT>"


REJECT: Any = _Rejected()


def invalid(name: str, value: Any, allowed: str) -> ValueError:
    """The library's message for a refused value: raise what this returns.

    >>> invalid("n_maps", 0, "an integer in [1, inf]")
    ValueError('n_maps=0 is invalid: must be an integer in [1, inf]')
    """
    return ValueError(f"{name}={value!r} is invalid: must be {allowed}")


def invalid_type(name: str, value: Any, allowed: str) -> TypeError:
    """:func:`invalid`'s message as a ``TypeError``: for an object of the wrong kind
    (a planner without ``act``), where no value of that kind could be right.

    >>> invalid_type("planner", None, "a Planner")
    TypeError('planner=None is invalid: must be a Planner')
    """
    return TypeError(f"{name}={value!r} is invalid: must be {allowed}")


def _scalar(value: Any) -> Any:
    """A 0-d numpy array as its scalar; anything else unchanged."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return value[()]
    return value


def _is_bool(value: Any) -> bool:
    return isinstance(value, (bool, np.bool_))


def _int_bound(name: str, bound: Any) -> int | None:
    """``bound`` of an :class:`Integer` (or :func:`check_int`): None or an integer."""
    if bound is None:
        return None
    bound = _scalar(bound)
    if _is_bool(bound) or not isinstance(bound, numbers.Integral):
        raise invalid_type(name, bound, "None (no bound) or an integer")
    return int(bound)


def _real_bound(name: str, bound: Any) -> Any:
    """``bound`` of a :class:`Real`: None or a finite number, kept as given (so that
    :meth:`Real.describe` prints it as written)."""
    if bound is None:
        return None
    bound = _scalar(bound)
    if _is_bool(bound) or not isinstance(bound, numbers.Real):
        raise invalid_type(name, bound, "None (no bound) or a finite number")
    # an int is finite (float() of one beyond the float range would overflow)
    if not isinstance(bound, numbers.Integral) and not math.isfinite(float(bound)):
        raise invalid(name, bound, "None (no bound) or a finite number")
    return bound


def _check_order(lo: Any, hi: Any) -> None:
    if lo is not None and hi is not None and lo > hi:
        raise invalid("hi", hi, f"None or >= lo={lo!r}")


def _check_constraint(name: str, value: Any) -> None:
    if not isinstance(value, Constraint):
        raise invalid_type(name, value, "a Constraint (Integer, Real, Options, ...)")


class Constraint:
    """What a value may be: :meth:`convert` normalises or refuses, :meth:`describe` says."""

    def convert(self, value: Any) -> Any:
        """The value normalised to a plain Python type, or ``REJECT``."""
        raise NotImplementedError

    def describe(self) -> str:
        """The allowed values, phrased to follow "must be"."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"<{type(self).__name__}: {self.describe()}>"


def _bound_text(bound: float | None, sign: str) -> str:
    return f"{sign}inf" if bound is None else f"{bound}"


class Integer(Constraint):
    """An integer (Python or numpy, not bool) in [lo, hi]; None is an open end.

    >>> Integer(1, None).describe(), Integer(0, 6).convert(np.int32(3))
    ('an integer in [1, inf]', 3)
    """

    def __init__(self, lo: int | None = None, hi: int | None = None) -> None:
        lo, hi = _int_bound("lo", lo), _int_bound("hi", hi)
        _check_order(lo, hi)
        self.lo, self.hi = lo, hi

    def convert(self, value: Any) -> Any:
        value = _scalar(value)
        if _is_bool(value) or not isinstance(value, numbers.Integral):
            return REJECT
        value = int(value)
        if (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
            return REJECT
        return value

    def describe(self) -> str:
        if self.lo is None and self.hi is None:
            return "an integer"
        return f"an integer in [{_bound_text(self.lo, '-')}, {_bound_text(self.hi, '')}]"


#: Largest magnitude of an int that a :class:`Real` keeps as an int (2**53: every int up to
#: it is exact in a float); a larger one is stored as a float, because numpy refuses to
#: compute with a Python int beyond int64 (OverflowError) or loops over it as an object.
MAX_EXACT_INT = 2**53


class Real(Constraint):
    """A real number (int, float, numpy, not bool) between lo and hi; None is an open end.

    ``closed`` says which ends belong to the interval; ``allow_inf`` admits
    infinities that lie inside it. An ``int`` stays an ``int`` (beyond
    +-:data:`MAX_EXACT_INT` it becomes a ``float``); any other number becomes a ``float``.

    >>> Real(0, None, closed="neither").describe()
    'a finite number in (0, inf)'
    >>> Real(0, None, closed="neither", allow_inf=True).describe()
    'a number in (0, inf]'
    >>> Real(0, 1).convert(np.float32(0.5)), Real(0, 1).convert(1), Real(0, 1).convert(1.5)
    (0.5, 1, <REJECT>)
    """

    def __init__(
        self,
        lo: float | None = None,
        hi: float | None = None,
        *,
        closed: Literal["both", "left", "right", "neither"] = "both",
        allow_inf: bool = False,
    ) -> None:
        if not isinstance(closed, str) or closed not in ("both", "left", "right", "neither"):
            raise invalid("closed", closed, "one of both, left, right, neither")
        if not _is_bool(allow_inf):
            raise invalid_type("allow_inf", allow_inf, "True or False")
        lo, hi = _real_bound("lo", lo), _real_bound("hi", hi)
        _check_order(lo, hi)
        self.lo, self.hi, self.closed, self.allow_inf = lo, hi, closed, bool(allow_inf)

    def convert(self, value: Any) -> Any:
        value = _scalar(value)
        if _is_bool(value) or not isinstance(value, numbers.Real):
            return REJECT
        number: int | float = int(value) if isinstance(value, numbers.Integral) else float(value)
        try:
            finite = math.isfinite(number)
            if isinstance(number, int) and abs(number) > MAX_EXACT_INT:
                number = float(number)
        except OverflowError:  # an int beyond the float range
            return REJECT
        if math.isnan(number) or (not finite and not self.allow_inf):
            return REJECT
        lo_closed = self.closed in ("both", "left")
        hi_closed = self.closed in ("both", "right")
        if self.lo is not None and (number < self.lo or (not lo_closed and number == self.lo)):
            return REJECT
        if self.hi is not None and (number > self.hi or (not hi_closed and number == self.hi)):
            return REJECT
        return number

    def describe(self) -> str:
        kind = "a number" if self.allow_inf else "a finite number"
        if self.lo is None and self.hi is None:
            return kind + (" or +-inf" if self.allow_inf else "")
        if self.lo is None:
            left = "[" if self.allow_inf else "("
        else:
            left = "[" if self.closed in ("both", "left") else "("
        if self.hi is None:
            right = "]" if self.allow_inf else ")"
        else:
            right = "]" if self.closed in ("both", "right") else ")"
        return f"{kind} in {left}{_bound_text(self.lo, '-')}, {_bound_text(self.hi, '')}{right}"


class Boolean(Constraint):
    """True or False (``numpy.bool_`` included; 0 and 1 are not booleans)."""

    def convert(self, value: Any) -> Any:
        value = _scalar(value)
        return bool(value) if _is_bool(value) else REJECT

    def describe(self) -> str:
        return "True or False"


class Options(Constraint):
    """One of a fixed set of values (usually strings); the stored value is the option itself.

    >>> Options(("full", "shared")).describe()
    'one of full, shared'
    """

    def __init__(self, options: tuple[Any, ...]) -> None:
        # a string is iterable, but Options("full") would offer "f", "u", "l"
        if isinstance(options, (str, bytes)) or not hasattr(options, "__iter__"):
            raise invalid_type("options", options, "a tuple (or other iterable) of options")
        self.options = tuple(options)
        if not self.options:
            raise invalid("options", options, "a non-empty tuple of options")

    def convert(self, value: Any) -> Any:
        for option in self.options:
            # same kind only: "1" is not 1, True is not 1
            if isinstance(value, str) != isinstance(option, str):
                continue
            if _is_bool(value) != isinstance(option, bool):
                continue
            try:
                if value == option:
                    return option
            except (TypeError, ValueError):  # e.g. an array, whose == is elementwise
                return REJECT
        return REJECT

    def describe(self) -> str:
        return "one of " + ", ".join(o if isinstance(o, str) else repr(o) for o in self.options)


class InstanceOf(Constraint):
    """An instance of ``cls`` (or of one of a tuple of classes), kept as it is."""

    def __init__(self, cls: type | tuple[type, ...], description: str | None = None) -> None:
        classes = cls if isinstance(cls, tuple) else (cls,)
        if not classes or not all(isinstance(c, type) for c in classes):
            raise invalid_type("cls", cls, "a class or a non-empty tuple of classes")
        if description is not None and not isinstance(description, str):
            raise invalid_type("description", description, "None or a string")
        self.cls = cls
        if description is None:
            description = " or ".join(f"a {c.__name__}" for c in classes)
        self.description = description

    def convert(self, value: Any) -> Any:
        return value if isinstance(value, self.cls) else REJECT

    def describe(self) -> str:
        return self.description


class Optional(Constraint):
    """None, or a value that ``inner`` accepts."""

    def __init__(self, inner: Constraint) -> None:
        _check_constraint("inner", inner)
        self.inner = inner

    def convert(self, value: Any) -> Any:
        return None if value is None else self.inner.convert(value)

    def describe(self) -> str:
        return "None or " + self.inner.describe()


class AnyOf(Constraint):
    """A value that one of ``constraints`` accepts; the first that does normalises it."""

    def __init__(self, *constraints: Constraint) -> None:
        for i, constraint in enumerate(constraints):
            _check_constraint(f"constraints[{i}]", constraint)
        self.constraints = constraints

    def convert(self, value: Any) -> Any:
        for constraint in self.constraints:
            out = constraint.convert(value)
            if out is not REJECT:
                return out
        return REJECT

    def describe(self) -> str:
        return " or ".join(c.describe() for c in self.constraints)


class Vector(Constraint):
    """A list, tuple or 1-d array of ``length`` items (None: any length), stored as a tuple.

    >>> Vector(2, Real()).convert([1, np.float64(2.5)])
    (1, 2.5)
    >>> Vector(2, Real()).describe()
    'a list or tuple of 2 finite numbers'
    """

    def __init__(self, length: int | None, item: Constraint | None = None) -> None:
        self.length = _int_bound("length", length)
        if self.length is not None and self.length < 0:
            raise invalid("length", length, "None (any length) or an integer >= 0")
        if item is not None:
            _check_constraint("item", item)
        self.item = Real() if item is None else item

    def convert(self, value: Any) -> Any:
        if isinstance(value, np.ndarray):
            if value.ndim != 1:
                return REJECT
            value = value.tolist()
        if not isinstance(value, (list, tuple)):
            return REJECT
        if self.length is not None and len(value) != self.length:
            return REJECT
        out = tuple(self.item.convert(v) for v in value)
        return REJECT if any(v is REJECT for v in out) else out

    def describe(self) -> str:
        what = self.item.describe()
        # "a finite number in [0, 1]" -> "finite numbers in [0, 1]"
        for article in ("an ", "a "):
            if what.startswith(article):
                head, _, tail = what[len(article) :].partition(" in ")
                what = head + "s" + (f" in {tail}" if tail else "")
                break
        else:
            what = f"items each {what}"
        count = "" if self.length is None else f"{self.length} "
        return f"a list or tuple of {count}{what}"


def validate(name: str, value: Any, constraint: Constraint) -> Any:
    """``value`` normalised by ``constraint``; a ValueError naming ``name`` if refused.

    >>> validate("n_maps", np.int64(3), Integer(1))
    3
    >>> validate("mode", "bogus", Options(("full", "shared")))
    Traceback (most recent call last):
    ...
    ValueError: mode='bogus' is invalid: must be one of full, shared
    """
    # inline checks, no helper call: validate runs for every field of every config
    if not isinstance(constraint, Constraint):
        raise invalid_type("constraint", constraint, "a Constraint (Integer, Real, Options, ...)")
    if not isinstance(name, str):
        raise invalid_type("name", name, "a string (the argument's name)")
    out = constraint.convert(value)
    if out is REJECT:
        raise invalid(name, value, constraint.describe())
    return out


def validate_fields(obj: Any, table: Mapping[str, Constraint], prefix: str = "") -> None:
    """Validate the fields of ``obj`` named in ``table``, storing each normalised value.

    For frozen dataclasses too (the normalised value is written with
    ``object.__setattr__``). ``prefix`` (for example ``"link."``) is put before
    each field name in messages.
    """
    if not isinstance(prefix, str):
        raise invalid_type("prefix", prefix, "a string (put before each field name)")
    if type(table) is not dict and not isinstance(table, Mapping):  # dict: skip the ABC check
        raise invalid_type("table", table, "a mapping {field name: Constraint}")
    for field_name, constraint in table.items():
        if not isinstance(constraint, Constraint):
            raise invalid_type(f"table[{field_name!r}]", constraint, "a Constraint")
        try:
            value = getattr(obj, field_name)
        except (AttributeError, TypeError):  # TypeError: a field name that is not a str
            if not isinstance(field_name, str):
                raise invalid_type("table", table, "a mapping with str keys") from None
            raise invalid_type(
                "obj", obj, f"an object with the field {field_name!r} named in table"
            ) from None
        out = constraint.convert(value)
        if out is REJECT:
            raise invalid(prefix + field_name, value, constraint.describe())
        if out is not value:
            object.__setattr__(obj, field_name, out)


class Validated:
    """Mixin of (frozen) dataclasses: ``__post_init__`` validates every field in the table.

    Subclasses set ``_parameter_constraints`` (a plain class attribute, so not a
    dataclass field) and may override ``_check`` for checks across fields,
    which run after every field has been normalised.
    """

    _parameter_constraints: ClassVar[Mapping[str, Constraint]] = {}

    def __post_init__(self) -> None:
        validate_fields(self, self._parameter_constraints)
        self._check()

    def _check(self) -> None:
        """Checks relating several fields: raise :func:`invalid` naming the field at fault."""


# -- arrays ---------------------------------------------------------------------------
#: Largest |coordinate| of a position the API accepts, metres (1000 km): far beyond any
#: zone, and small enough that squared distances, path losses and their powers stay well
#: inside the float range (beyond about 1e154 m a squared distance overflows to inf and the
#: MBS link's 0 x inf gives a NaN sum-rate). ScenarioConfig keeps its zone inside it.
MAX_COORDINATE_M = 1e6
#: Largest demand of one UE the API accepts, bit/s (1 Pbit/s, 10^6 times the paper's mean):
#: sums of demands over any count of UEs stay finite (at 1e307 they overflow to inf).
MAX_DEMAND_BPS = 1e15

# dtype kinds of a numeric array: signed, unsigned, float. Booleans, complex numbers,
# strings, bytes, dates and objects are refused, not converted (as the scalar rules).
_NUMERIC_KINDS = "iuf"


def _numeric_object_item(item: Any) -> bool:
    return isinstance(item, numbers.Real) and not _is_bool(item)


def as_float_array(name: str, value: Any, *, shape_tail: tuple[int, ...] = ()) -> np.ndarray:
    """A finite float array whose trailing dimensions equal ``shape_tail``.

    Integers and reals only, as the scalar rules: strings (``"50"``), bytes, booleans
    and complex numbers are refused, not converted.

    >>> as_float_array("x", [1, 2.5]).tolist()
    [1.0, 2.5]
    >>> as_float_array("x", ["50"])
    Traceback (most recent call last):
    ...
    ValueError: x must be a numeric array (integers or reals), got an array of str_
    """
    if type(shape_tail) is not tuple or shape_tail:
        _check_shape_tail(shape_tail)
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):  # e.g. ragged nested lists
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from None
    kind = raw.dtype.kind
    if kind == "O":
        bad = [v for v in raw.ravel().tolist() if not _numeric_object_item(v)]
        if bad:
            raise ValueError(
                f"{name} must be a numeric array (integers or reals), got an item {bad[0]!r}"
            )
    elif kind not in _NUMERIC_KINDS:
        raise ValueError(
            f"{name} must be a numeric array (integers or reals), "
            f"got an array of {raw.dtype.type.__name__}"
        )
    try:
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from None
    if shape_tail and arr.shape[arr.ndim - len(shape_tail) :] != shape_tail:
        raise ValueError(
            f"{name} must have shape (..., {', '.join(map(str, shape_tail))}), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _check_shape_tail(shape_tail: Any) -> None:
    if not isinstance(shape_tail, tuple) or not all(
        isinstance(n, numbers.Integral) and not _is_bool(n) for n in shape_tail
    ):
        raise invalid_type("shape_tail", shape_tail, "a tuple of integers (trailing dimensions)")
    if any(n < 0 for n in shape_tail):
        raise invalid("shape_tail", shape_tail, "a tuple of integers >= 0")


def as_positions(name: str, value: Any, *, default_height_m: float | None = None) -> np.ndarray:
    """An (N, 3) array of finite positions in metres; (N, 2) gets ``default_height_m``.

    Every coordinate lies within +-:data:`MAX_COORDINATE_M`; the first row beyond is
    named in the message.
    """
    arr = as_float_array(name, value)
    if arr.ndim == 2 and arr.shape[1] == 2 and default_height_m is not None:
        arr = np.concatenate([arr, np.full((arr.shape[0], 1), default_height_m)], axis=1)
    if arr.ndim != 2 or arr.shape[1] != 3:
        allowed = "(N, 3)" if default_height_m is None else "(N, 3) or (N, 2)"
        raise ValueError(f"{name} must have shape {allowed}, got {arr.shape}")
    far = np.flatnonzero(np.any(np.abs(arr) > MAX_COORDINATE_M, axis=1))
    if far.size:
        i = int(far[0])
        raise invalid(
            f"{name}[{i}]",
            tuple(arr[i].tolist()),
            f"within +-{MAX_COORDINATE_M:g} m on every axis (MAX_COORDINATE_M)",
        )
    return arr


def as_demands(name: str, value: Any, n_ues: int) -> np.ndarray:
    """A finite (K,) demand array in [0, :data:`MAX_DEMAND_BPS`] matching ``n_ues`` UEs."""
    demand = as_float_array(name, value)
    if demand.shape != (n_ues,):
        raise ValueError(
            f"{name} must have shape ({n_ues},) to match ue_positions_m, got {demand.shape}"
        )
    if np.any(demand < 0):
        raise ValueError(f"{name} must be non-negative")
    big = np.flatnonzero(demand > MAX_DEMAND_BPS)
    if big.size:
        i = int(big[0])
        raise invalid(
            f"{name}[{i}]", float(demand[i]), f"<= {MAX_DEMAND_BPS:g} bit/s (MAX_DEMAND_BPS)"
        )
    return demand


# -- scalars used by many signatures -----------------------------------------------------
_GENERATOR = Optional(InstanceOf(np.random.Generator, "a numpy.random.Generator"))


def as_generator(name: str, rng: Any) -> np.random.Generator | None:
    """None, or a numpy Generator (an int seed is refused: pass default_rng(seed))."""
    return validate(name, rng, _GENERATOR)


def check_int(name: str, value: Any, lo: int, hi: int | None = None) -> int:
    """An int in [lo, hi] (numpy integers included, bools refused): ``Integer(lo, hi)``.

    ``lo`` and ``hi`` are None (no bound) or integers; anything else is refused naming them.
    """
    return validate(name, value, Integer(lo, hi))


# -- sizes -------------------------------------------------------------------------------
_GIB = 2.0**30


def available_memory_bytes() -> int | None:
    """Memory the system has available now: MemAvailable of /proc/meminfo (Linux), else
    the free pages; None where neither can be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(what: str, needed_bytes: float, hint: str) -> None:
    """Refuse (``ValueError``) a request whose working memory, estimated at ``needed_bytes``,
    exceeds the memory available now; ``what`` names the request (its arguments), ``hint``
    says what to make smaller. Where the available memory cannot be read nothing is refused.

    >>> check_memory("VectorEnv(num_envs=10**15)", 2.0**70, "use fewer environments")
    Traceback (most recent call last):
    ...
    ValueError: VectorEnv(num_envs=10**15) needs about 1099511627776.0 GiB of memory ...

    ``needed_bytes`` is a number >= 0 (inf included: it is refused); ``what`` and ``hint``
    are strings. Anything else is refused naming the argument.
    """
    if not isinstance(what, str):
        raise invalid_type("what", what, "a string naming the request")
    if not isinstance(hint, str):
        raise invalid_type("hint", hint, "a string saying what to make smaller")
    needed_bytes = _scalar(needed_bytes)
    if _is_bool(needed_bytes) or not isinstance(needed_bytes, numbers.Real):
        raise invalid_type("needed_bytes", needed_bytes, "a number of bytes >= 0")
    if needed_bytes != needed_bytes or needed_bytes < 0:  # NaN, or negative
        raise invalid("needed_bytes", needed_bytes, "a number of bytes >= 0")
    have = available_memory_bytes()
    if have is None or needed_bytes <= have:
        return
    try:
        needed_gib = float(needed_bytes) / _GIB
    except OverflowError:  # an int beyond the float range
        needed_gib = math.inf
    raise ValueError(
        f"{what} needs about {needed_gib:.1f} GiB of memory "
        f"({have / _GIB:.1f} GiB available): {hint}"
    )
