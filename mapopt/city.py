"""A city model: a 2.5D map of buildings, and line of sight decided by its geometry.

The foundation of issue 26. A :class:`City` is a square area ``[0, L] x [0, L]`` (metres)
holding buildings, each a simple polygon footprint extruded from the ground to a roof height:
a prism. It comes from :func:`generate_city` (ITU-R P.1410's standard city for a given
``(alpha, beta, gamma)``) or from :func:`read_footprints` (a GeoJSON FeatureCollection, so
a user can bring a district of their own). :func:`los_mask` says, for a whole batch of
links at once, whether each segment clears every building; :func:`inside_buildings` says
whether points lie inside a building. :func:`scenario_city` is the city of a
``ScenarioConfig`` (its ``city`` section): the network model decides LoS by it in
``link.los_mode='geometry'``, the scenario keeps the UEs in its streets and the environment
the MAPs out of its buildings; the planners do not know of it yet (``docs/city.md``).

Line of sight is decided on the **open interior** of the prisms: a segment is blocked
exactly when it passes through the inside of some building (footprint interior and below
the roof). Grazing a wall, an edge, a corner or a roof is clear; a link with an end inside
a building is blocked.

The kernel: every footprint is stored as convex pieces (itself when it is convex with at
most :data:`MAX_PIECE_VERTICES` vertices, else the triangles of an ear clipping), each
piece a list of half-planes ``n . x < c``. A segment ``p(t) = p0 + t d`` (``t`` in
``[0, 1]``) meets a convex prism's interior iff the open intervals of ``t`` that each
half-plane and the roof ``z(t) < h`` allow overlap: the Cyrus-Beck clipping test, a few
array operations per (segment, piece) pair. The pairs come from a uniform grid over the
area whose cells list the pieces overlapping them: each segment walks the cells its
ground track crosses (one cell per crossing of a grid line, no sorting), and a cell is
skipped when the segment, which rises along ``t``, is already above the cell's tallest
roof where it enters it.

>>> city = generate_city("urban", 200.0, seed=0)
>>> len(city.heights_m), round(city.built_up_ratio, 3)
(16, 0.24)
>>> bool(los_mask(city, [100.0, 100.0, 500.0], [100.0, 100.0, 600.0]))
True
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mapopt.validation import (
    MAX_COORDINATE_M,
    InstanceOf,
    Integer,
    Real,
    as_float_array,
    invalid,
    invalid_type,
    validate,
)

__all__ = [
    "CITY_ENVIRONMENTS",
    "MAX_BUILDING_HEIGHT_M",
    "MAX_PIECE_VERTICES",
    "MIN_STREET_WIDTH_M",
    "MAX_REDRAWS",
    "MIN_FREE_SHARE",
    "City",
    "generate_city",
    "inside_buildings",
    "los_mask",
    "read_footprints",
    "redraw_inside",
    "scenario_city",
]

#: ITU-R P.1410's statistical parameters of four built-up environments, as Al-Hourani,
#: Kandeepan and Jamalipour (Globecom 2014) list them for the S-curve fits of
#: ``mapopt.config.ENVIRONMENT_PRESETS``: ``alpha`` the share of the land covered by
#: buildings, ``beta`` the mean number of buildings per square kilometre, ``gamma`` the
#: scale (metres) of the Rayleigh law of the building heights.
CITY_ENVIRONMENTS: dict[str, tuple[float, float, float]] = {
    "suburban": (0.1, 750.0, 8.0),
    "urban": (0.3, 500.0, 15.0),
    "dense_urban": (0.5, 300.0, 20.0),
    "highrise": (0.5, 300.0, 50.0),
}

#: Tallest roof accepted: above the tallest building ever built (828 m), so a larger value
#: is a unit mistake (feet, centimetres) rather than a building.
MAX_BUILDING_HEIGHT_M = 1000.0

#: Narrowest street a generated city may leave between buildings: a UE (a pedestrian) and
#: a low MAP need room to stand or pass.
MIN_STREET_WIDTH_M = 1.0

#: A convex footprint with more vertices than this is split into triangles, so that the
#: kernel's per-pair arrays stay narrow (one column per half-plane).
MAX_PIECE_VERTICES = 8

#: Rounds of rejection sampling before a point that keeps falling inside a building is
#: given up (:func:`redraw_inside`). With at least :data:`MIN_FREE_SHARE` of the ground
#: free, a point is still inside after all of them with probability under 0.99^10000, about
#: 2e-44: only a city that leaves (locally) almost no room reaches the limit.
MAX_REDRAWS = 10_000

#: Least share of the ground where UE clusters are centred (streets), and of the MAPs'
#: lattice (outside the prisms), that :func:`scenario_city` accepts: below it the rejection
#: sampling of the deployments would draw on and on, or give up.
MIN_FREE_SHARE = 0.01

#: Probe points per axis of the deterministic share estimates of :func:`scenario_city`.
_PROBES_PER_AXIS = 128


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class City:
    """Buildings in a square area, with the acceleration grid of :func:`los_mask`.

    Build it with :func:`generate_city` or :func:`read_footprints`; the constructor
    takes already validated parts. Footprints are counter-clockwise ``(V, 2)`` arrays in
    metres (first vertex not repeated), ``heights_m[i]`` the roof of building ``i``.
    The other fields are derived: the convex pieces (``piece_*``, one row per piece,
    ``V`` padded with copies of the first half-plane) and the grid (``cell_*``).
    """

    area_size_m: float
    """Side of the square area ``[0, L] x [0, L]`` in metres."""
    footprints_m: tuple[np.ndarray, ...]
    """Footprint of each building: a counter-clockwise ``(V, 2)`` array, metres."""
    heights_m: np.ndarray
    """Roof height of each building above the ground, metres, ``(B,)``."""
    names: tuple[str, ...]
    """How errors and users name each building: its GeoJSON id, or its index."""
    cell_size_m: float
    """Side of one cell of the acceleration grid, metres."""
    piece_building: np.ndarray = field(repr=False)
    """Building of each convex piece, ``(P,)``."""
    piece_normal_x: np.ndarray = field(repr=False)
    """x of the outward unit normal of each half-plane, ``(P, V)``."""
    piece_normal_y: np.ndarray = field(repr=False)
    """y of the outward unit normal of each half-plane, ``(P, V)``."""
    piece_offset_m: np.ndarray = field(repr=False)
    """Offset ``c`` of each half-plane ``n . x < c``, metres, ``(P, V)``."""
    piece_internal: np.ndarray = field(repr=False)
    """Whether a half-plane's edge is a triangulation diagonal (inside its building), ``(P, V)``."""
    piece_height_m: np.ndarray = field(repr=False)
    """Roof height of each piece, metres, ``(P,)``."""
    cell_start: np.ndarray = field(repr=False)
    """CSR offsets into ``cell_pieces`` per cell (row-major ``ix * n + iy``), ``(C + 1,)``."""
    cell_pieces: np.ndarray = field(repr=False)
    """Pieces overlapping each cell, concatenated."""
    cell_max_height_m: np.ndarray = field(repr=False)
    """Tallest roof among each cell's pieces (0 for an empty cell), metres, ``(C,)``."""

    @property
    def n_cells(self) -> int:
        """Cells per axis of the acceleration grid."""
        return int(math.isqrt(self.cell_max_height_m.size))

    @property
    def built_up_ratio(self) -> float:
        """Summed footprint area over the area (ITU-R P.1410's ``alpha`` when none overlap)."""
        return float(sum(_area(f) for f in self.footprints_m) / self.area_size_m**2)

    @property
    def density_per_km2(self) -> float:
        """Buildings per square kilometre (ITU-R P.1410's ``beta``)."""
        return float(len(self.footprints_m) / (self.area_size_m / 1000.0) ** 2)

    def footprint_triangles(self, index: int) -> np.ndarray:
        """``(V - 2, 3)`` int64 vertex indices of a triangulation of building ``index``'s
        footprint (ear clipping, the kernel's own, so a roof drawn from it covers exactly
        what ``los_mask`` treats as the building)."""
        index = validate("index", index, Integer(0, len(self.footprints_m) - 1))
        return np.asarray(_ear_clip(self.footprints_m[index]), dtype=np.int64).reshape(-1, 3)


