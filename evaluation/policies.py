"""Policy strings of the command line and the harness, and the registry of planners.

A policy string names a planner and, after a colon, options ``key=value``
separated by commas::

    hover
    random
    centralized                    # tau_c = 1
    centralized:tau=10             # tau is short for the constructor's tau_c
    receding-horizon:horizon=5,replan_every=1
    da-ppo                         # the shipped checkpoint learned/checkpoints/da-ppo.pt
    da-ppo:checkpoint=runs/x.pt,greedy=false
    da-ppo:separate_stacked=true   # greedy, stacked MAPs split by index (learned/README.md)
    da-ppo:neighbour_ues=15        # each MAP senses its 15 nearest UEs (shipped da-ppo: 18)
    sa-ppo
    da-ppo-realistic               # DA-PPO retrained on the realistic preset (if shipped)

Values are read as int, float, bool (``true``/``false``), ``none`` or, failing
those, a string; a number is plain ASCII decimal (``1_000``, ``0x10``, unicode
digits and a literal beyond the float range stay strings, which no number option
takes; so ``checkpoint=5`` is refused rather than read as a file ``5``: write
``./5``). :func:`parse_policy` is the one parser: it resolves the
aliases of :data:`ALIASES`, so a :class:`PolicySpec` holds the factory's own
keyword names, and :func:`render_policy` writes a spec back as a string. Each
option's value is checked against the planner's declared constraint (its
settings' table, :mod:`mapopt.validation`) before anything runs:
:meth:`PolicySpec.check_options` refuses ``centralized:tau=abc`` with
``tau_c=abc is invalid: must be an integer in [1, inf]``.

:data:`REGISTRY` maps each name to a factory that takes the options as
keywords. A factory imports its planner's module only when called, so naming
``hover`` does not import torch; a planner that cannot be imported or built
gives one clear :class:`PolicyError` (a ``ValueError``) and leaves the others
usable. Planners are stateful: :meth:`PolicySpec.make` builds a fresh one.

>>> spec = parse_policy("centralized:tau=10")
>>> spec.name, spec.options, spec.canonical
('centralized', {'tau_c': 10}, 'centralized:tau_c=10')
>>> split_policy_list("hover,receding-horizon:horizon=5,replan_every=2,random")
['hover', 'receding-horizon:horizon=5,replan_every=2', 'random']
>>> parse_policy("hover").make().name
'hover'
"""

from __future__ import annotations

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
    """``module.attribute(**options)``, the module imported at the first call.

    ``settings``: the :class:`~mapopt.validation.Validated` class of that module whose
    constraint table checks the options (their names are its fields), or None.
    """

    module: str
    attribute: str
    settings: str | None = None

    def target(self) -> Callable[..., Planner]:
        """The class or function that builds the planner (imports its module)."""
        module = importlib.import_module(self.module)
        target = getattr(module, self.attribute, None)
        if target is None:
            raise PolicyUnavailable(f"{self.module} has no {self.attribute}")
        return target

    def option_constraints(self) -> Mapping[str, Constraint]:
        """The constraint of each option the settings class declares (imports its module)."""
        if self.settings is None:
            return {}
        cls = getattr(importlib.import_module(self.module), self.settings, None)
        if cls is None:
            raise PolicyUnavailable(f"{self.module} has no {self.settings}")
        return dict(getattr(cls, "_parameter_constraints", {}))

    def __call__(self, **options: Any) -> Planner:
        return self.target()(**options)


# a path that reads as a number, bool or none ("5", "true") is not taken for another name
_PATH = InstanceOf(
    str, "a checkpoint path (one that reads as a number or bool: write ./ before it)"
)
_LEARNED_OPTIONS: dict[str, Constraint] = {
    "checkpoint": Optional(_PATH),
    "greedy": Boolean(),
    "separate_stacked": Boolean(),
    "neighbour_ues": Optional(Integer(1)),
}
"""The options of a learned policy and what each may be (``learned.policy.load_policy``'s)."""


def _option_constraints(factory: Callable[..., Any]) -> Mapping[str, Constraint]:
    """Option name -> constraint of ``factory`` (a :class:`LazyFactory` imports its module)."""
    if isinstance(factory, LazyFactory):
        return factory.option_constraints()
    return getattr(factory, "option_constraints", {})


