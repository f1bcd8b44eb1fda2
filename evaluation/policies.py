"""Policy strings (``name:key=value,...``; :func:`parse_policy` the one parser, :data:`ALIASES`
resolved there, :func:`render_policy` back) and :data:`REGISTRY`, the planners' factories: each
imports its planner when called (``hover`` imports no torch); one that cannot be built is a
:class:`PolicyUnavailable` and leaves the others usable.

Planners from outside the package (plug-ins), two ways, neither editing it:

- an entry point of group ``mapopt.planners`` (:data:`ENTRY_POINT_GROUP`) in the user's
  package, ``name = "module:factory"``: ``name`` is then a policy name like the built-in ones
  (one that clashes with one, or is no policy name, is refused: :func:`entry_point_problems`);
- a reference in the policy string itself: ``MODULE:FACTORY`` (a dotted module importable here,
  the current directory searched after the installed packages) or ``FILE.py:FACTORY`` (a path,
  relative to the current directory), then ``:key=value,...``, its options, e.g.
  ``examples/my_planner.py:make_planner:share=0.5``.

A plug-in's options are checked against the factory's signature (and its int, float, bool, str
annotations); what it returns must have ``reset`` and ``act``. Its ``identity`` (what a resumed
sweep compares) is its reference, its options and the sha256 of its source file, so editing the
file plays its stored runs again."""

from __future__ import annotations

import ast
import difflib
import functools
import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import math
import numbers
import os
import re
import sys
import textwrap
import types
import typing
from collections.abc import Callable, Iterator, Mapping, MutableMapping
from dataclasses import MISSING, dataclass
from dataclasses import fields as dataclass_fields
from pathlib import Path
from typing import Any

from mapopt.planning import Planner
from mapopt.validation import (
    REJECT,
    Boolean,
    Constraint,
    InstanceOf,
    Integer,
    Optional,
    Options,
    Real,
)

#: The entry-point group a package declares its planners in (``name = "module:factory"``).
ENTRY_POINT_GROUP = "mapopt.planners"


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
        """The constraint of each option the settings class declares (imports its module),
        and of the target's own keywords (its ``option_constraints``, if it has one)."""
        found = {}
        if self.settings is not None:
            found = dict(getattr(self._get(self.settings), "_parameter_constraints", {}))
        own = getattr(self.target(), "option_constraints", None)
        return {**found, **own} if isinstance(own, Mapping) else found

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


_LEARNED_HELP = {  # one line per option of the learned factories
    "checkpoint": "a checkpoint file of this algorithm (mapopt train's policy.pt) to play",
    "greedy": "argmax of the policy (true) or a draw from it (false)",
    "separate_stacked": "a MAP within 1 m of a lower-index MAP takes its second-best move",
    "neighbour_ues": "UEs each MAP senses (none: the checkpoint's or the scenario's)",
}


def _option_constraints(factory: Callable[..., Any]) -> Mapping[str, Constraint]:
    """Option name -> constraint of ``factory`` (a lazy or plug-in factory imports its module)."""
    if isinstance(factory, LazyFactory | _Plugin):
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


