"""The flight viewer: one self-contained HTML page of a stored sweep's deployment, every planner
side by side in 3D (MAP paths, UEs, who serves whom, the MBS, the zone and, where the sweep's
config has a city, its buildings as prisms) under one time slider.

Serving links are not stored with a run: each planner's stored MAP path is flown again through
:func:`mapopt.planning.rollout` (the one episode loop) on the run's scenario seed, and its
``on_step`` hook reads each slot's association. The replay must give back the stored sum-rate
(bit for bit; to ``REPLAY_RTOL`` where a stored step is no lattice move), else the page is
refused. plotly's bundle is inlined: the page needs no network and opens from ``file://``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evaluation import store
from evaluation.harness import scenario_seed
from evaluation.policies import parse_policy, split_policy_list
from mapopt.city import scenario_city
from mapopt.config import ScenarioConfig
from mapopt.kinematics import unit_moves
from mapopt.network import MBS
from mapopt.planning import PlannerState, rollout
from mapopt.storage import as_path
from mapopt.units import BPS_PER_GBPS
from mapopt.validation import InstanceOf, Integer, as_float_array, invalid, invalid_type, validate

__all__ = ["MAX_FRAMES", "REPLAY_RTOL", "flight_figure", "flight_page", "replay_serving"]

MAX_FRAMES = 300  # slider positions at most: a longer run shows every stride-th slot
REPLAY_RTOL = 1e-9  # a replayed sum-rate this close to the stored one is the same episode
_GREY = "#7f7f7f"  # the MBS's links and UEs
_ANIMATE = {"mode": "immediate", "frame": {"duration": 0, "redraw": True}, "transition": {}}


class _PathPlanner:
    """Flies a stored path (T + 1, M, 3): a slot's lattice move indices where each step is one
    move (the very moves flown: an exact replay), else its stored displacements."""

    name = "replay"

    def __init__(self, positions_m: np.ndarray, step_m: float) -> None:
        steps = np.diff(positions_m, axis=0) / step_m
        match = np.abs(steps[:, :, None] - unit_moves()[None, None]).max(axis=-1) < 1e-9
        self.moves = np.where(match.any(axis=-1), match.argmax(axis=-1), -1)
        self.positions_m = positions_m

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        pass

    def act(self, state: PlannerState) -> np.ndarray:
        t = state.t
        if (self.moves[t] >= 0).all():
            return self.moves[t].astype(np.int64)
        return self.positions_m[t + 1] - self.positions_m[t]


def replay_serving(
    arrays: dict[str, np.ndarray], config: ScenarioConfig, seed: int, label: str = "the run"
) -> tuple[np.ndarray, bool]:
    """(serving, exact) of a stored run's ``arrays`` flown again on scenario ``seed``: serving
    (T, K) ints per slot (MAP index, ``MBS`` -1 or ``INACTIVE``), exact: the sum-rate came back
    bit for bit. ``ValueError`` naming ``label`` when the replay leaves the stored positions or
    sum-rate (the run was made by another configuration or mapopt version)."""
    validate("config", config, InstanceOf(ScenarioConfig))
    seed = validate("seed", seed, Integer(0))
    validate("label", label, InstanceOf(str))
    if not isinstance(arrays, Mapping) or not {"map_positions_m", "sum_rate_bps"} <= set(arrays):
        raise invalid_type("arrays", arrays, "a stored run's arrays (evaluation.store.load_run)")
    positions = as_float_array("arrays['map_positions_m']", arrays["map_positions_m"])
    rate = as_float_array("arrays['sum_rate_bps']", arrays["sum_rate_bps"])
    if rate.ndim != 1 or positions.shape != (rate.shape[0] + 1, config.n_maps, 3):
        shapes = f"arrays of shapes {positions.shape}, {rate.shape}"
        raise invalid("arrays", shapes, "(T + 1, M, 3) positions, (T,) sum-rates of M MAPs")
    serving: list[np.ndarray] = []

    def collect(t: int, env: Any, info: dict[str, Any]) -> None:
        serving.append(info["serving"][0].copy())

    planner = _PathPlanner(positions, config.step_m)
    out = rollout(planner, config, seed, rate.shape[0], on_step=collect)
    same_path = np.allclose(out.map_positions_m, positions, rtol=0, atol=1e-6)
    if not (same_path and np.allclose(out.sum_rate_bps, rate, rtol=REPLAY_RTOL, atol=0)):
        worst = float(np.max(np.abs(out.sum_rate_bps - rate) / np.maximum(rate, 1.0)))
        raise ValueError(
            f"{label}: replaying its stored trajectory with this config on scenario "
            f"seed={seed} does not reproduce it (sum-rate off by up to {worst:.2g} relative): "
            "it was made by another configuration or mapopt version; run the sweep again"
        )
    return np.stack(serving), bool(np.array_equal(out.sum_rate_bps, rate))


def _stored_policies(out: Path) -> list[str]:
    """The policies stored under ``out/runs``: the summary's order, then the others by name."""
    found = set()
    for folder in (p for p in (out / "runs").iterdir() if p.is_dir()):
        for js in sorted(folder.glob("run_*.json"))[:1]:
            policy = store.loads_json(js.read_text()).get("policy")
            if isinstance(policy, str) and store.policy_slug(policy) == folder.name:
                found.add(policy)
    try:
        order = list(store.loads_json((out / "summary.json").read_text())["policies"])
    except (OSError, ValueError, KeyError, TypeError):  # no summary yet (an unfinished sweep)
        order = []
    return [p for p in order if p in found] + sorted(found.difference(order))


