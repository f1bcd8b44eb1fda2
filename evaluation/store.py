"""Stored runs (``DIR/runs/<policy-slug>/run_NNNNN.npz`` and its record ``.json``, written last:
it marks the run done), their checksums and checks on read; strict JSON, the config's JSON form,
the one-writer lock and the atomic writers of the outputs, all through :mod:`mapopt.storage`."""

from __future__ import annotations

import csv
import fcntl
import hashlib
import io
import json
import math
import os
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mapopt.config import ScenarioConfig
from mapopt.storage import as_path, atomic_write, open_lock_file
from mapopt.units import BPS_PER_MBPS, MS_PER_S
from mapopt.validation import REJECT, Constraint, InstanceOf, Integer, Optional, Real, validate

__all__ = [
    "BOUND_ARRAY_KEYS",
    "BOUND_SCHEMA",
    "FINGERPRINT_NEUTRAL_FIELDS",
    "RUN_SCHEMA",
    "RUN_SCHEMA_VERSION",
    "StoredRunError",
    "arrays_digest",
    "bound_paths",
    "config_from_json",
    "config_to_json",
    "load_record",
    "load_run",
    "load_runs",
    "policy_slug",
    "record_digest",
    "run_is_stored",
    "run_paths",
    "sweep_fingerprint",
]

RUN_SCHEMA = "mapopt.run"  # the ``schema`` of every run record
RUN_SCHEMA_VERSION = 2  # another version (or none: older mapopt) is recomputed
_LAYOUT = (RUN_SCHEMA, RUN_SCHEMA_VERSION)
_SEED = Integer(0)  # a SeedSequence entropy or spawn key: any integer >= 0
_TOLERANCE = 1e-9  # relative slack of the physical bounds (rounding only)
_ARRAYS = {  # a run's arrays (Rollout's fields) -> (shape: t slots, m MAPs, k UEs; dtype kinds)
    "sum_rate_bps": ("t", "f"),
    "total_demand_bps": ("t", "f"),
    "load": ("t m", "f"),
    "coverage": ("t", "f"),
    "violations": ("t", "iu"),
    "decision_s": ("t", "f"),
    "map_positions_m": ("t+1 m 3", "f"),
    "ue_xy_m": ("t+1 k 2", "f"),
    "ue_mask": ("t+1 k", "b"),
}
ARRAY_KEYS = tuple(_ARRAYS)


def dumps_json(data: Any, **kwargs: Any) -> str:
    """``json.dumps`` that refuses NaN and infinities (``ValueError``): strict JSON."""
    return json.dumps(data, allow_nan=False, **kwargs)


def loads_json(text: str) -> Any:
    """``json.loads`` that refuses the non-standard ``NaN``, ``Infinity`` and ``-Infinity``."""

    def refuse(name: str) -> Any:
        raise ValueError(f"{name} is not valid JSON")

    return json.loads(text, parse_constant=refuse)


def json_default(value: Any) -> Any:
    if isinstance(value, np.integer | np.floating):
        return int(value) if isinstance(value, np.integer) else float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


class DirectoryBusy(ValueError):
    """Another process holds the lock of an output directory."""


class DirectoryLock:
    """One writer per directory: an exclusive, non-blocking ``flock`` on ``DIR/.lock``, freed by
    :meth:`release`, the ``with`` block or the process's end (``kill -9`` too); not inherited.
    ``.lock`` must be a regular file with one link, else ``UnsafePathError`` (left as it is)."""

    NAME = ".lock"

    def __init__(self, directory: str | os.PathLike, root: str | os.PathLike | None = None) -> None:
        self.directory = Path(directory)
        self.path = self.directory / self.NAME
        self.root = self.directory if root is None else Path(root)  # no link below it followed
        self._fd: int | None = None

    def acquire(self) -> DirectoryLock:
        """Take the lock or raise :class:`DirectoryBusy` naming the holder's pid."""
        if self._fd is not None:
            raise RuntimeError(f"{self.path} is already held by this lock")
        fd = open_lock_file(self.path, root=self.root)  # a link or a hard link is refused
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
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    __enter__ = acquire

    def __exit__(self, *exc: object) -> None:
        self.release()