def _learned(algo: str) -> Callable[..., Planner]:
    """Factory of a learned policy: the shipped checkpoint of ``algo``, or ``checkpoint``
    (which must be an ``algo`` checkpoint: another algorithm's is refused, not played
    under this name)."""

    def load(
        checkpoint: str | None = None,
        greedy: bool = True,
        separate_stacked: bool = False,
        neighbour_ues: int | None = None,
    ) -> Planner:
        from learned.policy import load_policy  # imports torch: only when asked for

        name = algo if checkpoint is None else str(checkpoint)
        return load_policy(
            name,
            greedy=greedy,
            separate_stacked=separate_stacked,
            neighbour_ues=neighbour_ues,
            algo=algo,
        )

    load.option_constraints = _LEARNED_OPTIONS  # type: ignore[attr-defined]
    return load


def _shipped(name: str, algo: str) -> Callable[..., Planner]:
    """Factory of a shipped policy that has no other checkpoint (``learned.policy.SHIPPED``),
    an ``algo`` checkpoint; a missing file makes it unavailable, not an error of the others."""

    def load(
        greedy: bool = True, separate_stacked: bool = False, neighbour_ues: int | None = None
    ) -> Planner:
        from learned.policy import load_policy  # imports torch: only when asked for

        return load_policy(
            name,
            greedy=greedy,
            separate_stacked=separate_stacked,
            neighbour_ues=neighbour_ues,
            algo=algo,
        )

    load.option_constraints = {  # type: ignore[attr-defined]
        k: c for k, c in _LEARNED_OPTIONS.items() if k != "checkpoint"
    }
    return load


REGISTRY: dict[str, Callable[..., Planner]] = {
    "hover": LazyFactory("baselines.simple", "HoverPlanner"),
    "random": LazyFactory("baselines.simple", "RandomPlanner"),
    "centralized": LazyFactory(
        "baselines.centralized", "CentralizedPlanner", settings="CentralizedSettings"
    ),
    "receding-horizon": LazyFactory(
        "baselines.receding_horizon", "RecedingHorizonPlanner", settings="RecedingHorizonSettings"
    ),
    "da-ppo": _learned("da-ppo"),
    "sa-ppo": _learned("sa-ppo"),
    "da-ppo-paper": _shipped("da-ppo-paper", "da-ppo"),
    "sa-ppo-paper": _shipped("sa-ppo-paper", "sa-ppo"),
    "da-ppo-realistic": _shipped("da-ppo-realistic", "da-ppo"),
}
"""Policy name -> factory called with the options as keywords."""