def _canonical(text: str) -> str | None:
    try:
        return parse_policy(text).canonical
    except ValueError:  # not a policy string of this registry: only its own spelling matches
        return None


def _chosen(policies: Any, stored: list[str]) -> list[str]:
    """The stored policies named by ``policies`` (any spelling of one: tau for tau_c)."""
    if policies is None:
        return stored
    items = split_policy_list(policies) if isinstance(policies, str) else policies
    if not isinstance(items, list | tuple):
        raise invalid_type("policies", policies, "None, a list of policy strings or one str")
    if not items:
        raise invalid("policies", policies, "at least one stored policy")
    spelt = {_canonical(p): p for p in stored}
    chosen = []
    for i, p in enumerate(items):
        validate(f"policies[{i}]", p, InstanceOf(str, "a policy string"))
        match = p if p in stored else spelt.get(_canonical(p))
        if match is None:
            raise invalid(f"policies[{i}]", p, f"a stored policy: {', '.join(stored) or 'none'}")
        chosen.append(match)
    return list(dict.fromkeys(chosen))


def _colour(i: int) -> str:
    from matplotlib import colormaps
    from matplotlib.colors import to_hex

    return to_hex(colormaps["tab10"](i % 10))  # MAP i in trajectories.png's colour C<i>


def _xyz(points: np.ndarray) -> dict[str, list]:
    """x, y, z lists of (N, 3) points, rounded to cm (a smaller page, nothing visible lost);
    NaN rows become None: plotly's gaps."""
    rounded = np.round(np.asarray(points, dtype=float), 2).tolist()
    cols = zip(*rounded, strict=True) if rounded else ([], [], [])
    return {k: [None if math.isnan(v) else v for v in c] for k, c in zip("xyz", cols, strict=True)}


def _segments(starts: np.ndarray, ends: np.ndarray) -> dict[str, list]:
    """Line segments start -> end, a gap after each."""
    gaps = np.full_like(starts, np.nan)
    return _xyz(np.stack([starts, ends, gaps], axis=1).reshape(-1, 3))