def policy_slug(policy: str) -> str:
    """File-system name of a policy string: readable, and unique by a short hash."""
    policy = validate("policy", policy, InstanceOf(str, "a policy string"))
    readable = re.sub(r"[^A-Za-z0-9.-]+", "_", policy.replace("=", "-")).strip("_") or "policy"
    return f"{readable[:60]}-{hashlib.sha1(policy.encode()).hexdigest()[:8]}"


def run_paths(out_dir: str | os.PathLike, policy: str, run: int) -> tuple[Path, Path]:
    """(npz, json) paths of one (policy, run) of the sweep in ``out_dir``."""
    out, run = as_path("out_dir", out_dir), validate("run", run, _SEED)
    base = out / "runs" / policy_slug(policy) / f"run_{run:05d}"
    return base.with_suffix(".npz"), base.with_suffix(".json")


def write_text(path: Path, text: str, *, root: str | os.PathLike | None) -> Path:
    """``text`` written atomically to ``path``, no link below ``root`` (the output directory)
    followed and a link at the name replaced, not followed (:mod:`mapopt.storage`)."""
    atomic_write(path, lambda f: f.write(text), binary=False, root=root)
    return path


def write_json(path: Path, data: Any, root: str | os.PathLike | None = None) -> None:
    write_text(path, dumps_json(data, indent=2, default=json_default) + "\n", root=root)


def write_csv(
    path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]], *, root: str | os.PathLike
) -> Path:
    """A CSV written as :func:`write_text` does: floats as ``repr`` (NaN and infinities as
    ``nan``), None as an empty cell."""

    def cell(v: Any) -> str:
        if isinstance(v, float | np.floating):
            return repr(float(v)) if math.isfinite(v) else "nan"
        return "" if v is None else str(v)

    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows([cell(v) for v in row] for row in rows)
    return write_text(path, buf.getvalue(), root=root)


def _walk(value: Any, leaf: Callable[[Any], Any]) -> Any:
    if isinstance(value, dict):
        return {k: _walk(v, leaf) for k, v in value.items()}
    return [_walk(v, leaf) for v in value] if isinstance(value, list | tuple) else leaf(value)


def config_to_json(config: ScenarioConfig) -> dict[str, Any]:
    """``config.to_dict()`` for strict JSON: an infinity (an unlimited sensing range) is the
    string ``"inf"`` (``"-inf"``), which :func:`config_from_json` reads back."""
    validate("config", config, InstanceOf(ScenarioConfig))
    inf = {math.inf: "inf", -math.inf: "-inf"}
    return _walk(config.to_dict(), lambda v: inf[v] if isinstance(v, float) and v in inf else v)


def config_from_json(data: dict[str, Any]) -> ScenarioConfig:
    """The config of a :func:`config_to_json` (``summary.json``, ``sweep.json``)."""
    back = _walk(data, lambda v: float(v) if isinstance(v, str) and v in ("inf", "-inf") else v)
    return ScenarioConfig.from_dict(back)


class StoredRunError(ValueError):
    """A stored run that fails validation; the message names the file and the reason."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = Path(path), reason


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
    """sha256 of a run record's canonical JSON (keys sorted, no spaces) but ``record_sha256``."""
    validate("record", record, InstanceOf(dict, "a run record (a dict)"))
    body = {key: value for key, value in record.items() if key != "record_sha256"}
    text = dumps_json(body, sort_keys=True, separators=(",", ":"), default=json_default)
    return hashlib.sha256(text.encode()).hexdigest()


def save_run(
    out_dir: Path, record: dict[str, Any], arrays: dict[str, np.ndarray], root: Path
) -> None:
    npz, js = run_paths(out_dir, record["policy"], record["run"])
    arrays = {key: np.asarray(arrays[key]) for key in ARRAY_KEYS}
    record = {"schema": RUN_SCHEMA, "schema_version": RUN_SCHEMA_VERSION, **record}
    record.update(n_maps=arrays["load"].shape[1], k_max=arrays["ue_mask"].shape[1])
    record["arrays_sha256"] = arrays_digest(arrays)
    record = loads_json(dumps_json(record, default=json_default))  # as it will be read back
    record["record_sha256"] = record_digest(record)
    atomic_write(npz, lambda f: np.savez_compressed(f, **arrays), root=root)
    write_json(js, record, root=root)  # last: its presence marks the run done


