"""mapopt.city: generated and read cities, and line of sight by geometry.

The kernels (compiled and numpy) are checked against a reference written another way: per
building, the segment's parameter is cut at every crossing of a footprint edge and at the
roof, and the midpoint of each piece is tested with a ray-casting point-in-polygon on the
original footprint (no convex pieces, no grid). Random segments have continuous random
ends, so exact tangencies (probability 0) do not occur; the touching rule is tested on
hand-made cases.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from mapopt.city import (
    CITY_ENVIRONMENTS,
    MAX_BUILDING_HEIGHT_M,
    generate_city,
    inside_buildings,
    los_mask,
    read_footprints,
)

BACKENDS = ("numba", "numpy")


# -- the reference ----------------------------------------------------------------------


def _inside_polygon(x: float, y: float, ring: np.ndarray) -> bool:
    """Ray casting (crossing number) on the ring."""
    inside = False
    n = len(ring)
    for k in range(n):
        (x1, y1), (x2, y2) = ring[k], ring[(k + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def _reference_blocked(city, p: np.ndarray, q: np.ndarray) -> bool:
    d = q - p
    for ring, height in zip(city.footprints_m, city.heights_m, strict=True):
        cuts = [0.0, 1.0]
        if d[2] != 0:
            cuts.append((height - p[2]) / d[2])
        n = len(ring)
        for k in range(n):
            a, b = ring[k], ring[(k + 1) % n]
            e = b - a
            denom = d[0] * e[1] - d[1] * e[0]
            if denom == 0:
                continue
            w = a - p[:2]
            t = (w[0] * e[1] - w[1] * e[0]) / denom
            u = (w[0] * d[1] - w[1] * d[0]) / denom
            if 0 <= u <= 1:
                cuts.append(t)
        cuts = sorted(c for c in cuts if 0 <= c <= 1)
        for t0, t1 in zip(cuts[:-1], cuts[1:], strict=True):
            if t1 - t0 <= 1e-12:
                continue
            m = p + 0.5 * (t0 + t1) * d
            if m[2] < height and _inside_polygon(m[0], m[1], ring):
                return True
    return False


def _random_segments(rng, area, n, top_m):
    """Half MAP-to-UE links (a high end over a ground end), half free 3D segments."""
    a = np.c_[rng.uniform(-0.1 * area, 1.1 * area, (n, 2)), rng.uniform(0, top_m, n)]
    b = np.c_[rng.uniform(0, area, (n, 2)), rng.uniform(0, top_m, n)]
    half = n // 2
    a[:half, 2] = rng.uniform(top_m / 2, 2 * top_m, half)
    b[:half, 2] = 1.5
    return a, b


def _district():
    """A hand-made district: concave footprints (L, U, a zig-zag), a triangle, a square."""
    shapes = {
        "L": ([[10, 10], [60, 10], [60, 25], [25, 25], [25, 70], [10, 70]], 30.0),
        "U": (
            [[80, 20], [140, 20], [140, 80], [125, 80], [125, 35], [95, 35], [95, 80], [80, 80]],
            45.0,
        ),
        "tri": ([[20, 100], [70, 90], [40, 150]], 12.0),
        "zig": (
            [
                [100, 110],
                [180, 110],
                [180, 170],
                [165, 130],
                [150, 170],
                [135, 130],
                [120, 170],
                [100, 170],
            ],
            25.0,
        ),
        "sq": ([[160, 20], [190, 20], [190, 60], [160, 60], [160, 20]], 60.0),  # closed ring
    }
    features = []
    for ident, (ring, height) in shapes.items():
        features.append(
            {
                "type": "Feature",
                "id": ident,
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [ring[::-1] if ident == "U" else ring],
                },
                "properties": {"height_m": height},
            }
        )
    return {"type": "FeatureCollection", "features": features}


# -- line of sight against the reference ------------------------------------------------


@pytest.mark.parametrize("environment", list(CITY_ENVIRONMENTS))
def test_los_matches_the_reference_on_generated_cities(environment):
    city = generate_city(environment, 250.0, seed=3)
    rng = np.random.default_rng(11)
    gamma = CITY_ENVIRONMENTS[environment][2]
    a, b = _random_segments(rng, 250.0, 600, 3 * gamma)
    expected = np.array([not _reference_blocked(city, p, q) for p, q in zip(a, b, strict=True)])
    assert 0.05 < expected.mean() < 0.95  # both outcomes are exercised
    for backend in BACKENDS:
        got = los_mask(city, a, b, backend=backend)
        assert np.array_equal(got, expected), (backend, np.flatnonzero(got != expected)[:5])


def test_los_matches_the_reference_on_concave_footprints():
    city = read_footprints(_district(), 200.0, cell_size_m=23.0)
    rng = np.random.default_rng(5)
    a, b = _random_segments(rng, 200.0, 3000, 70.0)
    expected = np.array([not _reference_blocked(city, p, q) for p, q in zip(a, b, strict=True)])
    assert 0.05 < expected.mean() < 0.95
    for backend in BACKENDS:
        got = los_mask(city, a, b, backend=backend)
        assert np.array_equal(got, expected), (backend, np.flatnonzero(got != expected)[:5])


def test_los_broadcasts_maps_against_ues():
    city = generate_city("urban", 300.0, seed=1)
    rng = np.random.default_rng(2)
    maps = np.c_[rng.uniform(0, 300, (7, 2)), rng.uniform(20, 120, 7)]
    ues = np.c_[rng.uniform(0, 300, (40, 2)), np.full(40, 1.5)]
    grid = los_mask(city, maps[:, None, :], ues[None, :, :])
    assert grid.shape == (7, 40) and grid.dtype == bool
    for i in range(7):
        assert np.array_equal(grid[i], los_mask(city, maps[i], ues))
        # the link is symmetric: swapping its ends changes nothing
        assert np.array_equal(grid[i], los_mask(city, ues, maps[i]))


# -- the touching rule ------------------------------------------------------------------


def _one_box():
    ring = [[10, 10], [20, 10], [20, 20], [10, 20]]
    feature = {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]}}
    feature["properties"] = {"height_m": 30.0}
    return read_footprints({"type": "FeatureCollection", "features": [feature]}, 40.0)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    ("tx", "rx", "clear"),
    [
        ([5, 10, 1], [25, 10, 1], True),  # along a wall's plane, below the roof
        ([5, 15, 30], [25, 15, 30], True),  # along the roof's plane
        ([5, 15, 20], [15, 25, 20], True),  # through one corner only
        ([5, 15, 29.9], [25, 15, 29.9], False),  # just below the roof
        ([5, 10.001, 1], [25, 10.001, 1], False),  # just inside the wall
        ([15, 15, 1], [35, 35, 100], False),  # an end inside the building
        ([15, 15, 31], [35, 35, 100], True),  # an end on top of the roof, going up
    ],
)
def test_touching_is_clear_and_entering_is_blocked(backend, tx, rx, clear):
    assert bool(los_mask(_one_box(), tx, rx, backend=backend)) is clear


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_segment_along_a_triangulation_diagonal_is_blocked(backend):
    city = read_footprints(_district(), 200.0)
    ring = np.asarray(city.footprints_m[0])  # the L: concave, so cut into triangles
    assert (
        np.sum(city.piece_building == 0) > 1 and city.piece_internal[city.piece_building == 0].any()
    )
    # any two vertices whose chord lies inside the L: try each, a diagonal is among them
    blocked_any = False
    for i in range(len(ring)):
        for j in range(i + 2, len(ring)):
            mid = 0.5 * (ring[i] + ring[j])
            if inside_buildings(city, mid[None])[0]:
                p = np.r_[ring[i] + 0.25 * (ring[j] - ring[i]), 5.0]
                q = np.r_[ring[i] + 0.75 * (ring[j] - ring[i]), 5.0]
                assert not los_mask(city, p, q, backend=backend)
                blocked_any = True
    assert blocked_any


# -- points inside buildings ------------------------------------------------------------


def test_inside_buildings_matches_point_in_polygon():
    city = read_footprints(_district(), 200.0)
    rng = np.random.default_rng(8)
    points = np.c_[rng.uniform(0, 200, (4000, 2)), rng.uniform(0, 70, 4000)]
    flat = np.array(
        [any(_inside_polygon(x, y, r) for r in city.footprints_m) for x, y in points[:, :2]]
    )
    prism = np.array(
        [
            any(
                _inside_polygon(x, y, r) and z < h
                for r, h in zip(city.footprints_m, city.heights_m, strict=True)
            )
            for x, y, z in points
        ]
    )
    assert 0.05 < flat.mean() < 0.95
    assert np.array_equal(inside_buildings(city, points[:, :2]), flat)
    assert np.array_equal(inside_buildings(city, points), prism)
    assert inside_buildings(city, points.reshape(40, 100, 3)).shape == (40, 100)


# -- the generated city -----------------------------------------------------------------


@pytest.mark.parametrize("environment", list(CITY_ENVIRONMENTS))
def test_generated_city_has_the_built_up_ratio_and_density(environment):
    alpha, beta, _ = CITY_ENVIRONMENTS[environment]
    area = 1000.0
    city = generate_city(environment, area, seed=0)
    period = 1000.0 / np.sqrt(beta)
    lattice = np.floor(area / period) * period  # the side the whole periods cover
    widths = [np.ptp(f[:, 0]) for f in city.footprints_m]
    np.testing.assert_allclose(widths, 1000.0 * np.sqrt(alpha / beta), rtol=1e-12)
    # over the periods: exactly alpha and beta; over the whole area, less by the open strip
    assert city.built_up_ratio * area**2 / lattice**2 == pytest.approx(alpha, rel=1e-9)
    assert city.density_per_km2 * area**2 / lattice**2 == pytest.approx(beta, rel=1e-9)
    assert alpha * (1 - period / area) ** 2 <= city.built_up_ratio <= alpha
    assert beta * (1 - period / area) ** 2 <= city.density_per_km2 <= beta
    # streets: no building reaches another one nor the area's edge
    assert not inside_buildings(city, np.array([[0.0, 0.0], [area, area], [period, period]])).any()


@pytest.mark.parametrize("environment", ["urban", "highrise"])
def test_generated_heights_are_rayleigh(environment):
    gamma = CITY_ENVIRONMENTS[environment][2]
    city = generate_city(environment, 2000.0, seed=4)
    assert city.heights_m.size >= 1000
    fitted = stats.kstest(city.heights_m, "rayleigh", args=(0, gamma))
    assert fitted.pvalue > 0.01
    # the test can fail: a scale 15 % off is refused on the same sample
    assert stats.kstest(city.heights_m, "rayleigh", args=(0, 1.15 * gamma)).pvalue < 0.01


def test_generated_city_is_deterministic_for_a_seed():
    first = generate_city("dense_urban", 500.0, seed=7)
    again = generate_city("dense_urban", 500.0, seed=7)
    other = generate_city("dense_urban", 500.0, seed=8)
    assert np.array_equal(first.heights_m, again.heights_m)
    assert all(
        np.array_equal(f, g) for f, g in zip(first.footprints_m, again.footprints_m, strict=True)
    )
    assert not np.array_equal(first.heights_m, other.heights_m)


def test_generated_city_takes_explicit_parameters():
    city = generate_city((0.3, 500.0, 15.0), 600.0, seed=2)
    named = generate_city("urban", 600.0, seed=2)
    assert np.array_equal(city.heights_m, named.heights_m)


@pytest.mark.parametrize(
    ("environment", "area", "match"),
    [
        ((0.9999, 500.0, 15.0), 500.0, "streets .* wide"),
        ("urban", 30.0, "lattice period"),
        ("downtown", 500.0, "environment"),
        ((1.2, 500.0, 15.0), 500.0, "alpha"),
        ((0.3, -5.0, 15.0), 500.0, "beta"),
        ((0.3, 500.0, 0.0), 500.0, "gamma"),
        ("urban", -1.0, "area_size_m"),
    ],
)
def test_generate_city_refuses_bad_input(environment, area, match):
    with pytest.raises(ValueError, match=match):
        generate_city(environment, area, seed=0)


# -- the footprint reader ---------------------------------------------------------------


def _collection(ring, height=20.0, ident="b7", geometry_type="Polygon", rings=None):
    good = {"type": "Feature", "id": "ok", "properties": {"height_m": 10.0}}
    good["geometry"] = {"type": "Polygon", "coordinates": [[[1, 1], [5, 1], [5, 5], [1, 5]]]}
    bad = {"type": "Feature", "id": ident, "properties": {"height_m": height}}
    bad["geometry"] = {"type": geometry_type, "coordinates": rings if rings else [ring]}
    return {"type": "FeatureCollection", "features": [good, bad]}


SQUARE = [[10, 10], [20, 10], [20, 20], [10, 20]]


@pytest.mark.parametrize(
    ("collection", "reason"),
    [
        (_collection([[10, 10], [20, 20], [20, 10], [10, 20]]), "self-intersecting"),  # bow tie
        (_collection([[10, 10], [20, 10], [20, 20], [15, 10], [10, 20]]), "self-intersecting"),
        (_collection([[10, 10], [20, 10], [20, 20], [10, 20], [20, 10]]), "self-intersecting"),
        (_collection([[10, 10], [120, 10], [120, 20], [10, 20]]), "outside the area"),
        (_collection([[-1, 10], [20, 10], [20, 20]]), "outside the area"),
        (_collection(SQUARE, height=-3.0), "outside \\(0, 1000\\]"),
        (_collection(SQUARE, height=0.0), "outside \\(0, 1000\\]"),
        (_collection(SQUARE, height=MAX_BUILDING_HEIGHT_M * 5), "outside \\(0, 1000\\]"),
        (_collection(SQUARE, height=float("nan")), "outside \\(0, 1000\\]"),
        (_collection(SQUARE, height="tall"), "not a number"),
        (_collection(SQUARE, height=None), "missing"),
        (_collection([[10, 10], [20, 10]]), "distinct vertices"),
        (_collection([[10, 10], [20, 10], [30, 10]]), "self-intersecting"),  # flat: folds back
        (_collection([[10, 10], ["a", 10], [20, 20]]), "not \\[x, y\\]"),
        (_collection(SQUARE, geometry_type="MultiPolygon"), "must be a Polygon"),
        (_collection(SQUARE, rings=[SQUARE, [[12, 12], [14, 12], [14, 14]]]), "hole"),
    ],
)
def test_bad_footprints_name_the_building(collection, reason):
    with pytest.raises(ValueError, match=f"building 1 \\(id 'b7'\\).*{reason}"):
        read_footprints(collection, 100.0)


def test_bad_footprint_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match="FeatureCollection"):
        read_footprints({"type": "Feature"}, 100.0)
    path = tmp_path / "broken.geojson"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        read_footprints(path, 100.0)
    with pytest.raises(ValueError, match="cannot read"):
        read_footprints(tmp_path / "missing.geojson", 100.0)
    # a feature without an id is named by its index
    collection = _collection(SQUARE, height=-1.0)
    del collection["features"][1]["id"]
    with pytest.raises(ValueError, match=r"building 1 is invalid"):
        read_footprints(collection, 100.0)


def test_footprints_leaving_no_street_are_refused():
    whole = [[0, 0], [100, 0], [100, 100], [0, 100]]
    feature = {"type": "Feature", "properties": {"height_m": 5.0}}
    feature["geometry"] = {"type": "Polygon", "coordinates": [whole]}
    with pytest.raises(ValueError, match="no street"):
        read_footprints({"type": "FeatureCollection", "features": [feature]}, 100.0)


def test_footprints_read_from_a_file(tmp_path):
    path = tmp_path / "district.geojson"
    path.write_text(json.dumps(_district()))
    from_file = read_footprints(path, 200.0)
    from_mapping = read_footprints(_district(), 200.0)
    assert from_file.names == from_mapping.names
    assert "id 'U'" in from_file.names[1]
    assert all(
        np.array_equal(f, g)
        for f, g in zip(from_file.footprints_m, from_mapping.footprints_m, strict=True)
    )
    # every ring is stored counter-clockwise whatever its orientation in the file
    assert all(
        0.5 * np.sum(f[:, 0] * np.roll(f[:, 1], -1) - np.roll(f[:, 0], -1) * f[:, 1]) > 0
        for f in from_file.footprints_m
    )


# -- the validation study's measured shape ----------------------------------------------

STUDIES = Path(__file__).resolve().parents[1] / "studies"


@pytest.mark.parametrize("environment", ["suburban", "urban", "dense_urban"])
def test_validation_study_shape(environment):
    """docs/city.md: the 0.05 criterion does not hold, so the measured shape is checked
    instead, on a smaller sample of the study's own sampling (one city, 3000 links): the
    share rises with the angle, and at mid angles it lies below the S-curve."""
    if str(STUDIES) not in sys.path:  # the studies are scripts, not a package
        sys.path.insert(0, str(STUDIES))
    import city_los

    from mapopt.channel import los_probability
    from mapopt.config import ENVIRONMENT_PRESETS

    elevation, los, _ = city_los.sample_links(environment, 0, 3000)
    edges = [5.0, 25.0, 55.0, 90.0]
    which = np.digitize(elevation, edges) - 1
    share = [los[which == b].mean() for b in range(3)]
    assert share[0] < share[1] < share[2]
    preset = ENVIRONMENT_PRESETS[environment]
    closed = los_probability(elevation[which == 1], preset["los_a"], preset["los_b"]).mean()
    assert share[1] < closed - 0.1