def _moving(p: dict, f: int, scene: str, first: bool, config: ScenarioConfig) -> list[dict]:
    """The traces of one planner that move with the slider, at position index ``f`` (after
    slot f - 1; the start at 0, before any association)."""
    pos, mask, m = p["map_positions_m"][f], p["ue_mask"][f], p["map_positions_m"].shape[1]
    ue = np.column_stack([p["ue_xy_m"][f], np.full(mask.size, config.link.ue_height_m)])[mask]
    who = (p["serving"][f - 1] if f else np.full(mask.size, -3))[mask]
    count = [int((who == i).sum()) for i in range(m)]
    base = {"type": "scatter3d", "scene": scene, "hoverinfo": "skip"}
    traces = [
        {**base, "mode": "lines", "name": f"MAP {i} links", "legendgroup": "link",
         "showlegend": False, "line": {"color": _colour(i), "width": 2},
         **_segments(np.tile(pos[i], (count[i], 1)), ue[who == i])}
        for i in range(m)
    ]  # fmt: skip
    mbs = np.tile(config.mbs_position_m, (int((who == MBS).sum()), 1))
    traces.append(
        {**base, "mode": "lines", "name": "MBS links", "legendgroup": "mbslink",
         "showlegend": False, "opacity": 0.5, "line": {"color": _GREY, "width": 1, "dash": "dot"},
         **_segments(mbs, ue[who == MBS])}
    )  # fmt: skip
    text = [f"MAP {i}: ({x:.1f}, {y:.1f}, {z:.1f}) m, {n} UEs" for i, ((x, y, z), n) in
            enumerate(zip(pos, count, strict=True))]  # fmt: skip
    traces.append(
        {**base, "mode": "markers", "name": "MAPs now", "legendgroup": "maps", "showlegend": first,
         "uid": f"maps-{scene}", "text": text, "hovertemplate": "%{text}<extra></extra>",
         "hoverinfo": None, "marker": {"size": 7, "symbol": "diamond", "color":
         [_colour(i) for i in range(m)], "line": {"color": "black", "width": 1}}, **_xyz(pos)}
    )  # fmt: skip
    served = [f"UE on MAP {i}" if i >= 0 else "UE on the MBS" if i == MBS else "UE" for i in who]
    traces.append(
        {**base, "mode": "markers", "name": "UEs (colour: server; x: on the MBS)",
         "legendgroup": "ues", "showlegend": first, "text": served, "hoverinfo": None,
         "hovertemplate": "%{text}<extra></extra>", "marker": {"size": 3.5, "color":
         [_colour(i) if i >= 0 else _GREY for i in who], "symbol":
         ["x" if i == MBS else "circle" for i in who]}, **_xyz(ue)}
    )  # fmt: skip
    return traces


def _paths(p: dict, scene: str, first: bool) -> list[dict]:
    """Each MAP's path, at its start: the page's script lengthens it slot by slot (frames
    holding every path so far would grow as the square of the slots)."""
    return [
        {"type": "scatter3d", "scene": scene, "hoverinfo": "skip", "mode": "lines",
         "name": f"MAP {i} path", "legendgroup": f"map{i}", "showlegend": first,
         "line": {"color": _colour(i), "width": 4}, **_xyz(path[:1])}
        for i, path in enumerate(p["map_positions_m"].transpose(1, 0, 2))
    ]  # fmt: skip


# On each frame (slider, play or Plotly.animate) every path is cut at that slot from the whole
# path in layout.meta.paths: {trace index: [x, y, z]}, one copy in the page.
_GROW_PATHS = """
var gd = document.getElementById('{plot_id}'), paths = gd.layout.meta.paths;
var at = Object.keys(paths).map(Number);
gd.on('plotly_animatingframe', function (e) {
  var n = Number(e.name) + 1;
  var cut = function (k) { return at.map(function (i) { return paths[i][k].slice(0, n); }); };
  Plotly.restyle(gd, {x: cut(0), y: cut(1), z: cut(2)}, at);
});
"""


def _fixed(scene: str, first: bool, config: ScenarioConfig) -> list[dict]:
    """The zone's box, the MBS and the links' legend keys: drawn once."""
    lo, hi = np.asarray(config.zone_low_m), np.asarray(config.zone_high_m)
    corner = np.array([[(lo, hi)[b >> k & 1][k] for k in range(3)] for b in range(8)])
    edges = np.array(
        [(a, b) for a in range(8) for b in range(a + 1, 8) if (a ^ b).bit_count() == 1]
    )
    mbs = np.array([config.mbs_position_m] * 2)
    base = {"type": "scatter3d", "scene": scene, "showlegend": first, "hoverinfo": "skip"}
    return [
        {**base, "mode": "lines", "name": "zone (C5)", "legendgroup": "zone",
         "line": {"color": "#999999", "width": 2, "dash": "dash"},
         **_segments(corner[edges[:, 0]], corner[edges[:, 1]])},
        {**base, "mode": "markers", "name": "MBS", "legendgroup": "mbs",
         "marker": {"size": 6, "color": "black", "symbol": "square"}, **_xyz(mbs[:1])},
        # zero-length lines at the MBS: the legend stays put while the link traces empty
        {**base, "mode": "lines", "name": "MAP -> UE link (MAP's colour)", "legendgroup": "link",
         "line": {"color": "black", "width": 2}, **_xyz(mbs)},
        {**base, "mode": "lines", "name": "MBS -> UE link", "legendgroup": "mbslink",
         "line": {"color": _GREY, "width": 1, "dash": "dot"}, **_xyz(mbs)},
    ]  # fmt: skip


