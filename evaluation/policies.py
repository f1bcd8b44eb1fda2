"""Policy strings (``name:key=value,...``; :func:`parse_policy` the one parser, :data:`ALIASES`
resolved there, :func:`render_policy` back) and :data:`REGISTRY`, the planners' factories: each
imports its planner when called (``hover`` imports no torch); one that cannot be built is a
:class:`PolicyUnavailable` and leaves the others usable."""

from __future__ import annotations

import functools
import importlib
import inspect
import math
import numbers
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from mapopt.planning import Planner
from mapopt.validation import REJECT, Boolean, Constraint, InstanceOf, Integer, Optional


class PolicyError(ValueError):
    """A policy string that cannot be parsed, or a planner that cannot be built."""


class PolicyUnavailable(PolicyError):
    """The planner's module or class is missing, or it fails to build."""


@dataclass(frozen=True)
class LazyFactory:
    """``module.attribute(**options)``, the module imported at the first call; ``settings``:
    the module's ``Validated`` class whose constraint table checks the options, or None."""

    module: str
    attribute: str
    settings: str | None = None

    def _get(self, attribute: str) -> Any:
        found = getattr(importlib.import_module(self.module), attribute, None)
        if found is None:
            raise PolicyUnavailable(f"{self.module} has no {attribute}")
        return found

    def target(self) -> Callable[..., Planner]:
        """The class or function that builds the planner (imports its module)."""
        return self._get(self.attribute)

    def option_constraints(self) -> Mapping[str, Constraint]:
        """The constraint of each option the settings class declares (imports its module)."""
        if self.settings is None:
            return {}
        return dict(getattr(self._get(self.settings), "_parameter_constraints", {}))

    def __call__(self, **options: Any) -> Planner:
        return self.target()(**options)


# a path that reads as a number, bool or none ("5", "true") is not taken for another name
_PATH = "a checkpoint path (one that reads as a number or bool: write ./ before it)"
_LEARNED_OPTIONS: dict[str, Constraint] = {  # learned.policy.load_policy's options
    "checkpoint": Optional(InstanceOf(str, _PATH)),
    "greedy": Boolean(),
    "separate_stacked": Boolean(),
    "neighbour_ues": Optional(Integer(1)),
}


def _option_constraints(factory: Callable[..., Any]) -> Mapping[str, Constraint]:
    """Option name -> constraint of ``factory`` (a :class:`LazyFactory` imports its module)."""
    if isinstance(factory, LazyFactory):
        return factory.option_constraints()
    return getattr(factory, "option_constraints", {})


def _learned(algo: str, shipped: str | None = None) -> Callable[..., Planner]:
    """Factory of ``algo``: its shipped checkpoint or ``checkpoint`` (an ``algo`` one: another
    algorithm's is refused); ``shipped``: that checkpoint only (missing: unavailable)."""

    def load(
        checkpoint: str | None = None,
        greedy: bool = True,
        separate_stacked: bool = False,
        neighbour_ues: int | None = None,
    ) -> Planner:
        from learned.policy import load_policy  # imports torch: only when asked for

        name = shipped or (algo if checkpoint is None else str(checkpoint))
        options = dict(greedy=greedy, separate_stacked=separate_stacked)
        return load_policy(name, **options, neighbour_ues=neighbour_ues, algo=algo)

    factory = load if shipped is None else functools.partial(load, None)  # no checkpoint option
    keys = inspect.signature(factory).parameters
    factory.option_constraints = {k: c for k, c in _LEARNED_OPTIONS.items() if k in keys}
    return factory