class _Rule(Constraint):
    """A value ``ok`` accepts, said as ``text``: "3", not "an integer in [3, 3]"."""

    def __init__(self, ok: Callable[[Any], Any], text: str) -> None:
        self.ok, self.text = ok, text

    def convert(self, value: Any) -> Any:
        return value if self.ok(value) else REJECT

    def describe(self) -> str:
        return self.text


def _is(inner: Constraint, text: str) -> _Rule:
    return _Rule(lambda v: inner.convert(v) is not REJECT, text)


def _sha256(text: str = "a sha256 hex digest") -> _Rule:
    return _Rule(lambda v: isinstance(v, str) and re.fullmatch("[0-9a-f]{64}", v), text)


_RECORD: dict[str, Constraint] = {  # a record's fields, checked in order, the first failure named
    "run": Integer(0),
    "steps": Integer(1),
    "n_maps": Integer(1),
    "k_max": Integer(0),
    "arrays_sha256": _sha256(),
    "sum_rate_mbps": Real(0),
    "served_fraction": Optional(_is(Real(0, 1 + _TOLERANCE), "a number in [0, 1]")),
    "violations": Integer(0),
    "failures": Optional(Integer(0)),
    "fingerprint": _sha256("a sweep fingerprint (a sha256 hex digest)"),
    "planner_identity": InstanceOf(
        (type(None), bool, int, float, str, list, dict),
        "present (None for a planner without an identity)",
    ),
    "decision_ms_mean": Real(0),
}
_ABSENT = object()  # the value of a field the record lacks: no constraint above accepts it


def _check(js: Path, record: dict[str, Any], key: str, constraint: Constraint) -> None:
    if constraint.convert(record.get(key, _ABSENT)) is REJECT:
        allowed = constraint.describe()
        raise StoredRunError(js, f"{key}={record.get(key)!r} is invalid: must be {allowed}")


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split())[:200] or type(err).__name__


def _read_record(js: Path) -> dict[str, Any]:
    try:
        record = loads_json(js.read_text())
    except FileNotFoundError:
        raise StoredRunError(js, "missing") from None
    except (OSError, ValueError) as err:  # UnicodeDecodeError and JSONDecodeError too
        raise StoredRunError(js, f"unreadable record ({_one_line(err)})") from None
    if not isinstance(record, dict):
        raise StoredRunError(js, "the record is not a JSON object")
    return record


def _check_digest(js: Path, record: dict[str, Any]) -> None:
    _check(js, record, "record_sha256", _sha256())
    try:
        actual = record_digest(record)
    except (TypeError, ValueError) as err:  # a number beyond float range (1e400 is inf)
        raise StoredRunError(js, f"unreadable record ({_one_line(err)})") from None
    if actual != record["record_sha256"]:
        raise StoredRunError(js, "record checksum mismatch (a field was edited or damaged)")