# -- geometry helpers -------------------------------------------------------------------


def _area(polygon: np.ndarray) -> float:
    """Signed area (shoelace): positive for a counter-clockwise ring."""
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (
        b[..., 0] - o[..., 0]
    )


def _self_intersection(polygon: np.ndarray) -> tuple[int, int] | None:
    """Two edges of the ring that meet although they should not, or None.

    Non-adjacent edges must not touch at all (closed segments); adjacent ones must not
    fold back onto each other (a spike).
    """
    n = len(polygon)
    a, b = polygon, np.roll(polygon, -1, axis=0)
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))  # the first and last edges share vertex 0
    i, j = i[keep], j[keep]
    o1, o2 = _cross(a[i], b[i], a[j]), _cross(a[i], b[i], b[j])
    o3, o4 = _cross(a[j], b[j], a[i]), _cross(a[j], b[j], b[i])
    lo_i, hi_i = np.minimum(a[i], b[i]), np.maximum(a[i], b[i])
    lo_j, hi_j = np.minimum(a[j], b[j]), np.maximum(a[j], b[j])
    boxes = np.all((lo_i <= hi_j) & (lo_j <= hi_i), axis=1)
    meet = (o1 * o2 <= 0) & (o3 * o4 <= 0) & boxes
    if meet.any():
        k = int(np.flatnonzero(meet)[0])
        return int(i[k]), int(j[k])
    # adjacent edges a->b, b->c folding back: collinear with opposite directions
    e = b - a
    e_next = np.roll(e, -1, axis=0)
    turn = e[:, 0] * e_next[:, 1] - e[:, 1] * e_next[:, 0]
    back = (turn == 0) & (np.sum(e * e_next, axis=1) < 0)
    if back.any():
        k = int(np.flatnonzero(back)[0])
        return k, (k + 1) % n
    return None


def _is_convex(polygon: np.ndarray) -> bool:
    e = np.roll(polygon, -1, axis=0) - polygon
    turn = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    return bool(np.all(turn >= 0))