REGISTRY: dict[str, Callable[..., Planner]] = {  # policy name -> factory(**options)
    "hover": LazyFactory("baselines.simple", "HoverPlanner"),
    "random": LazyFactory("baselines.simple", "RandomPlanner"),
    "centralized": LazyFactory(
        "baselines.centralized", "CentralizedPlanner", "CentralizedSettings"
    ),
    "receding-horizon": LazyFactory(
        "baselines.receding_horizon", "RecedingHorizonPlanner", "RecedingHorizonSettings"
    ),
    "da-ppo": _learned("da-ppo"),
    "sa-ppo": _learned("sa-ppo"),
    "da-ppo-paper": _learned("da-ppo", "da-ppo-paper"),
    "sa-ppo-paper": _learned("sa-ppo", "sa-ppo-paper"),
    "da-ppo-realistic": _learned("da-ppo", "da-ppo-realistic"),
}
DESCRIPTIONS: dict[str, str] = {  # one line per policy name, for mapopt compare --help
    "hover": "every MAP hovers at its start",
    "random": "uniform feasible moves",
    "centralized": "KMeans + Hungarian + Dijkstra, re-planned every tau slots (tau=1)",
    "receding-horizon": "receding-horizon optimisation over the next slots",
    "da-ppo": "dual-attention PPO agents (link-state messages)",
    "sa-ppo": "single-attention PPO agents (link-state messages)",
    "da-ppo-paper": "DA-PPO as in the paper (position messages, static training)",
    "sa-ppo-paper": "SA-PPO as in the paper (position messages, static training)",
    "da-ppo-realistic": "DA-PPO by da-ppo's recipe, trained on --preset realistic",
}
# per policy name: short option names of the policy string -> the factory's keyword
ALIASES: dict[str, dict[str, str]] = {"centralized": {"tau": "tau_c"}}
# what mapopt compare runs when no policy list is given (the available ones)
DEFAULT_POLICIES: tuple[str, ...] = tuple(
    "hover random centralized centralized:tau=200 receding-horizon da-ppo sa-ppo".split()
)
# the policy names that play a learned checkpoint (the cost model's learned rows)
LEARNED: tuple[str, ...] = ("da-ppo", "sa-ppo", "da-ppo-paper", "sa-ppo-paper", "da-ppo-realistic")

_NAME = re.compile(r"^[a-z][a-z0-9-]*$")
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
# plain ASCII decimal only: int() and float() also take "1_000", unicode digits and spaces
_INT = re.compile(r"[+-]?[0-9]+")
_FLOAT = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_NON_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)


def parse_value(text: str) -> Any:
    """An option's value: a plain ASCII decimal int or float (``nan``, ``inf`` too), a bool
    (``true``/``false``), None (``none``/``null``), else the string itself (``1_000``, ``0x10``,
    unicode digits, a literal a float cannot hold: the number option's constraint refuses it).

    >>> [parse_value(v) for v in ("5", "-2", "0.5", "1e3", "True", "no", "none", "1_000", "1e999")]
    [5, -2, 0.5, 1000.0, True, 'no', None, '1_000', '1e999']
    """
    _need("text", text, str, "a str (an option's value)")
    low = text.lower()
    if low in ("true", "false", "none", "null"):
        return None if low in ("none", "null") else low == "true"
    if _INT.fullmatch(text):
        try:
            return int(text)
        except ValueError:  # beyond Python's digit limit of int(): not a number option's
            return text
    if _NON_FINITE.fullmatch(text):
        return float(text)
    if _FLOAT.fullmatch(text):
        value, mantissa = float(text), low.partition("e")[0]
        # overflows to inf or underflows to 0: not the number written
        lost = math.isinf(value) or (value == 0.0 and re.search("[1-9]", mantissa))
        return text if lost else value
    return text