def _read_npz(npz: Path, keys: Sequence[str]) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of a stored ``.npz`` (no pickles); anything else a
    :class:`StoredRunError` naming the file."""
    try:
        with open(npz, "rb") as f:
            if f.read(4) != b"PK\x03\x04":
                raise StoredRunError(npz, "unreadable (not an .npz archive)")
        with np.load(npz, allow_pickle=False) as data:
            missing = [key for key in keys if key not in data.files]
            if missing:
                raise StoredRunError(npz, f"lacks array(s) {', '.join(missing)}")
            return {key: data[key] for key in keys}
    except StoredRunError:
        raise
    except FileNotFoundError:
        raise StoredRunError(npz, "missing") from None
    except Exception as err:  # BadZipFile, bad CRC-32, zlib.error, EOFError, ValueError, ...
        raise StoredRunError(npz, f"unreadable ({type(err).__name__}: {_one_line(err)})") from None


def read_run(
    out_dir: str | os.PathLike,
    policy: str,
    run: int,
    *,
    fingerprint: str | None = None,
    config: ScenarioConfig | None = None,
    steps: int | None = None,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(record, arrays) of one stored run, validated, else :class:`StoredRunError`; an intact
    run of another sweep (``fingerprint``) is a plain ``ValueError``: it stops the sweep."""
    npz, js = run_paths(out_dir, policy, run)
    record = _read_record(js)
    if (record.get("schema"), record.get("schema_version")) == _LAYOUT:
        _check_digest(js, record)  # older layouts have none: the version check below names them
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
    exact = {"run": run, "steps": steps}  # the values this reader knows, said as they are
    if config is not None:
        exact.update(n_maps=config.n_maps, k_max=config.ue_capacity)
    for key, constraint in _RECORD.items():
        value = exact.get(key)
        _check(
            js, record, key, constraint if value is None else _is(Integer(value, value), str(value))
        )
    arrays = _read_npz(npz, ARRAY_KEYS)
    _check_arrays(npz, js, arrays, record, config)
    return record, arrays


def _check_arrays(npz: Path, js: Path, a: dict, record: dict, config: Any) -> None:
    """Shapes, dtypes, finite and physically possible values, checksum, then the scores."""
    t, m, k = record["steps"], record["n_maps"], record["k_max"]
    sizes = {"t": t, "t+1": t + 1, "m": m, "k": k, "2": 2, "3": 3}
    for key, (dims, kinds) in _ARRAYS.items():
        shape = tuple(sizes[d] for d in dims.split())
        if a[key].shape != shape:
            raise StoredRunError(
                npz,
                f"{key} has shape {a[key].shape}; the record (steps={t}, n_maps={m}, "
                f"k_max={k}) needs {shape}",
            )
        if a[key].dtype.kind not in kinds:
            raise StoredRunError(npz, f"{key} has dtype {a[key].dtype}")
        if kinds == "f" and not np.isfinite(a[key]).all():
            raise StoredRunError(npz, f"{key} holds NaN or infinite values")
    rate, demand, one = a["sum_rate_bps"], a["total_demand_bps"], 1 + _TOLERANCE
    bounds = [  # (array, where it is possible, what is allowed), checked in this order
        ("total_demand_bps", demand >= 0, "[0, inf)"),
        ("sum_rate_bps", rate >= 0, "[0, inf)"),
        ("sum_rate_bps", rate <= demand * one, "[0, total_demand_bps] (the demand)"),
        ("load", (a["load"] >= 0) & (a["load"] <= one), "[0, 1]"),
        ("coverage", (a["coverage"] >= 0) & (a["coverage"] <= one), "[0, 1]"),
        ("violations", a["violations"] >= 0, "[0, inf)"),
        ("decision_s", a["decision_s"] >= 0, "[0, inf)"),
    ]
    if config is not None:
        low, high = np.asarray(config.zone_low_m), np.asarray(config.zone_high_m)
        slack = _TOLERANCE * max(1.0, float(np.abs(high).max()))
        pos, xy, active = a["map_positions_m"], a["ue_xy_m"], a["ue_mask"][..., None]
        w = float(config.area_size_m) * (1 + 1e-6)  # float32 positions
        bounds.append(("map_positions_m", (pos >= low - slack) & (pos <= high + slack), "the zone"))
        bounds.append(("ue_xy_m", ~active | ((xy >= -1e-6 * w) & (xy <= w)), "the area"))
    for key, ok, allowed in bounds:
        if not ok.all():
            bad = np.argwhere(~ok)[0]
            value = a[key][tuple(bad)].item()
            where = ", ".join(map(str, bad))
            raise StoredRunError(npz, f"{key}[{where}]={value!r} is outside {allowed}")
    if arrays_digest(a) != record["arrays_sha256"]:
        raise StoredRunError(npz, "checksum mismatch")
    total = float(demand.sum())
    scores = {  # the record's, by the harness's formulas
        "sum_rate_mbps": float(rate.mean()) / BPS_PER_MBPS,
        "served_fraction": float(rate.sum()) / total if total > 0 else None,
        "violations": int(a["violations"].sum()),
    }
    for key, value in scores.items():
        stored = record[key]
        if (value is None) != (stored is None) or (
            value is not None and not math.isclose(stored, value, rel_tol=1e-12, abs_tol=1e-12)
        ):
            raise StoredRunError(js, f"{key}={stored!r} is not that of the arrays ({value!r})")