_BUILT_IN: dict[str, Callable[..., Planner]] = {  # policy name -> factory(**options)
    "hover": LazyFactory("baselines.simple", "HoverPlanner"),
    "random": LazyFactory("baselines.simple", "RandomPlanner"),
    "centralized": LazyFactory(
        "baselines.centralized", "CentralizedPlanner", "CentralizedSettings"
    ),
    "receding-horizon": LazyFactory(
        "baselines.receding_horizon", "RecedingHorizonPlanner", "RecedingHorizonSettings"
    ),
    "clairvoyant": LazyFactory(
        "baselines.receding_horizon", "ClairvoyantPlanner", "RecedingHorizonSettings"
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
    "clairvoyant": "offline: receding horizon that knows the episode's UEs, demands and draws",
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
_MODULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*")
_REFERENCE = "MODULE:FACTORY or FILE.py:FACTORY, then ':' and its options (key=value,...)"


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def _sha256(path: str | None) -> str | None:
    """The sha256 of a source file's bytes, or None when there is none (a built-in module)."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None
    except OSError:
        return None


def _constraint_of(annotation: Any) -> Constraint | None:
    """The constraint of an option annotated ``annotation`` (int, float, bool, str, a Literal
    or X | None of those), or None: the factory checks it itself."""
    simple = {bool: Boolean(), int: Integer(), float: Real(), str: InstanceOf(str, "a str")}
    if annotation in simple:
        return simple[annotation]
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Literal and args:
        return Options(args)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        inner = _constraint_of(rest[0]) if len(rest) == 1 else None
        return None if inner is None else Optional(inner)
    return None


def _type_text(annotation: Any) -> str:
    """An annotation as people read it: ``int``, ``float | None``, ``Literal['a', 'b']``."""
    if annotation is inspect.Parameter.empty:
        return ""
    if isinstance(annotation, str):
        return annotation
    if isinstance(annotation, type):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


def _hints(target: Callable[..., Any]) -> dict[str, Any]:
    """The evaluated annotations of ``target`` (a class: its ``__init__``'s), {} if they fail."""
    try:
        if isinstance(target, type):  # the __init__ it has, its own or inherited
            target = next(
                c.__dict__["__init__"] for c in target.__mro__ if "__init__" in c.__dict__
            )
        return typing.get_type_hints(target)
    except Exception:  # a name the annotation uses is not importable: no types, no checks
        return {}


def _import_module(name: str) -> types.ModuleType:
    """``import name``; a module that is not found is looked for in the current directory too
    (appended to ``sys.path``, after the installed packages): the ``mapopt`` console script does
    not put it there, ``python -m`` does."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as err:
        cwd, parts = os.getcwd(), name.split(".")
        missing = err.name in {".".join(parts[: i + 1]) for i in range(len(parts))}
        if not missing or cwd in sys.path or "" in sys.path:
            raise
        sys.path.append(cwd)
        importlib.invalidate_caches()
        return importlib.import_module(name)


# FILE.py plug-ins loaded in this process: absolute path -> (sha256, module); an edited file is
# executed again under the same module name
_FILES: dict[str, tuple[str, types.ModuleType]] = {}


def _load_file(text: str) -> types.ModuleType:
    path = Path(text)
    if not path.is_file():
        raise PolicyUnavailable(f"no file {text} (a path is relative to {os.getcwd()})")
    key = str(path.resolve())
    digest = _sha256(key) or ""
    if key in _FILES and _FILES[key][0] == digest:
        return _FILES[key][1]
    name = "mapopt_plugin_" + hashlib.sha1(key.encode()).hexdigest()[:12]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise PolicyUnavailable(f"{text} cannot be imported as a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its classes must be findable by module name (dataclasses)
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    _FILES[key] = (digest, module)
    return module


class _PluginPlanner:
    """A plug-in's planner, unchanged but for its ``identity`` (reference, options, source
    hash, the planner's own identity); every other attribute is the planner's."""

    def __init__(self, planner: Any, name: str, identity: dict[str, Any]) -> None:
        self.planner, self.identity = planner, identity
        self.name = str(getattr(planner, "name", name))

    def reset(self, initial_state: Any, rng: Any) -> None:
        self.planner.reset(initial_state, rng)

    def act(self, state: Any) -> Any:
        return self.planner.act(state)

    def __getattr__(self, attribute: str) -> Any:  # observation_overrides, stats, failures...
        if attribute == "planner":
            raise AttributeError(attribute)
        return getattr(self.planner, attribute)


class _Plugin:
    """A factory from outside the package: ``reference`` names it in messages and identities."""

    reference: str

    def _load(self) -> Callable[..., Any]:
        raise NotImplementedError

    def target(self) -> Callable[..., Any]:
        """The factory (imports its module; :class:`PolicyUnavailable` if it cannot)."""
        try:
            found = self._load()
        except PolicyUnavailable:
            raise
        except Exception as err:
            raise PolicyUnavailable(
                f"{self.reference} cannot be loaded: {type(err).__name__}: {_one_line(err)}"
            ) from None
        if not callable(found):
            raise PolicyUnavailable(f"{self.reference} is a {type(found).__name__}, not callable")
        return found

    def option_constraints(self) -> Mapping[str, Constraint]:
        """The factory's own ``option_constraints``, else those of its annotations."""
        target = self.target()
        declared = getattr(target, "option_constraints", None)
        if isinstance(declared, Mapping):
            return dict(declared)
        hints = _hints(target)
        found = {key: _constraint_of(hints.get(key)) for key in _keywords(target) or ()}
        return {key: c for key, c in found.items() if c is not None}

    def source_file(self) -> str | None:
        target = self.target()
        try:
            return inspect.getsourcefile(inspect.getmodule(target) or target)
        except TypeError:  # a built-in
            return None

    def __call__(self, **options: Any) -> Planner:
        planner = self.target()(**options)
        if isinstance(planner, type) or not all(
            callable(getattr(planner, m, None)) for m in ("reset", "act")
        ):
            raise PolicyError(
                f"{self.reference} returned {type(planner).__name__} {planner!r:.60}, not a "
                "planner: an object with methods reset(initial_state, rng) and act(state) "
                "(mapopt.planning.Planner)"
            )
        identity: dict[str, Any] = {"plugin": self.reference, "options": dict(options)}
        identity["source_sha256"] = _sha256(self.source_file())
        identity["planner_identity"] = getattr(planner, "identity", None)
        return _PluginPlanner(planner, self.reference, identity)


@dataclass(frozen=True)
class _ReferencePlugin(_Plugin):
    """``MODULE:FACTORY`` or ``FILE.py:FACTORY``, named in the policy string."""

    reference: str

    def _load(self) -> Callable[..., Any]:
        where, _, attribute = self.reference.rpartition(":")
        if _is_file(where):
            module = _load_file(where)
        else:
            try:
                module = _import_module(where)
            except ModuleNotFoundError as err:
                hint = _did_you_mean(where, list(REGISTRY)) if _NAME.fullmatch(where) else ""
                hint = f"; or {hint.replace('mean', 'mean the policy')}" * bool(hint)
                raise PolicyUnavailable(
                    f"no module named {err.name!r} (looked for in the installed packages and "
                    f"the current directory; a file is named by its path, FILE.py){hint}"
                ) from None
        if not hasattr(module, attribute):
            names = [n for n in vars(module) if not n.startswith("_")]
            close = difflib.get_close_matches(attribute, names, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise PolicyUnavailable(f"{where} has no {attribute!r}{hint}")
        return getattr(module, attribute)


@dataclass(frozen=True)
class _EntryPointPlugin(_Plugin):
    """An entry point of group ``mapopt.planners``."""

    entry_point: importlib.metadata.EntryPoint
    reference: str  # entry point NAME = 'module:factory' (distribution)

    def _load(self) -> Callable[..., Any]:
        return self.entry_point.load()


@functools.cache
def _entry_points() -> tuple[dict[str, _EntryPointPlugin], tuple[str, ...]]:
    """The usable entry points of :data:`ENTRY_POINT_GROUP` by name, and the refused ones'
    messages (read once per process: ``REGISTRY.refresh()`` reads them again)."""
    try:
        found = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    except Exception as err:  # a broken installation's metadata
        return {}, (f"cannot read the entry points of {ENTRY_POINT_GROUP}: {_one_line(err)}",)
    usable: dict[str, _EntryPointPlugin] = {}
    problems: list[str] = []
    seen: set[tuple[str, str]] = set()
    for ep in sorted(found, key=lambda e: (e.name, e.value)):
        dist = ep.dist.name if ep.dist is not None else "unknown distribution"
        if (ep.name, ep.value) in seen:  # the same distribution found twice on sys.path
            continue
        seen.add((ep.name, ep.value))
        plugin = _EntryPointPlugin(ep, f"entry point {ep.name} = {ep.value!r} ({dist})")
        where = f"{plugin.reference} of group {ENTRY_POINT_GROUP} is refused"
        if ep.name in _BUILT_IN:
            problems.append(f"{where}: {ep.name!r} is a built-in policy (rename the entry point)")
        elif not _NAME.fullmatch(ep.name):
            problems.append(f"{where}: a policy name is lower-case letters, digits and '-'")
        elif ep.name in usable:
            problems.append(f"{where}: {usable[ep.name].reference} has that name")
        else:
            usable[ep.name] = plugin
    return usable, tuple(problems)


def entry_point_problems() -> tuple[str, ...]:
    """One line per entry point of :data:`ENTRY_POINT_GROUP` that is refused (a name that
    clashes with a built-in policy, is no policy name, or is taken by another package)."""
    return _entry_points()[1]


class _Registry(MutableMapping[str, Callable[..., Planner]]):
    """Policy name -> factory: the built-in ones, then the entry points of
    :data:`ENTRY_POINT_GROUP` (read at the first look-up of a name that is not built in)."""

    def __init__(self, built_in: dict[str, Callable[..., Planner]]) -> None:
        self._built_in = built_in

    def __getitem__(self, name: str) -> Callable[..., Planner]:
        if name in self._built_in:
            return self._built_in[name]
        return _entry_points()[0][name]

    def __contains__(self, name: object) -> bool:
        return name in self._built_in or (isinstance(name, str) and name in _entry_points()[0])

    def __iter__(self) -> Iterator[str]:
        yield from self._built_in
        yield from (name for name in _entry_points()[0] if name not in self._built_in)

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def __setitem__(self, name: str, factory: Callable[..., Planner]) -> None:
        self._built_in[name] = factory

    def __delitem__(self, name: str) -> None:
        del self._built_in[name]

    def __repr__(self) -> str:
        return f"REGISTRY({', '.join(self)})"

    def refresh(self) -> None:
        """Read the entry points again (after a package was installed in this process)."""
        _entry_points.cache_clear()


REGISTRY: MutableMapping[str, Callable[..., Planner]] = _Registry(_BUILT_IN)
"""Policy name -> factory(**options): the built-in planners, then the entry points."""


def _is_file(where: str) -> bool:
    return "/" in where or "\\" in where or where.endswith(".py")


def _split(text: str) -> tuple[str, str, str]:
    """(policy name or plug-in reference ``WHERE:FACTORY``, ':' or '', options text)."""
    head, sep, tail = text.strip().partition(":")
    head = head.strip()
    if head in _BUILT_IN or (_NAME.fullmatch(head) and head in REGISTRY):
        return head, sep, tail
    factory, sep2, rest = tail.partition(":")
    factory = factory.strip()
    named = sep and _MODULE.fullmatch(head) and factory.isidentifier()
    if not (_is_file(head) or "." in head or named):
        return head, sep, tail  # a policy name, known or not
    if sep and ("," in factory or "=" in factory):
        first, _, more = factory.partition(",")
        fixed = f"{head}:{first}:{more}" if "=" not in first else f"{head}:FACTORY:{factory}"
        raise PolicyError(
            f"policy {text.strip()!r}: a plug-in's options follow a second ':' ({fixed})"
        )
    if not sep or not factory.isidentifier():
        raise PolicyError(f"policy {text.strip()!r}: a plug-in is {_REFERENCE}")
    if not (_is_file(head) or _MODULE.fullmatch(head)):
        raise PolicyError(f"policy {text.strip()!r}: {head!r} is no module name or .py file")
    return f"{head}:{factory}", sep2, rest


def _factory(name: str) -> Callable[..., Planner]:
    """The factory of a policy name or a plug-in reference."""
    return REGISTRY[name] if name in REGISTRY else _ReferencePlugin(name)


def _did_you_mean(word: str, choices: list[str]) -> str:
    """``did you mean 'x'?`` for the closest of ``choices``, or ''."""
    close = difflib.get_close_matches(word, choices, n=1)
    return f"did you mean {close[0]!r}?" if close else ""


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


def _keywords(factory: Callable[..., Any]) -> list[str] | None:
    """The keywords ``factory`` accepts, or None when it takes any (or has no signature)."""
    target = factory.target() if isinstance(factory, LazyFactory | _Plugin) else factory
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
        accepted, constraints = _keywords(factory), _option_constraints(factory)
        if accepted is None and constraints:  # **overrides of a settings class: its fields
            accepted = list(constraints)
        unknown = [key for key in self.options if accepted is not None and key not in accepted]
        if unknown and accepted is not None:
            short = {key: alias for alias, key in ALIASES.get(self.name, {}).items()}
            names = ", ".join(f"{a} (or {short[a]})" if a in short else a for a in accepted)
            hint = _did_you_mean(unknown[0], [*accepted, *short.values()])
            raise PolicyError(
                f"policy {self.text!r}: unknown option {unknown[0]!r}"
                f"{'; ' + hint if hint else ''} (options of {self.name}: {names or 'none'})"
            )
        # each value by the planner's declared constraint, before anything reads it; shown under
        # the keyword's own name and as written (1e999, not the inf it reads as)
        given = _as_given(self)
        for key, value in self.options.items():
            constraint = constraints.get(key)
            if constraint is not None and constraint.convert(value) is REJECT:
                raise PolicyError(
                    f"policy {self.text!r}: {key}={given.get(key, repr(value))} is invalid: "
                    f"must be {constraint.describe()}"
                )

    def _build(self, make: bool) -> Planner | None:
        factory, absent = _factory(self.name), f"policy {self.text!r} is not available"
        try:
            self._check_options(factory)
            planner = factory(**self.options) if make else None
        except PolicyUnavailable as err:
            raise PolicyUnavailable(f"{absent}: {err}") from None
        except PolicyError as err:  # a plug-in's refusal names its reference: name the policy
            if str(err).startswith(f"policy {self.text!r}"):
                raise
            raise PolicyError(f"policy {self.text!r}: {err}") from None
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
    name, sep, rest = _split(policy)
    if not name:
        raise PolicyError(f"empty policy name in {policy!r}")
    if ":" not in name and (not _NAME.match(name) or name not in REGISTRY):
        hint = _did_you_mean(name, list(REGISTRY))
        raise PolicyError(
            f"unknown policy {name!r}{'; ' + hint if hint else ''} (known: "
            f"{', '.join(REGISTRY)}; or a plug-in, {_REFERENCE})"
        )
    raw = _resolve(name, _items(policy, rest) if sep else {}, policy)
    return PolicySpec(policy, name, {key: parse_value(value) for key, value in raw.items()})


def _as_given(spec: PolicySpec) -> dict[str, str]:
    """Option (factory keyword) -> its value's text in ``spec.text``, for messages; empty
    where the text is not the spec's (a spec built by hand)."""
    try:
        name, sep, rest = _split(spec.text)
        items = _items(spec.text, rest) if name == spec.name and sep else {}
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


@functools.cache
def _field_docs(cls: type) -> dict[str, str]:
    """Field -> its docstring (the string literal under it) of a dataclass's source, one line."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    for field, text in zip(body, body[1:], strict=False):
        if (
            isinstance(field, ast.AnnAssign)
            and isinstance(field.target, ast.Name)
            and isinstance(text, ast.Expr)
            and isinstance(text.value, ast.Constant)
            and isinstance(text.value.value, str)
        ):
            docs[field.target.id] = _first_sentence(text.value.value)
    return docs


def _first_sentence(text: str) -> str:
    """The first sentence of a docstring, on one line, its reST markup dropped."""
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", " ".join(text.split())).replace("``", "")
    for match in re.finditer(r"[.;](?:\s|$)", text):  # the first end outside brackets
        head = text[: match.start()]
        if head.count("(") == head.count(")"):
            return head + "."
    return text


def _docstring_options(target: Callable[..., Any]) -> dict[str, str]:
    """Option -> its line in a plug-in factory's docstring (``name: text`` or Google style
    ``name (type): text``)."""
    found: dict[str, str] = {}
    for line in (inspect.getdoc(target) or "").splitlines():
        match = re.match(r"\s*`{0,2}(\w+)`{0,2}(?:\s*\([^)]*\))?\s*:\s+(\S.*)$", line)
        if match:
            found.setdefault(match.group(1), match.group(2).strip())
    return found


def _plain(value: Any) -> Any:
    """A default as JSON holds it: numbers, bools, None and strings as they are, else text."""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


def _describe(name: str) -> dict[str, Any]:
    """One policy's entry of :func:`describe_policies`."""
    factory = _factory(name)
    source = "built-in" if name in _BUILT_IN else "plug-in"
    if isinstance(factory, _EntryPointPlugin):
        source = factory.reference
    out: dict[str, Any] = {"name": name, "source": source, "description": DESCRIPTIONS.get(name)}
    out |= {"options": [], "error": None}
    try:
        target = factory.target() if isinstance(factory, LazyFactory | _Plugin) else factory
        constraints = _option_constraints(factory)
        named = _keywords(factory)
    except PolicyError as err:
        out["error"] = _one_line(err)
        return out
    except Exception as err:  # a module that fails to import
        out["error"] = f"{type(err).__name__}: {_one_line(err)}"
        return out
    if out["description"] is None:
        doc = (inspect.getdoc(target) or "").strip().splitlines()
        out["description"] = doc[0] if doc else "(no docstring)"
    settings = None
    if isinstance(factory, LazyFactory) and factory.settings is not None:
        settings = factory._get(factory.settings)
    defaults = {f.name: f for f in dataclass_fields(settings)} if settings else {}
    # a settings class documents its fields; a keyword of the planner's own, in its docstring
    docs = {**_docstring_options(target), **_field_docs(settings)} if settings else {}
    if not isinstance(factory, LazyFactory):
        docs = {**_docstring_options(target), **(_LEARNED_HELP if name in LEARNED else {})}
    try:
        params: Mapping[str, inspect.Parameter] = inspect.signature(target).parameters
    except (TypeError, ValueError):
        params = {}
    hints = _hints(target)
    keys = list(constraints) if named is None else [k for k in named if k != "settings"]
    short = {key: alias for alias, key in ALIASES.get(name, {}).items()}
    for key in keys:
        param, field = params.get(key), defaults.get(key)
        if param is not None and param.default is not inspect.Parameter.empty:
            default: Any = param.default
        elif field is not None and field.default is not MISSING:
            default = field.default
        else:
            default = "(required)"
        annotation = hints.get(key, param.annotation if param is not None else None)
        if field is not None and (annotation is None or annotation is inspect.Parameter.empty):
            annotation = field.type
        constraint = constraints.get(key)
        out["options"].append(
            {
                "name": key,
                "aliases": [short[key]] if key in short else [],
                "type": _type_text(annotation) if annotation is not None else "",
                "default": _plain(default),
                "allowed": constraint.describe() if constraint is not None else None,
                "help": docs.get(key, ""),
            }
        )
    return out


def describe_policies(policies: list[str] | tuple[str, ...] | None = None) -> list[dict[str, Any]]:
    """What ``mapopt policies`` prints: per policy (every name of :data:`REGISTRY`, or those of
    ``policies``: names or plug-in references), its ``name``, ``source`` (built-in, plug-in or
    the entry point), one-line ``description``, ``error`` (why its module cannot be imported, or
    None) and ``options``: each with ``name``, ``aliases``, ``type``, ``default``, ``allowed``
    (its constraint, None where the factory checks it) and a one-line ``help``. Nothing is built.

    >>> [o["name"] for o in describe_policies(["centralized"])[0]["options"]]
    ['tau_c', 'kmeans_backend', 'n_init', 'search', 'map_aware']
    """
    _need("policies", policies, list | tuple | None, "None or a list or tuple of policy names")
    if policies is None:
        return [_describe(name) for name in REGISTRY]
    try:
        names = [parse_policy(text).name for text in policies]
    except PolicyError as err:
        raise PolicyError(f"policies: {err}") from None
    return [_describe(name) for name in dict.fromkeys(names)]
