"""Stored runs: the layout of a sweep's files, their checksums and their checks on read.

A finished (policy, run) of :func:`evaluation.harness.run_sweep` is kept as
``DIR/runs/<policy-slug>/run_NNNNN.npz`` (the per-slot arrays, :data:`ARRAY_KEYS`) with its
record ``run_NNNNN.json`` beside it (:func:`run_paths`), each written atomically through
:mod:`mapopt.storage` (a link planted below the write root is refused, never followed); the
record is written last and marks the run done. The record carries the layout's schema
version (:data:`RUN_SCHEMA_VERSION`), the sha256 of the arrays (:func:`arrays_digest`) and the
sha256 of every other field (:func:`record_digest`), and every stored run is validated when
it is read (:func:`load_run`, :func:`load_record`): both checksums, the record's fields
against the constraint table ``RECORD_CONSTRAINTS``, the arrays' shapes, finite and
physically possible values, and the record's scores against its arrays. A run that fails is
a :class:`StoredRunError` naming the file and the reason (the harness computes it again).
:func:`sweep_fingerprint` keys the runs on the config, the seed and the slot count.

Also here: strict JSON (:func:`dumps_json`, :func:`loads_json`: NaN and infinities refused),
the config's JSON form (:func:`config_to_json`, :func:`config_from_json`) and the one-writer
lock of an output directory (:class:`DirectoryLock`, :class:`DirectoryBusy`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from mapopt.config import ScenarioConfig
from mapopt.storage import as_path, atomic_write, open_lock_file
from mapopt.units import BPS_PER_MBPS
from mapopt.validation import (
    REJECT,
    Constraint,
    InstanceOf,
    Integer,
    Optional,
    Options,
    Real,
    invalid,
    validate,
)

__all__ = [
    "RUN_SCHEMA",
    "RUN_SCHEMA_VERSION",
    "StoredRunError",
    "arrays_digest",
    "config_from_json",
    "config_to_json",
    "load_record",
    "load_run",
    "policy_slug",
    "record_digest",
    "run_is_stored",
    "run_paths",
    "sweep_fingerprint",
]

_SEED = Integer(0)  # a SeedSequence entropy or spawn key: any integer >= 0
_POLICY = InstanceOf(str, "a policy string")


# -- strict JSON and the directory lock ---------------------------------------------------


def dumps_json(data: Any, **kwargs: Any) -> str:
    """``json.dumps`` for results: strict JSON (NaN and infinities refused, not written).

    A value that does not exist is written as ``null`` by its producer; a
    non-finite float reaching this point is a bug and raises ``ValueError``.
    """
    return json.dumps(data, allow_nan=False, **kwargs)


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not valid JSON")


def loads_json(text: str) -> Any:
    """``json.loads`` that refuses the non-standard ``NaN``, ``Infinity`` and ``-Infinity``."""
    return json.loads(text, parse_constant=_refuse_constant)


class DirectoryBusy(ValueError):
    """Another process holds the lock of an output directory."""


class DirectoryLock:
    """One writer per directory: an exclusive ``flock`` on ``DIR/.lock``.

    The lock is taken without waiting: a second writer gets
    :class:`DirectoryBusy` naming the directory and the holder's process id.
    It is released by :meth:`release` (or leaving the ``with`` block) and by
    the operating system when the holding process ends, however it ends
    (``kill -9`` included), so a stale ``.lock`` file never blocks anyone.
    The file descriptor is not inherited by child processes. ``DIR/.lock`` must be a
    regular file with one link (:func:`mapopt.storage.open_lock_file`): anything else
    raises :class:`~mapopt.storage.UnsafePathError` (a ``ValueError``) and is left as it is.
    """

    NAME = ".lock"

    def __init__(self, directory: str | os.PathLike, root: str | os.PathLike | None = None) -> None:
        self.directory = Path(directory)
        self.path = self.directory / self.NAME
        # the walk to the lock starts here: no link below it is followed
        self.root = self.directory if root is None else Path(root)
        self._fd: int | None = None

    def acquire(self) -> DirectoryLock:
        """Take the lock or raise :class:`DirectoryBusy`; returns ``self``."""
        import fcntl

        if self._fd is not None:
            raise RuntimeError(f"{self.path} is already held by this lock")
        # a link (dangling or not) or a hard link at DIR/.lock is refused, not truncated
        fd = open_lock_file(self.path, root=self.root)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise DirectoryBusy(
                f"{self.directory} is being written by another process (pid {holder}); "
                "wait until it has finished or use another output directory"
            ) from None
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        """Let the next writer in (the ``.lock`` file stays; it holds no state)."""
        import fcntl

        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def __enter__(self) -> DirectoryLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


# -- the files of a run --------------------------------------------------------------------

ARRAY_KEYS = (  # the fields of a Rollout kept in a run's .npz
    "sum_rate_bps",
    "total_demand_bps",
    "load",
    "coverage",
    "violations",
    "decision_s",
    "map_positions_m",
    "ue_xy_m",
    "ue_mask",
)


def policy_slug(policy: str) -> str:
    """File-system name of a policy string: readable, and unique through a short hash.

    >>> policy_slug("centralized:tau=10")
    'centralized_tau-10-...'
    """
    policy = validate("policy", policy, _POLICY)
    readable = re.sub(r"[^A-Za-z0-9.-]+", "_", policy.replace("=", "-")).strip("_") or "policy"
    digest = hashlib.sha1(policy.encode()).hexdigest()[:8]
    return f"{readable[:60]}-{digest}"


def run_paths(out_dir: str | os.PathLike, policy: str, run: int) -> tuple[Path, Path]:
    """(npz, json) paths of one (policy, run) of the sweep in ``out_dir``."""
    out, run = as_path("out_dir", out_dir), validate("run", run, _SEED)
    base = out / "runs" / policy_slug(policy) / f"run_{run:05d}"
    return base.with_suffix(".npz"), base.with_suffix(".json")


def write_json(path: Path, data: Any, root: str | os.PathLike | None = None) -> None:
    text = dumps_json(data, indent=2, default=json_default)  # strict: no NaN
    atomic_write(path, lambda f: f.write(text + "\n"), binary=False, root=root)


def json_default(value: Any) -> Any:
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def config_to_json(config: ScenarioConfig) -> dict[str, Any]:
    """``config.to_dict()`` for strict JSON: an infinite value (an unlimited sensing range)
    is written as the string ``"inf"`` (``"-inf"``); :func:`config_from_json` reads it back.

    >>> config_to_json(ScenarioConfig())["observation"]["sensing_range_m"]
    'inf'
    """
    validate("config", config, InstanceOf(ScenarioConfig))

    def safe(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: safe(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [safe(v) for v in value]
        if isinstance(value, float) and math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return value

    return safe(config.to_dict())


def config_from_json(data: dict[str, Any]) -> ScenarioConfig:
    """The :class:`~mapopt.config.ScenarioConfig` of a ``config`` written by
    :func:`config_to_json` (``summary.json``, ``sweep.json``).

    >>> config_from_json(config_to_json(ScenarioConfig())) == ScenarioConfig()
    True
    """

    def back(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: back(v) for k, v in value.items()}
        if isinstance(value, list):
            return [back(v) for v in value]
        if value in ("inf", "-inf"):
            return float(value)
        return value

    return ScenarioConfig.from_dict(back(data))


RUN_SCHEMA = "mapopt.run"
"""Value of the ``schema`` key of every run record."""
RUN_SCHEMA_VERSION = 2
"""Version of the run files' layout; records of another version (or none: older mapopt)
are recomputed. 2: ``record_sha256`` covers the record, ``fingerprint`` and
``planner_identity`` are required."""
_TOLERANCE = 1e-9  # relative slack of the physical bounds (rounding only)


class StoredRunError(ValueError):
    """A stored run that fails validation; the message names the file and the reason."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = Path(path)
        self.reason = reason