# -- the certified bound U(t) of a run seed (baselines.bound_episode), stored beside the runs --
BOUND_SCHEMA = "mapopt.bound"  # the ``schema`` of every bound record
BOUND_SCHEMA_VERSION = 1
_BOUND_ARRAYS = {  # EpisodeBound's (S,) arrays -> dtype kinds
    "slots": "iu",
    "bound_bps": "f",
    "best_bps": "f",
    "gap": "f",
    "proven": "b",
    "elapsed_s": "f",
}
BOUND_ARRAY_KEYS = tuple(_BOUND_ARRAYS)
#: What a stored bound must have been computed with to be kept (else it is computed again).
BOUND_SETTINGS = ("slots_requested", "max_programmes", "gap_target")


def bound_paths(out_dir: str | os.PathLike, run: int) -> tuple[Path, Path]:
    """(npz, json) paths of the bound of run ``run``'s seed: ``DIR/bound/run_NNNNN``, apart
    from ``DIR/runs/`` (no policy's: one per run seed, whatever the planners)."""
    out, run = as_path("out_dir", out_dir), validate("run", run, _SEED)
    base = out / "bound" / f"run_{run:05d}"
    return base.with_suffix(".npz"), base.with_suffix(".json")


def save_bound(
    out_dir: Path, record: dict[str, Any], arrays: dict[str, np.ndarray], root: Path
) -> None:
    """Store a run seed's bound as :func:`save_run` stores a run: arrays, then the record with
    both checksums (written last: its presence marks the bound done)."""
    npz, js = bound_paths(out_dir, record["run"])
    arrays = {key: np.asarray(arrays[key]) for key in BOUND_ARRAY_KEYS}
    record = {"schema": BOUND_SCHEMA, "schema_version": BOUND_SCHEMA_VERSION, **record}
    record["arrays_sha256"] = arrays_digest(arrays)
    record = loads_json(dumps_json(record, default=json_default))  # as it will be read back
    record["record_sha256"] = record_digest(record)
    atomic_write(npz, lambda f: np.savez_compressed(f, **arrays), root=root)
    write_json(js, record, root=root)