def _buildings(city: Any, scene: str, first: bool) -> dict:
    """Every building of ``city`` as a prism (walls and roof, no floor: the ground hides it) in
    one Mesh3d trace of ``scene``, light grey and see-through so that MAPs and links behind
    a building stay visible."""
    points, faces, at = [], [], 0
    for b, (footprint, h) in enumerate(zip(city.footprints_m, city.heights_m, strict=True)):
        n = len(footprint)
        points += [np.column_stack([footprint, np.full(n, z)]) for z in (0.0, float(h))]
        k = np.arange(n)
        nxt = (k + 1) % n  # wall k: ground k, k+1 and roof k, k+1 (roof vertex j is n + j)
        faces += [np.column_stack([k, nxt, n + nxt]), np.column_stack([k, n + nxt, n + k])]
        faces.append(n + city.footprint_triangles(b))  # the kernel's triangulation
        faces[-3:] = [f + at for f in faces[-3:]]
        at += 2 * n
    xyz = _xyz(np.concatenate(points)) if points else {"x": [], "y": [], "z": []}
    ijk = np.concatenate(faces).T.tolist() if faces else [[], [], []]
    return {"type": "mesh3d", "scene": scene, "name": "buildings", "legendgroup": "buildings",
            "showlegend": first, "color": "#bdbdbd", "opacity": 0.45, "flatshading": True,
            "hoverinfo": "skip", **xyz, **dict(zip("ijk", ijk, strict=True))}  # fmt: skip


def _notes(planners: list[dict], f: int, stride: int) -> list[dict]:
    """Each panel's heading (the policy, slot f's sum-rate) and the page's footnote."""
    paper = {"xref": "paper", "yref": "paper", "showarrow": False}
    notes = []
    for i, p in enumerate(planners):
        now = f"{p['sum_rate_bps'][f - 1] / BPS_PER_GBPS:.3f} Gbps" if f else "(start)"
        mean = p["sum_rate_bps"].mean() / BPS_PER_GBPS
        text = f"<b>{p['policy']}</b><br>slot {f}: sum-rate {now} (run mean {mean:.3f} Gbps)"
        notes.append({**paper, "text": text, "x": (i + 0.5) / len(planners), "y": 0.97})
    exact = "bit for bit" if all(p["exact"] for p in planners) else f"to {REPLAY_RTOL:g}"
    shown = "every slot" if stride == 1 else f"every {stride}th slot (stride {stride})"
    text = f"slider: {shown}; links from replaying each stored path (sum-rate reproduced {exact})"
    return [*notes, {**paper, "text": text, "x": 0.5, "y": -0.02, "font": {"color": "#555"}}]