def _ear_clip(polygon: np.ndarray) -> list[tuple[int, int, int]]:
    """Triangles (vertex indices, counter-clockwise) of a simple counter-clockwise ring."""
    left = list(range(len(polygon)))
    triangles: list[tuple[int, int, int]] = []
    while len(left) > 3:
        m = len(left)
        for k in range(m):
            i, j, w = left[k - 1], left[k], left[(k + 1) % m]
            a, b, c = polygon[i], polygon[j], polygon[w]
            if _cross(a, b, c) <= 0:  # reflex or flat corner: not an ear
                continue
            others = [v for v in left if v not in (i, j, w)]
            p = polygon[others]
            # an ear holds no other vertex, its boundary included
            inside = (_cross(a, b, p) >= 0) & (_cross(b, c, p) >= 0) & (_cross(c, a, p) >= 0)
            if not inside.any():
                triangles.append((i, j, w))
                del left[k]
                break
        else:  # pragma: no cover - a simple polygon always has an ear (two-ears theorem)
            raise RuntimeError("ear clipping found no ear")
    triangles.append((left[0], left[1], left[2]))
    return triangles


def _pieces(polygon: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Convex pieces of a footprint: (vertices, internal-edge flags) each."""
    n = len(polygon)
    if n <= MAX_PIECE_VERTICES and _is_convex(polygon):
        return [(polygon, np.zeros(n, bool))]
    out = []
    for tri in _ear_clip(polygon):
        # edge (u, v) is on the boundary iff v follows u around the ring
        internal = np.array([tri[(k + 1) % 3] != (tri[k] + 1) % n for k in range(3)])
        out.append((polygon[list(tri)], internal))
    return out


def _assemble(
    area_size_m: float,
    footprints: Sequence[np.ndarray],
    heights_m: np.ndarray,
    names: Sequence[str],
    cell_size_m: float,
) -> City:
    """Pieces and grid of validated footprints."""
    piece_vertices: list[np.ndarray] = []
    piece_internal: list[np.ndarray] = []
    piece_building: list[int] = []
    for b, polygon in enumerate(footprints):
        for vertices, internal in _pieces(polygon):
            piece_vertices.append(vertices)
            piece_internal.append(internal)
            piece_building.append(b)
    n_pieces = len(piece_vertices)
    width = max((len(v) for v in piece_vertices), default=3)
    nx = np.zeros((n_pieces, width))
    ny = np.zeros((n_pieces, width))
    offset = np.zeros((n_pieces, width))
    internal = np.zeros((n_pieces, width), bool)
    lo = np.zeros((n_pieces, 2))
    hi = np.zeros((n_pieces, 2))
    for p, (vertices, flags) in enumerate(zip(piece_vertices, piece_internal, strict=True)):
        e = np.roll(vertices, -1, axis=0) - vertices
        length = np.hypot(e[:, 0], e[:, 1])
        # outward normal of a counter-clockwise ring: the edge turned clockwise
        normal = np.stack([e[:, 1], -e[:, 0]], axis=1) / length[:, None]
        c = np.sum(normal * vertices, axis=1)
        v = len(vertices)
        pad = np.zeros(width - v, int)  # copies of half-plane 0 change nothing
        nx[p] = np.concatenate([normal[:, 0], normal[pad, 0]])
        ny[p] = np.concatenate([normal[:, 1], normal[pad, 1]])
        offset[p] = np.concatenate([c, c[pad]])
        internal[p] = np.concatenate([flags, flags[pad]])
        lo[p], hi[p] = vertices.min(axis=0), vertices.max(axis=0)
    building = np.asarray(piece_building, dtype=np.int64)
    piece_height = np.asarray(heights_m, float)[building] if n_pieces else np.zeros(0)

    # Grid: each piece is listed in every cell its bounding box, widened by a margin far
    # above rounding, overlaps; a segment crossing a cell within the margin of a corner
    # then still finds the pieces near that corner from the cells it does list.
    n = max(1, math.ceil(area_size_m / cell_size_m - 1e-9))
    margin = 1e-5 * cell_size_m
    i_lo = np.clip(np.floor((lo - margin) / cell_size_m), 0, n - 1).astype(np.int64)
    i_hi = np.clip(np.floor((hi + margin) / cell_size_m), 0, n - 1).astype(np.int64)
    span = i_hi - i_lo + 1
    count = span[:, 0] * span[:, 1]
    owner = np.repeat(np.arange(n_pieces), count)
    local = np.arange(owner.size) - np.repeat(np.cumsum(count) - count, count)
    cx = i_lo[owner, 0] + local // span[owner, 1]
    cy = i_lo[owner, 1] + local % span[owner, 1]
    cell = cx * n + cy
    order = np.argsort(cell, kind="stable")
    cell_pieces = owner[order]
    cell_start = np.concatenate([[0], np.cumsum(np.bincount(cell, minlength=n * n))])
    cell_max = np.zeros(n * n)
    if n_pieces:
        np.maximum.at(cell_max, cell, piece_height[owner])
    return City(
        area_size_m=float(area_size_m),
        footprints_m=tuple(_frozen(f) for f in footprints),
        heights_m=_frozen(np.asarray(heights_m, float)),
        names=tuple(names),
        cell_size_m=float(cell_size_m),
        piece_building=_frozen(building),
        piece_normal_x=_frozen(nx),
        piece_normal_y=_frozen(ny),
        piece_offset_m=_frozen(offset),
        piece_internal=_frozen(internal),
        piece_height_m=_frozen(piece_height),
        cell_start=_frozen(cell_start.astype(np.int64)),
        cell_pieces=_frozen(cell_pieces.astype(np.int64)),
        cell_max_height_m=_frozen(cell_max),
    )


# -- the two ways to a city -------------------------------------------------------------


def _environment_parameters(environment: Any) -> tuple[float, float, float]:
    if isinstance(environment, str):
        if environment not in CITY_ENVIRONMENTS:
            raise invalid("environment", environment, "one of " + ", ".join(CITY_ENVIRONMENTS))
        return CITY_ENVIRONMENTS[environment]
    if not isinstance(environment, Sequence) or len(environment) != 3:
        raise invalid(
            "environment",
            environment,
            "a name (" + ", ".join(CITY_ENVIRONMENTS) + ") or a tuple (alpha, beta, gamma)",
        )
    alpha = validate("alpha", environment[0], Real(0, 1, closed="neither"))
    beta = validate("beta", environment[1], Real(0, None, closed="neither"))
    gamma = validate("gamma", environment[2], Real(0, MAX_BUILDING_HEIGHT_M, closed="right"))
    return float(alpha), float(beta), float(gamma)


def generate_city(environment: Any, area_size_m: float, seed: int) -> City:
    """ITU-R P.1410's standard city for ``environment`` over ``[0, L] x [0, L]``.

    ``environment`` is a name of :data:`CITY_ENVIRONMENTS` or a tuple
    ``(alpha, beta, gamma)``: built-up share in (0, 1), buildings per km^2, Rayleigh
    scale of the heights in metres. The geometry is the Recommendation's (and
    Al-Hourani et al.'s, Globecom 2014) regular city: identical square buildings on a
    square lattice of period ``D = 1000 / sqrt(beta)`` m, each of side
    ``W = 1000 sqrt(alpha / beta)`` m, so the streets are ``S = D - W`` wide and each
    lattice cell has the share ``alpha`` built. Heights are independent Rayleigh draws of
    scale ``gamma`` (``seed`` fixes them; the layout is deterministic).

    Choices of this implementation: building ``(i, j)`` occupies
    ``[i D + S/2, i D + S/2 + W]`` (and the same in y), for the ``floor(L / D)`` periods
    that fit; the strip left beyond the last period is open ground, so the built-up share
    of the whole area is ``alpha`` times ``(floor(L / D) D / L)^2``. The grid of
    :func:`los_mask` is the lattice itself: one building per cell.

    Refused, naming the reason: a street narrower than :data:`MIN_STREET_WIDTH_M`
    (``alpha`` too close to 1), an area smaller than one period (no building fits).
    """
    alpha, beta, gamma = _environment_parameters(environment)
    area = float(validate("area_size_m", area_size_m, Real(0, MAX_COORDINATE_M, closed="right")))
    seed = validate("seed", seed, Integer(0, None))
    period = 1000.0 / math.sqrt(beta)
    width = 1000.0 * math.sqrt(alpha / beta)
    street = period - width
    if street < MIN_STREET_WIDTH_M:
        raise invalid(
            "environment",
            environment,
            f"a city whose streets leave room for UEs and MAPs: (alpha, beta) = ({alpha:g}, "
            f"{beta:g}) gives streets {street:.3g} m wide, under MIN_STREET_WIDTH_M = "
            f"{MIN_STREET_WIDTH_M:g} m",
        )
    per_axis = math.floor(area / period + 1e-9)
    if per_axis < 1:
        raise invalid(
            "area_size_m", area_size_m, f">= one lattice period {period:.4g} m of {environment!r}"
        )
    if per_axis**2 > 4_000_000:
        raise invalid(
            "area_size_m", area_size_m, f"at most 2000 lattice periods per side ({period:.4g} m)"
        )
    rng = np.random.default_rng(seed)
    heights = rng.rayleigh(scale=gamma, size=per_axis**2)
    # a Rayleigh draw of exactly 0 (probability ~ 0) would be a building that blocks nothing
    heights = np.clip(heights, 1e-3, MAX_BUILDING_HEIGHT_M)
    corner = np.arange(per_axis) * period + street / 2
    gx, gy = np.meshgrid(corner, corner, indexing="ij")
    x0, y0 = gx.ravel(), gy.ravel()
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]) * width
    footprints = [square + (x, y) for x, y in zip(x0, y0, strict=True)]
    names = [str(i) for i in range(len(footprints))]
    return _assemble(area, footprints, heights, names, period)


def _building_name(index: int, feature: Any) -> str:
    ident = None
    if isinstance(feature, Mapping):
        ident = feature.get("id")
        props = feature.get("properties")
        if ident is None and isinstance(props, Mapping):
            ident = props.get("id", props.get("name"))
    return f"building {index}" + (f" (id {ident!r})" if ident is not None else "")


def _bad(name: str, reason: str) -> ValueError:
    return ValueError(f"source: {name} is invalid: {reason}")


def _ring(name: str, ring: Any, area: float) -> np.ndarray:
    if not isinstance(ring, Sequence) or isinstance(ring, str):
        raise _bad(name, "its outer ring must be a list of [x, y] positions")
    points = []
    for position in ring:
        if (
            not isinstance(position, Sequence)
            or isinstance(position, str)
            or len(position) < 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in position[:2])
        ):
            raise _bad(name, f"position {position!r} is not [x, y] with numbers")
        points.append((float(position[0]), float(position[1])))
    polygon = np.asarray(points, float).reshape(-1, 2)
    if not np.all(np.isfinite(polygon)):
        raise _bad(name, "a coordinate is NaN or infinite")
    if len(polygon) > 1 and np.array_equal(polygon[0], polygon[-1]):
        polygon = polygon[:-1]  # GeoJSON closes its rings
    # a vertex repeated in a row adds an edge of zero length: drop it
    keep = np.any(polygon != np.roll(polygon, 1, axis=0), axis=1) if len(polygon) else []
    polygon = polygon[keep]
    if len(polygon) < 3:
        raise _bad(name, f"its ring has {len(polygon)} distinct vertices, needs at least 3")
    outside = np.flatnonzero(np.any((polygon < 0) | (polygon > area), axis=1))
    if outside.size:
        x, y = polygon[outside[0]]
        raise _bad(name, f"vertex ({x:g}, {y:g}) lies outside the area [0, {area:g}] m squared")
    crossing = _self_intersection(polygon)
    if crossing is not None:
        raise _bad(name, f"its ring is self-intersecting (edges {crossing[0]} and {crossing[1]})")
    area_signed = _area(polygon)
    if abs(area_signed) <= 1e-12 * max(area, 1.0) ** 2:
        raise _bad(name, "its footprint has zero area")
    if area_signed < 0:
        polygon = polygon[::-1].copy()  # counter-clockwise from here on
    return polygon


def read_footprints(
    source: str | Path | Mapping[str, Any],
    area_size_m: float,
    *,
    height_key: str = "height_m",
    cell_size_m: float | None = None,
) -> City:
    """A city from a GeoJSON FeatureCollection of building footprints.

    ``source`` is a path to a ``.geojson`` / ``.json`` file or the parsed mapping. Each
    feature is one building: a ``Polygon`` geometry whose outer ring is in metres in the
    area's own frame ``[0, L] x [0, L]`` (project longitudes and latitudes first), and a
    ``properties[height_key]`` roof height in metres. Rings may be open or closed and of
    either orientation; holes (courtyards) and other geometry types are refused.

    Every fault raises ``ValueError`` naming the building (index, and its ``id`` when it
    has one) and the reason: a feature that is not a Polygon, a malformed ring, fewer than
    3 distinct vertices, zero area, a self-intersecting ring, a vertex outside the area, a
    missing, non-numeric, non-positive or absurd height (above
    :data:`MAX_BUILDING_HEIGHT_M`). Footprints may touch or overlap one another (shared
    walls); a set whose summed area covers the whole area leaves no street and is refused.

    ``cell_size_m`` sets the acceleration grid; by default about one building per cell.
    """
    area = float(validate("area_size_m", area_size_m, Real(1.0, MAX_COORDINATE_M)))
    if not isinstance(height_key, str) or not height_key:
        raise invalid_type("height_key", height_key, "a non-empty property name (str)")
    if isinstance(source, str | Path):
        try:
            data = json.loads(Path(source).read_text())
        except OSError as error:
            raise ValueError(f"source: cannot read {str(source)!r}: {error}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ValueError(f"source: {str(source)!r} is not JSON: {error}") from None
    else:
        data = source
    if not isinstance(data, Mapping) or data.get("type") != "FeatureCollection":
        raise ValueError("source: must be a GeoJSON FeatureCollection (type FeatureCollection)")
    features = data.get("features")
    if not isinstance(features, Sequence) or isinstance(features, str):
        raise ValueError("source: the FeatureCollection's features must be a list")
    footprints: list[np.ndarray] = []
    heights: list[float] = []
    names: list[str] = []
    for index, feature in enumerate(features):
        name = _building_name(index, feature)
        if not isinstance(feature, Mapping) or feature.get("type") != "Feature":
            raise _bad(name, "not a GeoJSON Feature")
        geometry = feature.get("geometry")
        if not isinstance(geometry, Mapping) or geometry.get("type") != "Polygon":
            kind = geometry.get("type") if isinstance(geometry, Mapping) else geometry
            raise _bad(name, f"geometry must be a Polygon, got {kind!r}")
        rings = geometry.get("coordinates")
        if not isinstance(rings, Sequence) or isinstance(rings, str) or len(rings) < 1:
            raise _bad(name, "a Polygon needs coordinates: a list of rings")
        if len(rings) > 1:
            raise _bad(name, f"has {len(rings) - 1} hole(s); holes are not supported")
        polygon = _ring(name, rings[0], area)
        props = feature.get("properties")
        height = props.get(height_key) if isinstance(props, Mapping) else None
        if height is None:
            raise _bad(name, f"no height: properties[{height_key!r}] is missing (height_key)")
        if not isinstance(height, int | float) or isinstance(height, bool):
            raise _bad(name, f"height {height!r} is not a number")
        if not math.isfinite(height) or not 0 < height <= MAX_BUILDING_HEIGHT_M:
            raise _bad(name, f"height {height!r} m is outside (0, {MAX_BUILDING_HEIGHT_M:g}] m")
        footprints.append(polygon)
        heights.append(float(height))
        names.append(name)
    covered = sum(_area(f) for f in footprints)
    if covered >= area**2:
        raise ValueError(
            f"source: the buildings cover {covered:g} m^2 of the {area**2:g} m^2 area, "
            "leaving no street for the UEs and the MAPs"
        )
    if cell_size_m is None:
        cell = area / max(1, math.ceil(math.sqrt(max(len(footprints), 1))))
    else:
        cell = float(validate("cell_size_m", cell_size_m, Real(0, area, closed="right")))
    cell = max(cell, area / 2048)  # at most 2048^2 cells
    return _assemble(area, footprints, np.asarray(heights), names, cell)


# -- queries ----------------------------------------------------------------------------


def _check_city(city: Any) -> None:
    if not isinstance(city, City):
        raise invalid_type("city", city, "a City (generate_city or read_footprints)")


def _points(name: str, value: Any) -> np.ndarray:
    arr = as_float_array(name, value)
    if arr.ndim < 1 or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {arr.shape}")
    return arr


def _cells(city: City, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    n = city.n_cells
    ix = np.clip(np.floor(x / city.cell_size_m), 0, n - 1).astype(np.int64)
    iy = np.clip(np.floor(y / city.cell_size_m), 0, n - 1).astype(np.int64)
    return ix * n + iy


def _expand(city: City, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(row, piece) for every piece listed in ``cells[row]``."""
    start = city.cell_start[cells]
    count = city.cell_start[cells + 1] - start
    row = np.repeat(np.arange(cells.size), count)
    first = np.cumsum(count) - count
    slot = np.arange(row.size) - np.repeat(first - start, count)
    return row, city.cell_pieces[slot]


def los_mask(city: City, tx_m: Any, rx_m: Any, *, backend: str = "numba") -> np.ndarray:
    """Whether each segment ``tx -> rx`` clears every building: a bool array.

    ``tx_m`` ``(..., 3)`` and ``rx_m`` ``(..., 3)`` broadcast against each other (a
    ``(M, 1, 3)`` and a ``(1, K, 3)`` give the ``(M, K)`` matrix of every link). True
    exactly when the segment meets no building's open interior (see the module's
    docstring for the touching rule); parts of a segment outside the area meet nothing.

    ``backend``: ``"numba"`` (default; compiled at the first call of a process, then
    cached on disk) walks each segment and stops at the first blocking piece; ``"numpy"``
    runs the same test as whole-batch arrays, some 10 to 60 times slower (``docs/city.md``),
    and serves as the cross-check of the compiled one.
    """
    _check_city(city)
    if backend not in ("numba", "numpy"):
        raise invalid("backend", backend, "'numba' or 'numpy'")
    tx = _points("tx_m", tx_m)
    rx = _points("rx_m", rx_m)
    try:
        shape = np.broadcast_shapes(tx.shape[:-1], rx.shape[:-1])
    except ValueError:
        why = f"tx_m {tx.shape} and rx_m {rx.shape} must broadcast against each other"
        raise ValueError(why) from None
    a = np.ascontiguousarray(np.broadcast_to(tx, (*shape, 3)).reshape(-1, 3))
    b = np.ascontiguousarray(np.broadcast_to(rx, (*shape, 3)).reshape(-1, 3))
    if not city.piece_building.size or not a.shape[0]:
        return np.ones(shape, bool)
    if backend == "numba":
        from mapopt.city_kernel import los_clear  # numba: compiled at first use

        clear = los_clear(
            a,
            b,
            city.area_size_m,
            city.cell_size_m,
            city.n_cells,
            city.cell_start,
            city.cell_pieces,
            city.cell_max_height_m,
            city.piece_normal_x,
            city.piece_normal_y,
            city.piece_offset_m,
            city.piece_internal,
            city.piece_height_m,
        )
    else:
        clear = np.ones(a.shape[0], bool)
        clear[_blocked(city, a, b)] = False
    return clear.reshape(shape)


def _blocked(city: City, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Indices of the segments ``a[i] -> b[i]`` that meet a prism's interior."""
    # orient every segment upward: z rises with t, so a cell's lowest point of the
    # segment is where the segment enters it
    up = a[:, 2] <= b[:, 2]
    p0 = np.where(up[:, None], a, b)
    d = np.where(up[:, None], b, a) - p0
    x0, y0, z0 = p0[:, 0], p0[:, 1], p0[:, 2]
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    area = city.area_size_m
    top = float(city.cell_max_height_m.max())
    with np.errstate(divide="ignore", invalid="ignore"):
        # the part of t in [0, 1] below the tallest roof and over the area (closed box)
        hi = np.where(dz > 0, (top - z0) / dz, np.where(z0 < top, 1.0, -1.0))
        hi = np.minimum(hi, 1.0)
        lo = np.zeros_like(hi)
        for p, q in ((x0, dx), (y0, dy)):
            t1, t2 = (0.0 - p) / q, (area - p) / q
            lo = np.where(q != 0, np.maximum(lo, np.minimum(t1, t2)), lo)
            hi = np.where(q != 0, np.minimum(hi, np.maximum(t1, t2)), hi)
            hi = np.where((q == 0) & ((p < 0) | (p > area)), -1.0, hi)
    seg = np.flatnonzero(lo <= hi)
    if not seg.size:
        return seg
    lo, hi = lo[seg], hi[seg]
    sx, sy, sz = x0[seg], y0[seg], z0[seg]
    ex, ey, ez = dx[seg], dy[seg], dz[seg]
    c = city.cell_size_m
    n = city.n_cells
    ix0 = np.clip(np.floor((sx + lo * ex) / c), 0, n - 1).astype(np.int64)
    ix1 = np.clip(np.floor((sx + hi * ex) / c), 0, n - 1).astype(np.int64)
    iy0 = np.clip(np.floor((sy + lo * ey) / c), 0, n - 1).astype(np.int64)
    iy1 = np.clip(np.floor((sy + hi * ey) / c), 0, n - 1).astype(np.int64)
    cross_x = np.abs(ix1 - ix0)
    cross_y = np.abs(iy1 - iy0)
    # one entry per grid line crossed (x lines, then y lines), plus the first cell
    count = 1 + cross_x + cross_y
    row = np.repeat(np.arange(seg.size), count)
    k = np.arange(row.size) - np.repeat(np.cumsum(count) - count, count) - 1  # -1: first cell
    is_x = (k >= 0) & (k < cross_x[row])
    is_y = k >= cross_x[row]
    kx = np.where(is_x, k, 0)
    ky = np.where(is_y, k - cross_x[row], 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        line_x = np.where(ex[row] > 0, ix0[row] + 1 + kx, ix0[row] - kx) * c
        line_y = np.where(ey[row] > 0, iy0[row] + 1 + ky, iy0[row] - ky) * c
        t = np.where(
            is_x, (line_x - sx[row]) / ex[row], np.where(is_y, (line_y - sy[row]) / ey[row], 0)
        )
    t = np.where(k < 0, lo[row], t)
    # the cell entered: a point just past the crossing (a hair of the cell size)
    length = np.hypot(ex, ey)
    nudge = np.where(length > 0, 1e-6 * c / np.where(length > 0, length, 1.0), 0.0)
    probe = t + nudge[row]
    cells = _cells(city, sx[row] + probe * ex[row], sy[row] + probe * ey[row])
    # skip a cell whose tallest roof the segment is already above where it enters
    keep = sz[row] + t * ez[row] < city.cell_max_height_m[cells]
    row, cells = row[keep], cells[keep]
    pair_row, piece = _expand(city, cells)
    seg_of_pair = row[pair_row]
    hit = _meets(city, piece, p0[seg[seg_of_pair]], d[seg[seg_of_pair]])
    return seg[np.unique(seg_of_pair[hit])]


def _meets(city: City, piece: np.ndarray, p0: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Whether each segment ``p0 + t d``, t in [0, 1], meets its piece's open prism."""
    nx = city.piece_normal_x[piece]
    ny = city.piece_normal_y[piece]
    num = city.piece_offset_m[piece] - (nx * p0[:, :1] + ny * p0[:, 1:2])
    den = nx * d[:, :1] + ny * d[:, 1:2]
    roof = city.piece_height_m[piece] - p0[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = num / den
        t_lo = np.max(np.where(den < 0, ratio, 0.0), axis=1)  # 0: the segment's start
        t_hi = np.min(np.where(den > 0, ratio, 1.0), axis=1)  # 1: its end
        t_hi = np.minimum(t_hi, np.where(d[:, 2] > 0, roof / d[:, 2], 1.0))
    # a half-plane parallel to the segment holds it strictly inside, or not at all; a
    # triangulation diagonal counts as inside the building (closed)
    parallel_ok = np.all((den != 0) | (num > 0) | (city.piece_internal[piece] & (num >= 0)), axis=1)
    flat_ok = (d[:, 2] != 0) | (roof > 0)
    return (t_lo < t_hi) & parallel_ok & flat_ok


def inside_buildings(city: City, points_m: Any) -> np.ndarray:
    """Whether each point lies in a building's open interior: a bool array.

    ``points_m`` is ``(..., 2)`` (footprints only: a UE standing in a street is False) or
    ``(..., 3)`` (prisms: also below the roof, so a MAP above a roof is False).
    """
    _check_city(city)
    arr = as_float_array("points_m", points_m)
    if arr.ndim < 1 or arr.shape[-1] not in (2, 3):
        raise ValueError(f"points_m must have shape (..., 2) or (..., 3), got {arr.shape}")
    flat = arr.reshape(-1, arr.shape[-1])
    inside = np.zeros(flat.shape[0], bool)
    if not city.piece_building.size or not flat.shape[0]:
        return inside.reshape(arr.shape[:-1])
    area = city.area_size_m
    over = np.flatnonzero(np.all((flat[:, :2] >= 0) & (flat[:, :2] <= area), axis=1))
    row, piece = _expand(city, _cells(city, flat[over, 0], flat[over, 1]))
    p = flat[over[row]]
    side = city.piece_normal_x[piece] * p[:, :1] + city.piece_normal_y[piece] * p[:, 1:2]
    offset = city.piece_offset_m[piece]
    ok = np.all((side < offset) | (city.piece_internal[piece] & (side <= offset)), axis=1)
    if flat.shape[1] == 3:
        ok &= p[:, 2] < city.piece_height_m[piece]
    inside[over[row[ok]]] = True
    return inside.reshape(arr.shape[:-1])


# -- the city of a scenario ---------------------------------------------------------------


def redraw_inside(
    city: City,
    values: np.ndarray,
    anchors: np.ndarray | float,
    draw: Callable[[int], np.ndarray],
    max_rounds: int = MAX_REDRAWS,
) -> tuple[np.ndarray, np.ndarray]:
    """Rejection sampling: ``values`` (N, D) with every row whose point ``anchors + value``
    lies inside a building (``D = 2``: a footprint; ``D = 3``: a prism) replaced by fresh
    rows of ``draw(n)`` ((n, D)), round after round, for at most ``max_rounds`` rounds.

    Returns ``(values, still_inside)``, a new array and the indices of the rows still
    inside after the last round (empty unless the city leaves next to no room). Only the
    rows inside are redrawn, in index order, so the result is deterministic for the
    generator behind ``draw``.
    """
    _check_city(city)
    values = np.array(as_float_array("values", values), dtype=float)
    if values.ndim != 2 or values.shape[1] not in (2, 3):
        raise ValueError(f"values must have shape (N, 2) or (N, 3), got {values.shape}")
    try:
        anchors = np.broadcast_to(as_float_array("anchors", anchors), values.shape)
    except ValueError as err:
        if "anchors" in str(err):
            raise
        raise ValueError(f"anchors must broadcast to values' shape {values.shape}") from None
    if not callable(draw):
        raise invalid("draw", draw, "a callable draw(n) -> (n, D) array")
    max_rounds = validate("max_rounds", max_rounds, Integer(0))
    bad = np.flatnonzero(inside_buildings(city, anchors + values))
    for _ in range(max_rounds):
        if not bad.size:
            break
        values[bad] = draw(bad.size)
        bad = bad[inside_buildings(city, anchors[bad] + values[bad])]
    return values, bad


@functools.lru_cache(maxsize=16)
def _built(model: str, environment: str, seed: int, path: str | None, stamp: Any, area: float):
    """A city, built once per distinct description (``stamp``: the file's mtime and size)."""
    if model == "generated":
        return generate_city(environment, area, seed)
    return read_footprints(path, area)  # type: ignore[arg-type]


@functools.lru_cache(maxsize=64)
def _checked(key: tuple, room: tuple[float, float, float, float, float]) -> City:
    """:func:`_built`, checked once per scenario geometry ``room`` (area, cluster radius,
    step, lowest and highest altitude) by :func:`_check_room`."""
    city = _built(*key)
    _check_room(city, *room, key[1] if key[0] == "generated" else None)
    return city


def scenario_city(config: Any) -> City | None:
    """The city of a ``ScenarioConfig`` (its ``city`` section), or None for ``model='none'``.

    Built once per distinct section and area (cached; a footprints file is read again when
    its modification time or size changes) and checked to leave room, else ``ValueError``
    naming the reason:

    * the UEs: at least :data:`MIN_FREE_SHARE` of the square where cluster centres are
      drawn (``cluster_radius_m`` from the border) must be street;
    * the MAPs: at least :data:`MIN_FREE_SHARE` of the zone's step lattice (C4's box,
      where MAPs start; its points on the area's rim left out) must lie outside the
      prisms.

    Both shares are measured on fixed probe grids, so the verdict is deterministic.
    """
    from mapopt.config import ScenarioConfig  # here: the config module imports this one

    validate("config", config, InstanceOf(ScenarioConfig))
    section = config.city
    if section.model == "none":
        return None
    area = float(config.area_size_m)
    environment = section.environment or config.map_radio.environment
    stamp = path = None
    if section.model == "footprints":
        path = str(Path(section.footprints_path).resolve())  # the key outlives a chdir
        try:
            info = Path(path).stat()
            stamp = (info.st_mtime_ns, info.st_size)
        except OSError as error:
            raise ValueError(
                f"city.footprints_path={section.footprints_path!r} is invalid: cannot read "
                f"it ({error.strerror})"
            ) from None
    key = (section.model, environment, int(section.seed), path, stamp, area)
    room = (area, float(config.cluster_radius_m), float(config.step_m))
    room += (float(config.min_altitude_m), float(config.max_altitude_m))
    return _checked(key, room)


def _describe(city: City, environment: str | None) -> str:
    what = f"the generated {environment!r} city" if environment else "the footprints' city"
    return f"{what} ({len(city.heights_m)} buildings, {city.built_up_ratio:.1%} built up)"


def _check_room(
    city: City,
    area_m: float,
    r: float,
    step: float,
    min_altitude_m: float,
    max_altitude_m: float,
    environment: str | None,
) -> None:
    n = _PROBES_PER_AXIS
    side = area_m - 2 * r
    axis = r + (np.arange(n) + 0.5) * side / n
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    street = 1.0 - float(inside_buildings(city, np.stack([gx, gy], axis=-1)).mean())
    if street < MIN_FREE_SHARE:
        raise ValueError(
            f"city: {_describe(city, environment)} leaves no room for the UEs: "
            f"{street:.2%} of the square where cluster centres are drawn "
            f"([{r:g}, {r + side:g}] m squared) is street, under MIN_FREE_SHARE = "
            f"{MIN_FREE_SHARE:.0%}"
        )
    # the zone's step lattice (kinematics.lattice_axes), a subsample of each axis
    lo = np.array([0.0, 0.0, min_altitude_m])
    hi = np.array([area_m, area_m, max_altitude_m])
    axes = []
    for a in range(3):
        count = int(np.floor((hi[a] - lo[a]) / step + 1e-9)) + 1
        pick = np.unique(np.linspace(0, count - 1, min(count, n if a < 2 else 32)).round())
        axes.append(lo[a] + step * pick)
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    # the rim x or y in {0, L} is left out: a footprint's wall may run along it (its points
    # are then outside by the touching rule), but a MAP there has nowhere to fly
    rim = np.any((grid[..., :2] <= 0.0) | (grid[..., :2] >= area_m), axis=-1)
    free = 1.0 - float(inside_buildings(city, grid[~rim]).mean()) if (~rim).any() else 1.0
    if free < MIN_FREE_SHARE:
        raise ValueError(
            f"city: {_describe(city, environment)} leaves no room for the MAPs: "
            f"{free:.2%} of the zone's lattice (altitudes {lo[2]:g} to {hi[2]:g} m, the "
            f"area's rim left out) lies outside the buildings, under MIN_FREE_SHARE = "
            f"{MIN_FREE_SHARE:.0%} (the "
            f"roofs reach {float(city.heights_m.max()) if city.heights_m.size else 0.0:.1f} m)"
        )