def read_bound(
    out_dir: str | os.PathLike,
    run: int,
    *,
    fingerprint: str,
    steps: int,
    slots: np.ndarray,
    settings: dict[str, Any],
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(record, arrays) of run ``run``'s stored bound, checked: checksums, the sweep
    (``fingerprint``, ``steps``), the ``settings`` it was computed with
    (:data:`BOUND_SETTINGS`), the bounded ``slots`` exactly, and 0 <= best <= bound (finite),
    gap >= 0, times >= 0; else :class:`StoredRunError` naming the file (computed again)."""
    npz, js = bound_paths(out_dir, run)
    record = _read_record(js)
    if (record.get("schema"), record.get("schema_version")) != (BOUND_SCHEMA,
                                                                BOUND_SCHEMA_VERSION):  # fmt: skip
        raise StoredRunError(
            js,
            f"schema {record.get('schema')!r} version {record.get('schema_version')!r}; this "
            f"code reads {BOUND_SCHEMA!r} version {BOUND_SCHEMA_VERSION}",
        )
    _check_digest(js, record)
    if record.get("fingerprint") != fingerprint:
        raise StoredRunError(js, "the bound of another sweep (config, seed or steps)")
    want = {"run": run, "steps": steps, **{k: settings[k] for k in BOUND_SETTINGS}}
    for key, value in want.items():
        if record.get(key) != value:  # slots_requested is the sweep's bound_slots argument
            name = "bound_slots" if key == "slots_requested" else key
            said = f"stored with {name}={record.get(key)!r}, this sweep asks for {name}={value!r}"
            raise StoredRunError(js, said)
    _check(js, record, "arrays_sha256", _sha256())
    a = _read_npz(npz, BOUND_ARRAY_KEYS)
    for key, kinds in _BOUND_ARRAYS.items():
        if a[key].shape != slots.shape or a[key].dtype.kind not in kinds:
            raise StoredRunError(npz, f"{key} has shape {a[key].shape} and dtype {a[key].dtype}; "
                                 f"needs {slots.shape} of kind {kinds!r}")  # fmt: skip
    if not np.array_equal(a["slots"], slots):
        raise StoredRunError(npz, f"slots={a['slots'].tolist()}; this sweep bounds "
                             f"{slots.tolist()}")  # fmt: skip
    bound, best, one = a["bound_bps"], a["best_bps"], 1 + _TOLERANCE
    checks = [  # (array, where it is possible, what is allowed), in this order
        ("bound_bps", np.isfinite(bound) & (bound >= 0), "[0, inf)"),
        ("best_bps", np.isfinite(best) & (best >= 0) & (best <= bound * one),
         "[0, bound_bps]"),
        ("gap", a["gap"] >= 0, "[0, inf]"),
        ("elapsed_s", np.isfinite(a["elapsed_s"]) & (a["elapsed_s"] >= 0), "[0, inf)"),
    ]  # fmt: skip
    for key, ok, allowed in checks:
        if not ok.all():
            i = int(np.argwhere(~ok)[0, 0])
            raise StoredRunError(npz, f"{key}[{i}]={a[key][i].item()!r} is outside {allowed}")
    if arrays_digest(a) != record["arrays_sha256"]:
        raise StoredRunError(npz, "checksum mismatch")
    return record, a


def _stored(out_dir: Any, policy: Any, run: Any, config: Any) -> tuple[dict, dict]:
    """:func:`read_run` of a run that ``out_dir`` (an existing directory) must hold."""
    out = as_path("out_dir", out_dir)
    _, js = run_paths(out, policy, run)
    validate("out_dir", out_dir, _Rule(lambda _: out.is_dir(), "an existing sweep directory"))
    if not js.is_file():
        raise StoredRunError(js, f"missing: no run {run} of policy {policy!r} is stored there")
    return read_run(out, policy, int(run), config=config)


def load_run(
    out_dir: str | os.PathLike, policy: str, run: int, *, config: ScenarioConfig | None = None
) -> dict[str, np.ndarray]:
    """The checked per-slot arrays of one stored (policy, run), named as ``Rollout``'s fields
    (``config``: also checked against its sizes and zone)."""
    validate("config", config, Optional(InstanceOf(ScenarioConfig)))
    return _stored(out_dir, policy, run, config)[1]


def load_record(out_dir: str | os.PathLike, policy: str, run: int) -> dict[str, Any]:
    """The JSON record of one stored (policy, run), checked with its arrays."""
    return _stored(out_dir, policy, run, None)[0]


def run_is_stored(out_dir: str | os.PathLike, policy: str, run: int, identity: Any) -> bool:
    """Whether (policy, run) has an intact record of this layout by a planner of this
    ``identity``: a cheap look, without the checks of the arrays that :func:`read_run` does."""
    _, js = run_paths(out_dir, policy, run)
    try:
        record = _read_record(js)
        if record.get("schema_version") != RUN_SCHEMA_VERSION:
            return False
        _check_digest(js, record)
    except ValueError:  # StoredRunError: missing, unreadable or damaged
        return False
    return "planner_identity" in record and record["planner_identity"] == identity


#: Config fields added after sweeps were first stored, each with its neutral value: the one
#: that behaves as the code before the field did. A config holding it is fingerprinted as if
#: the field did not exist, so the runs stored before it was added stay this sweep's runs
#: instead of being refused as another's (hours of stored work). A field added to
#: ScenarioConfig goes here with that value, or every stored sweep is recomputed once;
#: tests/test_store_fingerprint.py fails on a new field that is in neither list.
FINGERPRINT_NEUTRAL_FIELDS: dict[str, Any] = {
    "link.shadowing_field_features": 64,  # read only by shadowing_correlation='field' (new)
}


def sweep_fingerprint(config: ScenarioConfig, seed: int, steps: int) -> str:
    """What makes two sweeps' runs interchangeable: the config, the seed and the slot count
    (a field of :data:`FINGERPRINT_NEUTRAL_FIELDS` at its neutral value left out)."""
    validate("config", config, InstanceOf(ScenarioConfig))
    seed, steps = validate("seed", seed, _SEED), validate("steps", steps, Integer(1))
    as_dict = config.to_dict()
    for dotted, neutral in FINGERPRINT_NEUTRAL_FIELDS.items():
        *parents, name = dotted.split(".")
        section = as_dict
        for part in parents:
            section = section[part]
        if section[name] == neutral:
            del section[name]
    data = {"config": as_dict, "seed": seed, "steps": steps}
    text = json.dumps(data, sort_keys=True, default=json_default)
    return hashlib.sha256(text.encode()).hexdigest()


#: The columns of :attr:`StoredRuns.per_slot`, one row per (policy, run, slot t): rates in
#: Mbps, ``load`` the mean over the MAPs, ``decision_ms`` the wall time of the slot's decision.
PER_SLOT_TABLE = ("policy", "run", "t", "sum_rate_mbps", "demand_mbps", "coverage", "load")
PER_SLOT_TABLE += ("violations", "decision_ms")


@dataclass(frozen=True)
class StoredRuns:
    """A sweep's stored runs, every one checked as :func:`load_run` checks it (see
    :func:`load_runs`): ``arrays`` and ``records`` per (policy, run), in policy order and run
    order; ``per_slot``: the long-format table of :data:`PER_SLOT_TABLE` (a pandas DataFrame
    where pandas is importable, else a dict of numpy columns); ``config``, ``seed``, ``steps``:
    the sweep's."""

    arrays: dict[tuple[str, int], dict[str, np.ndarray]]
    records: dict[tuple[str, int], dict[str, Any]]
    per_slot: Any
    config: ScenarioConfig
    seed: int
    steps: int

    @property
    def policies(self) -> list[str]:
        """The policies, in the order of ``arrays``."""
        return list(dict.fromkeys(p for p, _ in self.arrays))