DESCRIPTIONS: dict[str, str] = {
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
"""One line per policy name, for ``mapopt compare --help``."""

ALIASES: dict[str, dict[str, str]] = {"centralized": {"tau": "tau_c"}}
"""Per policy name: short option names of the policy string -> the factory's keyword."""

DEFAULT_POLICIES: tuple[str, ...] = (
    "hover",
    "random",
    "centralized",
    "centralized:tau=200",
    "receding-horizon",
    "da-ppo",
    "sa-ppo",
)
"""What ``mapopt compare`` runs when no policy list is given (the available ones)."""
LEARNED: tuple[str, ...] = (
    "da-ppo",
    "sa-ppo",
    "da-ppo-paper",
    "sa-ppo-paper",
    "da-ppo-realistic",
)
"""The policy names that play a learned checkpoint (the cost model's learned rows)."""

_NAME = re.compile(r"^[a-z][a-z0-9-]*$")
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
# plain ASCII decimal only: int() and float() also take "1_000", unicode digits and spaces
_INT = re.compile(r"[+-]?[0-9]+")
_FLOAT = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_NON_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_MANTISSA_DIGITS = re.compile(r"[1-9]")


def parse_value(text: str) -> Any:
    """An option value: int, float, bool, None or str.

    A number is plain ASCII decimal (``nan`` and ``inf`` are floats too, for the planner's
    constraint to judge); anything else, ``1_000``, ``0x10``, unicode digits, or a literal
    that a float cannot hold (``1e999``, ``1e-999``), stays the string it is.

    >>> [parse_value(v) for v in ("5", "-2", "0.5", "1e3", "True", "no", "none", "sklearn")]
    [5, -2, 0.5, 1000.0, True, 'no', None, 'sklearn']
    >>> [parse_value(v) for v in ("1_000", "٣", "1e999")]
    ['1_000', '٣', '1e999']
    """
    if not isinstance(text, str):
        raise TypeError(f"text={text!r:.80} is invalid: must be a str (an option's value)")
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    if _INT.fullmatch(text):
        try:
            return int(text)
        except ValueError:  # beyond Python's digit limit of int(): not a number option's
            return text
    if _NON_FINITE.fullmatch(text):
        return float(text)
    if _FLOAT.fullmatch(text):
        value = float(text)
        mantissa = text.lower().partition("e")[0]
        if math.isinf(value) or (value == 0.0 and _MANTISSA_DIGITS.search(mantissa)):
            return text  # overflows to inf or underflows to 0: not the number written
        return value
    return text


def _render_value(name: str, key: str, value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "none"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    text = str(value)
    # a value must read back as itself: no separators, and not taken for a number or bool
    if not text or text != text.strip() or "," in text or parse_value(text) != text:
        raise PolicyError(f"policy {name!r}: option {key}={text!r} cannot be written back")
    return text


def _resolve(name: str, options: Mapping[str, Any], text: str) -> dict[str, Any]:
    """``options`` with the aliases of ``name`` replaced by the factory's keywords."""
    aliases = ALIASES.get(name, {})
    out: dict[str, Any] = {}
    given_as: dict[str, str] = {}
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
    >>> render_policy("centralized", {"tau": 200}) == parse_policy("centralized:tau=200").canonical
    True
    """
    if not isinstance(name, str):
        raise TypeError(f"name={name!r:.80} is invalid: must be a policy name (str)")
    if options is not None and not isinstance(options, Mapping):
        raise TypeError(
            f"options={options!r:.80} is invalid: must be None or a mapping of option names "
            "to values"
        )
    resolved = _resolve(name, options or {}, name)
    items = [f"{key}={_render_value(name, key, value)}" for key, value in resolved.items()]
    return name + (":" + ",".join(items) if items else "")


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__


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
    """One parsed policy string."""

    text: str
    """The string exactly as given (the key of the harness's results)."""
    name: str
    """The registry name (``centralized``, ``da-ppo``, ...)."""
    options: dict[str, Any]
    """Options in the given order, under the factory's keyword names (aliases resolved)."""

    def __hash__(self) -> int:
        return hash(self.text)

    @property
    def canonical(self) -> str:
        """The policy string of :func:`render_policy`: the same for every spelling."""
        return render_policy(self.name, self.options)

    def _check_options(self, factory: Callable[..., Any]) -> None:
        accepted = _keywords(factory)
        if accepted is not None:
            short = {key: alias for alias, key in ALIASES.get(self.name, {}).items()}
            for key in self.options:
                if key not in accepted:
                    names = ", ".join(f"{a} (or {short[a]})" if a in short else a for a in accepted)
                    raise PolicyError(
                        f"policy {self.text!r}: unknown option {key!r} (options of "
                        f"{self.name}: {names or 'none'})"
                    )
        # each value by the type the planner declares, before anything (an estimate, a
        # sweep) reads it: "tau=abc is invalid", not int()'s message or a crash later
        constraints = _option_constraints(factory)
        given = _as_given(self)
        for key, value in self.options.items():
            constraint = constraints.get(key)
            if constraint is None or constraint.convert(value) is not REJECT:
                continue
            # the keyword's own name (tau_c: the policy string quoted shows the alias tau) and
            # the value as written (1e999, not the inf it reads as)
            text = given.get(key, repr(value))
            raise PolicyError(
                f"policy {self.text!r}: {key}={text} is invalid: must be {constraint.describe()}"
            )

    def check_options(self) -> None:
        """Refuse options the planner does not take, and values their declared constraint
        refuses, without building it (imports its module)."""
        try:
            self._check_options(REGISTRY[self.name])
        except PolicyUnavailable as err:
            raise PolicyUnavailable(f"policy {self.text!r} is not available: {err}") from None
        except ImportError as err:
            raise PolicyUnavailable(
                f"policy {self.text!r} is not available: cannot import its planner ({err})"
            ) from None

    def make(self) -> Planner:
        """A fresh planner of this policy (raises :class:`PolicyError` if it cannot be built)."""
        factory = REGISTRY[self.name]
        try:
            self._check_options(factory)
            planner = factory(**self.options)
        except PolicyUnavailable as err:
            raise PolicyUnavailable(f"policy {self.text!r} is not available: {err}") from None
        except PolicyError:
            raise
        except ImportError as err:
            raise PolicyUnavailable(
                f"policy {self.text!r} is not available: cannot import its planner ({err})"
            ) from None
        except (ValueError, TypeError) as err:
            raise PolicyError(f"policy {self.text!r}: {_one_line(err)}") from None
        except NotImplementedError as err:
            raise PolicyUnavailable(
                f"policy {self.text!r} is not available: not implemented ({_one_line(err)})"
            ) from None
        except Exception as err:  # a missing checkpoint, a module that fails to import, ...
            raise PolicyUnavailable(
                f"policy {self.text!r} is not available: {type(err).__name__}: {_one_line(err)}"
            ) from None
        if not callable(getattr(planner, "reset", None)) or not callable(
            getattr(planner, "act", None)
        ):
            raise PolicyUnavailable(
                f"policy {self.text!r} is not available: {type(planner).__name__} "
                "lacks reset()/act()"
            )
        return planner


def parse_policy(policy: str) -> PolicySpec:
    """Parse one policy string; unknown names and malformed options raise :class:`PolicyError`
    (every message names the policy).

    >>> parse_policy("receding-horizon:horizon=5,replan_every=1").options
    {'horizon': 5, 'replan_every': 1}
    >>> parse_policy("greedy")
    Traceback (most recent call last):
    ...
    evaluation.policies.PolicyError: unknown policy 'greedy' (known: hover, random, ...)
    """
    text = policy
    if not isinstance(text, str):
        raise PolicyError(f"a policy must be a string, got {type(text).__name__}")
    name, sep, rest = text.strip().partition(":")
    name = name.strip()
    if not name:
        raise PolicyError(f"empty policy name in {text!r}")
    if not _NAME.match(name) or name not in REGISTRY:
        raise PolicyError(f"unknown policy {name!r} (known: {', '.join(REGISTRY)})")
    raw = _resolve(name, _items(text, rest) if sep else {}, text)
    options = {key: parse_value(value) for key, value in raw.items()}
    return PolicySpec(text=text, name=name, options=options)


def _items(text: str, rest: str) -> dict[str, str]:
    """The options after the colon of policy string ``text``: given name -> text of value."""
    if not rest.strip():
        raise PolicyError(f"policy {text!r}: no options after ':'")
    options: dict[str, str] = {}
    for item in rest.split(","):
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not key or not value:
            raise PolicyError(f"policy {text!r}: option {item.strip()!r} is not key=value")
        if not _KEY.match(key):
            raise PolicyError(f"policy {text!r}: option name {key!r} is invalid")
        if key in options:
            raise PolicyError(f"policy {text!r}: option {key!r} given twice")
        options[key] = value
    return options


def _as_given(spec: PolicySpec) -> dict[str, str]:
    """Option (factory keyword) -> its value's text as ``spec.text`` writes it, for messages;
    empty where the text is not the spec's (a spec built by hand)."""
    name, sep, rest = spec.text.strip().partition(":")
    if name.strip() != spec.name or not sep:
        return {}
    try:
        items = _items(spec.text, rest)
    except PolicyError:
        return {}
    aliases = ALIASES.get(spec.name, {})
    return {aliases.get(given, given): value for given, value in items.items()}


def split_policy_list(text: str) -> list[str]:
    """Split a comma-separated policy list; ``key=value`` items join the policy before them.

    >>> split_policy_list("hover, centralized:tau=10 ,random")
    ['hover', 'centralized:tau=10', 'random']
    """
    if not isinstance(text, str):
        raise TypeError(
            f"text={text!r:.80} is invalid: must be a str of policy strings separated by commas"
        )
    out: list[str] = []
    for item in text.split(","):
        item = item.strip()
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
    if not isinstance(policies, str | list | tuple):
        raise TypeError(
            f"policies={policies!r:.80} is invalid: must be a list or tuple of policy strings, "
            "or one comma-separated str"
        )
    try:
        items = split_policy_list(policies) if isinstance(policies, str) else list(policies)
        if not items:
            raise PolicyError("no policy given")
        specs = [parse_policy(p) for p in items]
    except PolicyError as err:
        raise type(err)(f"policies: {err}") from None
    seen: set[str] = set()
    for s in specs:
        if s.text in seen:
            raise PolicyError(f"policies: policy {s.text!r} given twice")
        seen.add(s.text)
    return specs


def available(policies: list[str] | tuple[str, ...] = DEFAULT_POLICIES) -> dict[str, str | None]:
    """For each policy string: None if a planner can be built now, else why not."""
    if not isinstance(policies, list | tuple):  # a str would be read letter by letter
        raise TypeError(
            f"policies={policies!r:.80} is invalid: must be a list or tuple of policy strings"
        )
    out: dict[str, str | None] = {}
    for text in policies:
        try:
            parse_policy(text).make()
            out[text] = None
        except PolicyError as err:
            out[text] = str(err)
    return out


__all__ = [
    "ALIASES",
    "DEFAULT_POLICIES",
    "DESCRIPTIONS",
    "LEARNED",
    "REGISTRY",
    "LazyFactory",
    "PolicyError",
    "PolicySpec",
    "PolicyUnavailable",
    "available",
    "parse_policies",
    "parse_policy",
    "parse_value",
    "render_policy",
    "split_policy_list",
]