def _render_value(name: str, key: str, value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return {True: "true", False: "false", None: "none"}[value]
    if isinstance(value, numbers.Real):
        return str(int(value)) if isinstance(value, numbers.Integral) else repr(float(value))
    text = str(value)
    # a value must read back as itself: no separators, and not taken for a number or bool
    if not text or text != text.strip() or "," in text or parse_value(text) != text:
        raise PolicyError(f"policy {name!r}: option {key}={text!r} cannot be written back")
    return text


def _resolve(name: str, options: Mapping[str, Any], text: str) -> dict[str, Any]:
    """``options`` with the aliases of ``name`` replaced by the factory's keywords."""
    aliases, out, given_as = ALIASES.get(name, {}), {}, {}
    for given, value in options.items():
        key = aliases.get(given, given)
        if key in out:
            raise PolicyError(
                f"policy {text!r}: options {given_as[key]!r} and {given!r} are the same"
            )
        out[key], given_as[key] = value, given
    return out


def render_policy(name: str, options: Mapping[str, Any] | None = None) -> str:
    """The canonical policy string of ``name`` with ``options`` (aliases resolved).

    >>> render_policy("da-ppo", {"greedy": False})
    'da-ppo:greedy=false'
    """
    _need("name", name, str, "a policy name (str)")
    _need("options", options, Mapping | None, "None or a mapping of option names to values")
    resolved = _resolve(name, options or {}, name)
    items = [f"{key}={_render_value(name, key, value)}" for key, value in resolved.items()]
    return name + (":" + ",".join(items) if items else "")


def _need(name: str, value: Any, kind: Any, allowed: str) -> None:
    """A ``TypeError`` in the library's words unless ``value`` is a ``kind``."""
    if not isinstance(value, kind):
        raise TypeError(f"{name}={value!r:.80} is invalid: must be {allowed}")


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def _keywords(factory: Callable[..., Any]) -> list[str] | None:
    """The keywords ``factory`` accepts, or None when it takes any (or has no signature)."""
    target = factory.target() if isinstance(factory, LazyFactory) else factory
    try:
        params = inspect.signature(target).parameters.values()
    except (TypeError, ValueError):
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return None
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return [p.name for p in params if p.kind in kinds]


@dataclass(frozen=True)
class PolicySpec:
    """One parsed policy string: ``text`` as given (the key of the harness's results), the
    registry ``name`` and the ``options`` in order, under the factory's keywords."""

    text: str
    name: str
    options: dict[str, Any]

    def __hash__(self) -> int:
        return hash(self.text)

    @property
    def canonical(self) -> str:
        """The policy string of :func:`render_policy`: the same for every spelling."""
        return render_policy(self.name, self.options)

    def _check_options(self, factory: Callable[..., Any]) -> None:
        accepted = _keywords(factory)
        unknown = [key for key in self.options if accepted is not None and key not in accepted]
        if unknown:
            short = {key: alias for alias, key in ALIASES.get(self.name, {}).items()}
            names = ", ".join(f"{a} (or {short[a]})" if a in short else a for a in accepted)
            raise PolicyError(
                f"policy {self.text!r}: unknown option {unknown[0]!r} (options of "
                f"{self.name}: {names or 'none'})"
            )
        # each value by the planner's declared constraint, before anything reads it; shown under
        # the keyword's own name and as written (1e999, not the inf it reads as)
        constraints, given = _option_constraints(factory), _as_given(self)
        for key, value in self.options.items():
            constraint = constraints.get(key)
            if constraint is not None and constraint.convert(value) is REJECT:
                raise PolicyError(
                    f"policy {self.text!r}: {key}={given.get(key, repr(value))} is invalid: "
                    f"must be {constraint.describe()}"
                )

    def _build(self, make: bool) -> Planner | None:
        factory, absent = REGISTRY[self.name], f"policy {self.text!r} is not available"
        try:
            self._check_options(factory)
            planner = factory(**self.options) if make else None
        except PolicyUnavailable as err:
            raise PolicyUnavailable(f"{absent}: {err}") from None
        except PolicyError:
            raise
        except ImportError as err:
            raise PolicyUnavailable(f"{absent}: cannot import its planner ({err})") from None
        except (ValueError, TypeError) as err:
            raise PolicyError(f"policy {self.text!r}: {_one_line(err)}") from None
        except NotImplementedError as err:
            raise PolicyUnavailable(f"{absent}: not implemented ({_one_line(err)})") from None
        except Exception as err:  # a missing checkpoint, a module that fails to import, ...
            raise PolicyUnavailable(f"{absent}: {type(err).__name__}: {_one_line(err)}") from None
        if make and not all(callable(getattr(planner, m, None)) for m in ("reset", "act")):
            raise PolicyUnavailable(f"{absent}: {type(planner).__name__} lacks reset()/act()")
        return planner

    def check_options(self) -> None:
        """Refuse options the planner does not take, and values their declared constraint
        refuses, without building it (imports its module)."""
        self._build(make=False)

    def make(self) -> Planner:
        """A fresh planner of this policy (raises :class:`PolicyError` if it cannot be built)."""
        return self._build(make=True)


def _items(text: str, rest: str) -> dict[str, str]:
    """The options after the colon of policy string ``text``: given name -> text of value."""
    if not rest.strip():
        raise PolicyError(f"policy {text!r}: no options after ':'")
    options: dict[str, str] = {}
    for item in rest.split(","):
        key, eq, value = (part.strip() for part in item.partition("="))
        if not eq or not key or not value:
            raise PolicyError(f"policy {text!r}: option {item.strip()!r} is not key=value")
        if not _KEY.match(key):
            raise PolicyError(f"policy {text!r}: option name {key!r} is invalid")
        if key in options:
            raise PolicyError(f"policy {text!r}: option {key!r} given twice")
        options[key] = value
    return options


def parse_policy(policy: str) -> PolicySpec:
    """Parse one policy string; unknown names and malformed options raise :class:`PolicyError`
    naming the policy.

    >>> parse_policy("receding-horizon:horizon=5,replan_every=1").options
    {'horizon': 5, 'replan_every': 1}
    """
    if not isinstance(policy, str):
        raise PolicyError(f"a policy must be a string, got {type(policy).__name__}")
    name, sep, rest = policy.strip().partition(":")
    if not (name := name.strip()):
        raise PolicyError(f"empty policy name in {policy!r}")
    if not _NAME.match(name) or name not in REGISTRY:
        raise PolicyError(f"unknown policy {name!r} (known: {', '.join(REGISTRY)})")
    raw = _resolve(name, _items(policy, rest) if sep else {}, policy)
    return PolicySpec(policy, name, {key: parse_value(value) for key, value in raw.items()})


def _as_given(spec: PolicySpec) -> dict[str, str]:
    """Option (factory keyword) -> its value's text in ``spec.text``, for messages; empty
    where the text is not the spec's (a spec built by hand)."""
    name, sep, rest = spec.text.strip().partition(":")
    try:
        items = _items(spec.text, rest) if name.strip() == spec.name and sep else {}
    except PolicyError:
        return {}
    aliases = ALIASES.get(spec.name, {})
    return {aliases.get(given, given): value for given, value in items.items()}


def split_policy_list(text: str) -> list[str]:
    """Split a comma-separated policy list; ``key=value`` items join the policy before them.

    >>> split_policy_list("hover, centralized:tau=10 ,random,receding-horizon:horizon=5,tol=0.1")
    ['hover', 'centralized:tau=10', 'random', 'receding-horizon:horizon=5,tol=0.1']
    """
    _need("text", text, str, "a str of policy strings separated by commas")
    out: list[str] = []
    for item in (item.strip() for item in text.split(",")):
        if not item:
            raise PolicyError(f"empty item in policy list text={text!r}")
        if "=" in item and ":" not in item:
            if not out or ":" not in out[-1]:
                raise PolicyError(
                    f"option {item!r} in policy list text={text!r} follows no policy with options"
                )
            out[-1] = f"{out[-1]},{item}"
        else:
            out.append(item)
    return out


def parse_policies(policies: str | list[str] | tuple[str, ...]) -> list[PolicySpec]:
    """Parse a list of policy strings (or one comma-separated string); duplicates are refused.
    A refused item's message starts ``policies: `` (the argument at fault)."""
    allowed = "a list or tuple of policy strings, or one comma-separated str"
    _need("policies", policies, str | list | tuple, allowed)
    try:
        items = split_policy_list(policies) if isinstance(policies, str) else list(policies)
        if not items:
            raise PolicyError("no policy given")
        specs = [parse_policy(p) for p in items]
    except PolicyError as err:
        raise type(err)(f"policies: {err}") from None
    texts = [s.text for s in specs]
    twice = next((t for i, t in enumerate(texts) if t in texts[:i]), None)
    if twice is not None:
        raise PolicyError(f"policies: policy {twice!r} given twice")
    return specs


def available(policies: list[str] | tuple[str, ...] = DEFAULT_POLICIES) -> dict[str, str | None]:
    """For each policy string: None if a planner can be built now, else why not."""
    # a str would be read letter by letter
    _need("policies", policies, list | tuple, "a list or tuple of policy strings")
    out: dict[str, str | None] = {}
    for text in policies:
        try:
            parse_policy(text).make()
            out[text] = None
        except PolicyError as err:
            out[text] = str(err)
    return out