def _sweep_manifest(out: Path) -> tuple[ScenarioConfig, int, int, str]:
    """(config, seed, steps, fingerprint) of ``out``'s ``sweep.json``, checked."""
    path = out / "sweep.json"
    try:
        data = loads_json(path.read_text())
        config = config_from_json(data["config"])
        seed, steps = (
            validate("seed", data["seed"], _SEED),
            validate("steps", data["steps"], Integer(1)),
        )
    except FileNotFoundError:
        raise ValueError(f"out_dir={str(out)!r} is invalid: must be a sweep directory (it has "
                         "no sweep.json)") from None  # fmt: skip
    except (OSError, ValueError, TypeError, KeyError) as err:
        raise StoredRunError(path, f"unreadable sweep manifest ({_one_line(err)})") from None
    fingerprint = sweep_fingerprint(config, seed, steps)
    if data.get("fingerprint") != fingerprint:
        raise StoredRunError(path, "its fingerprint is not that of its config, seed and steps")
    return config, seed, steps, fingerprint


def _stored_policies(out: Path) -> list[str]:
    """Every policy with a run record in ``out``: ``summary.json``'s order, then the others
    sorted (a record names its policy; one that does not is a :class:`StoredRunError`)."""
    found = set()
    for js in sorted((out / "runs").glob("*/run_*.json")):
        policy = _read_record(js).get("policy")
        if not isinstance(policy, str):
            raise StoredRunError(js, f"policy={policy!r} is invalid: must be a policy string")
        found.add(policy)
    try:
        first = list(loads_json((out / "summary.json").read_text())["policies"])
    except (OSError, ValueError, TypeError, KeyError):  # no summary yet (a sweep under way)
        first = []
    return [p for p in first if p in found] + sorted(found.difference(first))