def arrays_digest(arrays: dict[str, np.ndarray]) -> str:
    """sha256 of a run's arrays: each key's name, dtype, shape and bytes, keys sorted."""
    validate("arrays", arrays, InstanceOf(dict, "a dict of arrays (a run's)"))
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{key}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def record_digest(record: dict[str, Any]) -> str:
    """sha256 of a run record's canonical JSON (keys sorted, no spaces) without its
    ``record_sha256``: every field that a score or a decision reads is covered."""
    validate("record", record, InstanceOf(dict, "a run record (a dict)"))
    body = {key: value for key, value in record.items() if key != "record_sha256"}
    text = json.dumps(
        body, sort_keys=True, separators=(",", ":"), allow_nan=False, default=json_default
    )
    return hashlib.sha256(text.encode()).hexdigest()


def save_run(
    out_dir: Path, record: dict[str, Any], arrays: dict[str, np.ndarray], root: Path
) -> None:
    npz, js = run_paths(out_dir, record["policy"], record["run"])
    arrays = {key: np.asarray(arrays[key]) for key in ARRAY_KEYS}
    record = {
        "schema": RUN_SCHEMA,
        "schema_version": RUN_SCHEMA_VERSION,
        **record,
        "n_maps": int(arrays["load"].shape[1]),
        "k_max": int(arrays["ue_mask"].shape[1]),
        "arrays_sha256": arrays_digest(arrays),
    }
    record = loads_json(dumps_json(record, default=json_default))  # as it will be read back
    record["record_sha256"] = record_digest(record)
    atomic_write(npz, lambda f: np.savez_compressed(f, **arrays), root=root)
    write_json(js, record, root=root)  # last: its presence marks the run done