def flight_figure(
    out_dir: str | os.PathLike, *, run: int = 0, policies: Sequence[str] | str | None = None
) -> dict[str, Any]:
    """The plotly figure (a dict: data, layout, frames) of :func:`flight_page`."""
    out = as_path("out_dir", out_dir)
    if not (out / "sweep.json").is_file() or not (out / "runs").is_dir():
        raise invalid("out_dir", str(out_dir), "a compare or sweep directory (sweep.json, runs/)")
    run = validate("run", run, Integer(0))
    sweep = store.loads_json((out / "sweep.json").read_text())
    config, steps = store.config_from_json(sweep["config"]), int(sweep["steps"])
    names = _chosen(policies, _stored_policies(out))
    if not names:
        raise invalid("out_dir", str(out_dir), "a sweep directory with stored runs")
    seed, planners = scenario_seed(sweep["seed"], run), []
    for name in names:
        if not store.run_paths(out, name, run)[1].is_file():
            raise invalid("run", run, f"a run stored for policy {name!r} in {out_dir}")
        record, arrays = store.read_run(out, name, run, config=config, steps=steps)
        label = f"policy {name!r} run {run}"
        if record.get("scenario_seed") != seed:
            raise ValueError(f"{label}: its scenario seed is not that of the sweep's seed")
        serving, exact = replay_serving(arrays, config, seed, label)
        planners.append({"policy": name, "serving": serving, "exact": exact, **arrays})
    stride = max(1, math.ceil(steps / MAX_FRAMES))
    shown = sorted({*range(0, steps + 1, stride), steps})
    scenes = ["scene"] + [f"scene{i + 1}" for i in range(1, len(planners))]
    fixed, paths, city = [], {}, scenario_city(config)
    for i, (p, s) in enumerate(zip(planners, scenes, strict=True)):
        fixed += _fixed(s, i == 0, config)
        if city is not None and city.heights_m.size:
            fixed.append(_buildings(city, s, i == 0))
        for j, trace in enumerate(_paths(p, s, i == 0)):  # MAP j's whole path, for the script
            paths[str(len(fixed))] = list(_xyz(p["map_positions_m"][:, j]).values())
            fixed.append(trace)

    def frame(f: int) -> dict[str, Any]:
        data = [t for i, p in enumerate(planners) for t in _moving(p, f, scenes[i], i == 0, config)]
        at = list(range(len(fixed), len(fixed) + len(data)))
        return {"name": str(f), "data": data, "traces": at, "layout": {"annotations":
                _notes(planners, f, stride)}}  # fmt: skip

    frames = [frame(f) for f in shown]
    play = {**_ANIMATE, "frame": {"duration": 150, "redraw": True}, "fromcurrent": True}
    layout: dict[str, Any] = {
        "title": {"text": f"Run {run}: the MAPs' flight, slots of {config.slot_duration_s:g} s",
                  "x": 0.01},
        "height": 680, "margin": {"l": 10, "r": 10, "t": 60, "b": 150},
        "legend": {"orientation": "h", "x": 0.5, "xanchor": "center", "y": -0.07},
        "annotations": frames[0]["layout"]["annotations"],
        "meta": {"paths": paths},
        "updatemenus": [{"type": "buttons", "direction": "left", "x": 0, "y": -0.2,
                         "yanchor": "top", "buttons": [
                             {"label": "play", "method": "animate", "args": [None, play]},
                             {"label": "pause", "method": "animate", "args": [[None], _ANIMATE]}]}],
        "sliders": [{"x": 0.12, "len": 0.88, "y": -0.2, "yanchor": "top", "ticklen": 0,
                     "minorticklen": 0, "tickcolor": "rgba(0,0,0,0)",
                     "font": {"color": "rgba(0,0,0,0)"},  # 300 step labels would be a smear
                     "currentvalue": {"prefix": "slot ", "font": {"color": "#333"}},
                     "steps": [{"label": str(f), "method": "animate", "args": [[str(f)], _ANIMATE]}
                               for f in shown]}],
    }  # fmt: skip
    w, top = config.area_size_m, config.max_altitude_m * 1.05
    for i, s in enumerate(scenes):
        axis = {"backgroundcolor": "#f7f7f7", "showbackground": True}
        layout[s] = {
            "domain": {"x": [(i + 0.01) / len(scenes), (i + 0.99) / len(scenes)], "y": [0, 0.9]},
            "xaxis": {**axis, "title": {"text": "x [m]"}, "range": [0, w]},
            "yaxis": {**axis, "title": {"text": "y [m]"}, "range": [0, w]},
            "zaxis": {**axis, "title": {"text": "z [m]"}, "range": [0, top]},
            "aspectmode": "manual", "aspectratio": {"x": 1, "y": 1, "z": top / w},
            "camera": {"eye": {"x": 1.25, "y": -1.25, "z": 0.75}},
        }  # fmt: skip
    return {"data": fixed + frames[0]["data"], "layout": layout, "frames": frames}


def flight_page(
    out_dir: str | os.PathLike,
    *,
    run: int = 0,
    policies: Sequence[str] | str | None = None,
    path: str | os.PathLike | None = None,
) -> Path:
    """Write the flight page of deployment ``run`` of the sweep in ``out_dir`` (``mapopt
    compare``'s or :func:`~evaluation.harness.run_sweep`'s output) and return its path (default
    ``out_dir/view-run<run>.html``): a 3D panel per policy (``policies``: those stored, or the
    ones named), one slider for all. ``ValueError`` naming the argument for a missing
    directory, run or policy; one self-contained file (plotly's bundle inlined)."""
    import plotly.io

    run = validate("run", run, Integer(0))
    target = as_path("out_dir", out_dir) / f"view-run{run}.html" if path is None else None
    target = target or as_path("path", path)
    if target.suffix.lower() not in (".html", ".htm"):  # a browser opens it by its name
        raise invalid("path", str(path), "a file name ending in .html")
    figure = flight_figure(out_dir, run=run, policies=policies)
    html = plotly.io.to_html(figure, include_plotlyjs=True, full_html=True, validate=False,
                             auto_play=False, div_id="flight", post_script=_GROW_PATHS)  # fmt: skip
    return store.write_text(target, html, root=target.parent)