def load_runs(out_dir: str | os.PathLike, policies: Sequence[str] | None = None) -> StoredRuns:
    """Every stored run of the sweep in ``out_dir`` (``policies``: those policy strings, as
    given to the sweep; None: every policy stored there), each checked against the sweep's
    config, seed and steps (``sweep.json``) as :func:`load_run` checks it: a damaged run raises
    :class:`StoredRunError` naming its file. Arrays are named as ``Rollout``'s fields (MAP
    positions (T+1, M, 3) in m, UE positions and mask, per-slot rates in bit/s, ...).

    >>> import tempfile
    >>> from evaluation.harness import run_sweep
    >>> from mapopt import ScenarioConfig
    >>> out = tempfile.TemporaryDirectory()
    >>> _ = run_sweep(ScenarioConfig(n_ues=6), ["hover", "random"], runs=2, steps=3, seed=0,
    ...               out_dir=out.name, progress=False, plots=False)
    >>> runs = load_runs(out.name)
    >>> runs.policies, sorted(runs.arrays)[:2]
    (['hover', 'random'], [('hover', 0), ('hover', 1)])
    >>> runs.arrays["random", 1]["map_positions_m"].shape  # (T+1, M, 3)
    (4, 3, 3)
    >>> len(runs.per_slot["sum_rate_mbps"])  # 2 policies x 2 runs x 3 slots, long format
    12
    >>> out.cleanup()
    """
    out = as_path("out_dir", out_dir)
    validate("out_dir", out_dir, _Rule(lambda _: out.is_dir(), "an existing sweep directory"))
    config, seed, steps, fingerprint = _sweep_manifest(out)
    stored = _stored_policies(out)
    if policies is None:
        policies = stored
    elif isinstance(policies, str) or not isinstance(policies, Sequence):
        raise TypeError(f"policies={policies!r} is invalid: must be a list of policy strings")
    for i, p in enumerate(policies):
        validate(f"policies[{i}]", p, InstanceOf(str, "a policy string"))
        if p not in stored:
            have = ", ".join(map(repr, stored)) or "none"
            raise ValueError(f"policies[{i}]={p!r} is invalid: must be a policy with runs "
                             f"stored in {out} (stored: {have})")  # fmt: skip
    arrays, records = {}, {}
    for p in dict.fromkeys(policies):
        folder = run_paths(out, p, 0)[1].parent
        for js in sorted(folder.glob("run_*.json")):
            run = int(js.stem.removeprefix("run_")) if js.stem[4:].isdigit() else None
            if run is None or run_paths(out, p, run)[1] != js:
                raise StoredRunError(js, "not a run file name (run_NNNNN.json)")
            record, a = read_run(out, p, run, fingerprint=fingerprint, config=config, steps=steps)
            arrays[p, run], records[p, run] = a, record
    return StoredRuns(arrays, records, _per_slot_table(arrays), config, seed, steps)


def _per_slot_table(arrays: dict[tuple[str, int], dict[str, np.ndarray]]) -> Any:
    """The long-format table of :data:`PER_SLOT_TABLE`: a DataFrame, or a dict of columns."""
    parts: dict[str, list[np.ndarray]] = {c: [] for c in PER_SLOT_TABLE}
    for (policy, run), a in arrays.items():
        t = a["sum_rate_bps"].shape[0]
        values = {"policy": np.full(t, policy, dtype=object), "run": np.full(t, run),
                  "t": np.arange(t), "sum_rate_mbps": a["sum_rate_bps"] / BPS_PER_MBPS,
                  "demand_mbps": a["total_demand_bps"] / BPS_PER_MBPS,
                  "coverage": a["coverage"], "load": a["load"].mean(axis=1),
                  "violations": a["violations"].astype(np.int64),
                  "decision_ms": a["decision_s"] * MS_PER_S}  # fmt: skip
        for c in PER_SLOT_TABLE:
            parts[c].append(values[c])
    empty = {"policy": object, "run": np.int64, "t": np.int64, "violations": np.int64}
    columns = {c: np.concatenate(x) if x else np.zeros(0, empty.get(c, float))
               for c, x in parts.items()}  # fmt: skip
    try:
        import pandas
    except ImportError:
        return columns
    return pandas.DataFrame(columns)