def read_run(
    out_dir: str | os.PathLike,
    policy: str,
    run: int,
    *,
    fingerprint: str | None = None,
    config: ScenarioConfig | None = None,
    steps: int | None = None,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(record, arrays) of one stored run, validated; :class:`StoredRunError` if they fail.

    Checked: the record parses as strict JSON, has this schema version, matches its
    ``record_sha256``, belongs to this sweep (``fingerprint``: an intact run of another
    sweep raises a plain ``ValueError``) and to this policy and run (another policy's
    run of this sweep is a :class:`StoredRunError`: recomputed); the arrays load,
    match the record's checksum, have the shapes of ``steps`` slots, M MAPs and K UE
    slots (the record's, and ``config``'s when given), are finite and physically possible (rates
    between 0 and the demand, load and coverage in [0, 1], no negative counts
    or times, positions inside the zone); the record's scores are those of
    the arrays.
    """
    npz, js = run_paths(out_dir, policy, run)
    try:
        record = loads_json(js.read_text())
    except FileNotFoundError:
        raise StoredRunError(js, "missing") from None
    except (OSError, ValueError) as err:  # UnicodeDecodeError and JSONDecodeError too
        raise StoredRunError(js, f"unreadable record ({_one_line(err)})") from None
    if not isinstance(record, dict):
        raise StoredRunError(js, "the record is not a JSON object")
    current = (
        record.get("schema") == RUN_SCHEMA and record.get("schema_version") == RUN_SCHEMA_VERSION
    )
    if current:  # older layouts have no record checksum: the version check below names them
        _check_record_digest(js, record)
    if fingerprint is not None and record.get("fingerprint", fingerprint) != fingerprint:
        raise ValueError(f"{js} belongs to another sweep; use a fresh output directory")
    if record.get("policy") != policy:  # e.g. another policy's run copied here: play it again
        raise StoredRunError(js, f"a run of policy {record.get('policy')!r}, not {policy!r}")
    if "schema_version" not in record:
        raise StoredRunError(js, "no schema version (written by an older mapopt)")
    if record.get("schema") != RUN_SCHEMA or record["schema_version"] != RUN_SCHEMA_VERSION:
        raise StoredRunError(
            js,
            f"schema {record.get('schema')!r} version {record['schema_version']!r}; "
            f"this code reads {RUN_SCHEMA!r} version {RUN_SCHEMA_VERSION}",
        )
    _check_record(js, record, policy, run, steps, config)
    try:
        with open(npz, "rb") as f:
            if f.read(4) != b"PK\x03\x04":
                raise StoredRunError(npz, "unreadable (not an .npz archive)")
        with np.load(npz, allow_pickle=False) as data:
            missing = [key for key in ARRAY_KEYS if key not in data.files]
            if missing:
                raise StoredRunError(npz, f"lacks array(s) {', '.join(missing)}")
            arrays = {key: data[key] for key in ARRAY_KEYS}
    except StoredRunError:
        raise
    except FileNotFoundError:
        raise StoredRunError(npz, "missing") from None
    except Exception as err:  # BadZipFile, bad CRC-32, zlib.error, EOFError, ValueError, ...
        raise StoredRunError(npz, f"unreadable ({type(err).__name__}: {_one_line(err)})") from None
    _check_arrays(npz, arrays, record, config)
    if arrays_digest(arrays) != record["arrays_sha256"]:
        raise StoredRunError(npz, "checksum mismatch")
    _check_scores(js, record, arrays)
    return record, arrays


def _check_record_digest(js: Path, record: dict[str, Any]) -> None:
    digest = record.get("record_sha256")
    if _SHA256.convert(digest) is REJECT:
        raise StoredRunError(
            js, f"record_sha256={digest!r} is invalid: must be {_SHA256.describe()}"
        )
    try:
        actual = record_digest(record)
    except (TypeError, ValueError) as err:  # a number beyond float range (1e400 reads as inf)
        raise StoredRunError(js, f"unreadable record ({_one_line(err)})") from None
    if actual != digest:
        raise StoredRunError(js, "record checksum mismatch (a field was edited or damaged)")


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split())[:200] or type(err).__name__


class _Sha256(Constraint):
    """A sha256 hex digest (64 lower-case hexadecimal digits), kept as it is."""

    def __init__(self, description: str = "a sha256 hex digest") -> None:
        self.description = description

    def convert(self, value: Any) -> Any:
        ok = isinstance(value, str) and re.fullmatch(r"[0-9a-f]{64}", value)
        return value if ok else REJECT

    def describe(self) -> str:
        return self.description


class _Worded(Constraint):
    """The values ``inner`` accepts, described as ``text``: an exact value ("3", not "an
    integer in [3, 3]"), or a bound said without its rounding slack."""

    def __init__(self, inner: Constraint, text: str) -> None:
        self.inner, self.text = inner, text

    def convert(self, value: Any) -> Any:
        return self.inner.convert(value)

    def describe(self) -> str:
        return self.text


_SHA256 = _Sha256()
_ABSENT = object()  # the value of a field the record lacks: no constraint below accepts it

_RECORD_CONSTRAINTS: dict[str, Constraint] = {  # checked in this order, the first failure named
    "policy": InstanceOf(str, "a policy string"),
    "run": Integer(0),
    "steps": Integer(1),
    "n_maps": Integer(1),
    "k_max": Integer(0),
    "arrays_sha256": _SHA256,
    "sum_rate_mbps": Real(0),
    "served_fraction": Optional(_Worded(Real(0, 1 + _TOLERANCE), "a number in [0, 1]")),
    "violations": Integer(0),
    "failures": Optional(Integer(0)),
    "fingerprint": _Sha256("a sweep fingerprint (a sha256 hex digest)"),
    "planner_identity": InstanceOf(
        (type(None), bool, int, float, str, list, dict),
        "present (None for a planner without an identity)",
    ),
    "decision_ms_mean": Real(0),
}
"""What every field of a run record that a score or a decision reads may hold (the idiom
of the configs' ``_parameter_constraints``); :func:`_record_constraints` narrows the fields
that must equal the sweep's."""


def _record_constraints(
    policy: str, run: int, steps: int | None, config: ScenarioConfig | None
) -> dict[str, Constraint]:
    """:data:`_RECORD_CONSTRAINTS` with the fields this reader knows narrowed to their values."""
    table = dict(_RECORD_CONSTRAINTS)
    table["policy"] = _Worded(Options((policy,)), repr(policy))
    table["run"] = _Worded(Integer(run, run), str(run))
    if steps is not None:
        table["steps"] = _Worded(Integer(steps, steps), str(steps))
    if config is not None:
        table["n_maps"] = _Worded(Integer(config.n_maps, config.n_maps), str(config.n_maps))
        k = config.ue_capacity
        table["k_max"] = _Worded(Integer(k, k), str(k))
    return table


def _check_record(
    js: Path,
    record: dict[str, Any],
    policy: str,
    run: int,
    steps: int | None,
    config: ScenarioConfig | None,
) -> None:
    """Every field of :func:`_record_constraints` is what it may be; a
    :class:`StoredRunError` naming the file, the field, its value and what is allowed."""
    for key, constraint in _record_constraints(policy, run, steps, config).items():
        if constraint.convert(record.get(key, _ABSENT)) is REJECT:
            allowed = constraint.describe()
            raise StoredRunError(js, f"{key}={record.get(key)!r} is invalid: must be {allowed}")


def _check_arrays(
    npz: Path, a: dict[str, np.ndarray], record: dict[str, Any], config: ScenarioConfig | None
) -> None:
    t, m, k = record["steps"], record["n_maps"], record["k_max"]
    shapes = {
        "sum_rate_bps": (t,),
        "total_demand_bps": (t,),
        "load": (t, m),
        "coverage": (t,),
        "violations": (t,),
        "decision_s": (t,),
        "map_positions_m": (t + 1, m, 3),
        "ue_xy_m": (t + 1, k, 2),
        "ue_mask": (t + 1, k),
    }
    for key, shape in shapes.items():
        if a[key].shape != shape:
            raise StoredRunError(
                npz,
                f"{key} has shape {a[key].shape}; the record (steps={t}, n_maps={m}, "
                f"k_max={k}) needs {shape}",
            )
        kind = {"violations": "iu", "ue_mask": "b"}.get(key, "f")
        if a[key].dtype.kind not in kind:
            raise StoredRunError(npz, f"{key} has dtype {a[key].dtype}")
        if kind == "f" and not np.isfinite(a[key]).all():
            raise StoredRunError(npz, f"{key} holds NaN or infinite values")

    def bound(key: str, ok: np.ndarray, allowed: str) -> None:
        if not ok.all():
            bad = np.argwhere(~ok)[0]
            value = a[key][tuple(bad)].item()
            raise StoredRunError(
                npz, f"{key}[{', '.join(map(str, bad))}]={value!r} is outside {allowed}"
            )

    rate, demand = a["sum_rate_bps"], a["total_demand_bps"]
    bound("total_demand_bps", demand >= 0, "[0, inf)")
    bound("sum_rate_bps", rate >= 0, "[0, inf)")
    bound("sum_rate_bps", rate <= demand * (1 + _TOLERANCE), "[0, total_demand_bps] (the demand)")
    one = 1 + _TOLERANCE
    bound("load", (a["load"] >= 0) & (a["load"] <= one), "[0, 1]")
    bound("coverage", (a["coverage"] >= 0) & (a["coverage"] <= one), "[0, 1]")
    bound("violations", a["violations"] >= 0, "[0, inf)")
    bound("decision_s", a["decision_s"] >= 0, "[0, inf)")
    if config is not None:
        low, high = np.asarray(config.zone_low_m), np.asarray(config.zone_high_m)
        slack = _TOLERANCE * max(1.0, float(np.abs(high).max()))
        pos = a["map_positions_m"]
        bound("map_positions_m", (pos >= low - slack) & (pos <= high + slack), "the zone")
        xy, active = a["ue_xy_m"], a["ue_mask"][..., None]
        w = float(config.area_size_m) * (1 + 1e-6)  # float32 positions
        bound("ue_xy_m", ~active | ((xy >= -1e-6 * w) & (xy <= w)), "the area")


def _check_scores(js: Path, record: dict[str, Any], a: dict[str, np.ndarray]) -> None:
    """The record's summary numbers must be those of its arrays (same formulas)."""
    total = float(a["total_demand_bps"].sum())
    served = float(a["sum_rate_bps"].sum()) / total if total > 0 else None
    expected = {
        "sum_rate_mbps": float(a["sum_rate_bps"].mean()) / BPS_PER_MBPS,
        "served_fraction": served,
        "violations": int(a["violations"].sum()),
    }
    for key, value in expected.items():
        stored = record[key]
        if (value is None) != (stored is None) or (
            value is not None and not math.isclose(stored, value, rel_tol=1e-12, abs_tol=1e-12)
        ):
            raise StoredRunError(js, f"{key}={stored!r} is not that of the arrays ({value!r})")


def load_run(
    out_dir: str | os.PathLike,
    policy: str,
    run: int,
    *,
    config: ScenarioConfig | None = None,
) -> dict[str, np.ndarray]:
    """The per-slot arrays of one finished (policy, run), named as the fields of
    :class:`~mapopt.planning.Rollout`; validated (``config``: also against its
    sizes and zone), :class:`StoredRunError` (a ``ValueError``) naming the file if not."""
    validate("config", config, Optional(InstanceOf(ScenarioConfig)))
    return read_run(*_stored_run(out_dir, policy, run), config=config)[1]


def load_record(out_dir: str | os.PathLike, policy: str, run: int) -> dict[str, Any]:
    """The JSON record of one finished (policy, run), validated with its arrays."""
    return read_run(*_stored_run(out_dir, policy, run))[0]


def _stored_run(out_dir: Any, policy: Any, run: Any) -> tuple[Path, str, int]:
    """The checked arguments of a reader of one stored run: ``out_dir`` an existing
    directory, and a run of ``policy`` stored there (a ``ValueError`` naming which not)."""
    out = as_path("out_dir", out_dir)
    _, js = run_paths(out, policy, run)
    if not out.is_dir():
        raise invalid("out_dir", out_dir, "an existing sweep directory")
    if not js.is_file():
        raise StoredRunError(js, f"missing: no run {run} of policy {policy!r} is stored there")
    return out, policy, int(run)


def run_is_stored(out_dir: str | os.PathLike, policy: str, run: int, identity: Any) -> bool:
    """Whether (policy, run) has an intact record (this layout, its checksum) in
    ``out_dir`` written by a planner of this ``identity``: a cheap look at the record,
    without the arrays' validation that :func:`run_sweep` does before reusing it."""
    _, js = run_paths(out_dir, policy, run)
    try:
        record = loads_json(js.read_text())
        if not isinstance(record, dict) or record.get("schema_version") != RUN_SCHEMA_VERSION:
            return False
        _check_record_digest(js, record)
    except (OSError, ValueError):  # StoredRunError too
        return False
    return "planner_identity" in record and record["planner_identity"] == identity


def sweep_fingerprint(config: ScenarioConfig, seed: int, steps: int) -> str:
    """What makes two sweeps' runs interchangeable: the config, the seed and the slot count."""
    validate("config", config, InstanceOf(ScenarioConfig))
    seed, steps = validate("seed", seed, _SEED), validate("steps", steps, Integer(1))
    text = json.dumps(
        {"config": config.to_dict(), "seed": seed, "steps": steps},
        sort_keys=True,
        default=json_default,
    )
    return hashlib.sha256(text.encode()).hexdigest()
