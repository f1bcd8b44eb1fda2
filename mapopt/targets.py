"""Clustering targets shared by the planners and the reward (Section III-C, IV).

The UEs are clustered with KMeans into C clusters; each centroid's altitude is
the lowest at which a MAP's aperture covers its whole cluster (clipped to the
zone); centroids are assigned one-to-one to MAPs by minimum total distance
(Hungarian). Two KMeans back-ends give the same clustering law: scikit-learn
for single snapshots, and a batched numpy Lloyd with k-means++ seeding for the
environment's hot path (many scenarios at once, no Python loop over them).
When UEs move, :func:`warm_targets` follows the previous slot's centroids with
a few Lloyd iterations instead of re-clustering from scratch. With a city,
:func:`map_aware_targets` moves each target to a nearby point that sees its cluster
through the buildings (the map-aware planners' rule).

The batched functions (:func:`kmeans_batched`, :func:`lloyd`, :func:`inertia`,
:func:`cluster_counts`, :func:`centroid_targets`, :func:`cluster_ues`,
:func:`warm_targets`, :func:`restarts_for`, :func:`assign_targets`) are hot-path kernels:
the environment (:class:`mapopt.env.VectorEnv`, whose config and positions are validated
on entry) and the planners of ``baselines`` call them on arrays already checked, every
slot, so they do not check again. They stay public but out of ``__all__``;
``tests/test_kernels.py`` checks that finite in-range inputs give finite targets.
:func:`kmeans_sklearn`, the single-snapshot back-end, validates its arguments.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import warnings
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from mapopt.channel import covering_altitude_m, elevation_deg, in_aperture
from mapopt.city import City, inside_buildings, los_mask
from mapopt.config import MAX_COUNT, ScenarioConfig
from mapopt.kinematics import lattice_axes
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
    "MAX_KMEANS_WORK",
    "MAX_MAP_AWARE_SEGMENTS",
    "MAX_SKLEARN_SEED",
    "kmeans_sklearn",
    "map_aware_targets",
]

_MAX_LLOYD_ITERATIONS = 100
#: Largest seed of :func:`kmeans_sklearn`: scikit-learn's ``random_state`` is an int in
#: [0, 2**32 - 1] (a larger one reached its own message, naming ``random_state``).
MAX_SKLEARN_SEED = 2**32 - 1
_CHUNK_ELEMENTS = 1 << 16
"""Largest (rows x K x C) distance block computed at once (512 KiB of float64: cache-sized)."""
#: Below this largest |coordinate| :func:`kmeans_sklearn` rescales the points by a power of
#: two before clustering: squared distances of points this small (1e-300 m) underflow to 0,
#: so that scikit-learn would see one point. 2**-300 (about 5e-91) keeps squares far above
#: the smallest normal float; a power of two scales exactly, and no valid zone is this small.
_TINY_SCALE = 2.0**-300


def _sq_dist(px: np.ndarray, py: np.ndarray, cent: np.ndarray) -> np.ndarray:
    """(n, K, C) squared distances, one coordinate at a time (no (n, K, C, 2) temporary)."""
    dx = px[:, :, None] - cent[:, None, :, 0]
    dy = py[:, :, None] - cent[:, None, :, 1]
    return dx * dx + dy * dy


def _nearest_labels(px, py, msk, cent) -> np.ndarray:
    """(n, K) index of the nearest centroid (-1 for masked points), in row chunks.

    Compares ``|c|^2 - 2 x.c`` (the squared distance less ``|x|^2``, the same
    for every centroid) as one batched matrix product per chunk.
    """
    n, k = px.shape
    c = cent.shape[1]
    out = np.empty((n, k), dtype=np.int64)
    aug = np.empty((n, 3, c))  # [-2 cx; -2 cy; |c|^2]
    aug[:, 0] = -2.0 * cent[..., 0]
    aug[:, 1] = -2.0 * cent[..., 1]
    aug[:, 2] = cent[..., 0] ** 2 + cent[..., 1] ** 2
    step = max(1, _CHUNK_ELEMENTS // max(1, k * c))
    for lo in range(0, n, step):
        sl = slice(lo, lo + step)
        pts = np.stack([px[sl], py[sl], np.ones_like(px[sl])], axis=-1)  # (n', K, 3)
        out[sl] = np.matmul(pts, aug[sl]).argmin(axis=2)
    return np.where(msk, out, -1)


def _member_means(px, py, labels, cent) -> np.ndarray:
    """Centroids (n, C, 2) as the member means; an emptied cluster keeps ``cent``."""
    n, c = cent.shape[:2]
    valid = labels >= 0
    flat = (np.arange(n)[:, None] * c + labels)[valid]
    counts = np.bincount(flat, minlength=n * c).reshape(n, c)
    sx = np.bincount(flat, weights=px[valid], minlength=n * c).reshape(n, c)
    sy = np.bincount(flat, weights=py[valid], minlength=n * c).reshape(n, c)
    safe = np.maximum(counts, 1)
    new = np.stack([sx / safe, sy / safe], axis=-1)
    return np.where(counts[..., None] > 0, new, cent)


def lloyd(
    points: np.ndarray,
    mask: np.ndarray,
    centroids: np.ndarray,
    max_iterations: int = _MAX_LLOYD_ITERATIONS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lloyd iterations of B point sets from given centroids, each until its labels settle.

    ``points`` (B, K, 2), ``mask`` (B, K) bool, ``centroids`` (B, C, 2). Returns
    ``(centroids, labels (B, K), counts (B, C))`` after at most ``max_iterations``
    label updates per set; a set whose labels settled is no longer computed.
    An emptied cluster keeps its previous centroid (its count is 0).
    """
    n, k = points.shape[:2]
    c = centroids.shape[1]
    px, py = points[..., 0], points[..., 1]
    cent = np.array(centroids, dtype=float)
    labels = np.full((n, k), -1, dtype=np.int64)
    live = np.arange(n)
    for _ in range(max_iterations):
        if live.size == 0:
            break
        new = _nearest_labels(px[live], py[live], mask[live], cent[live])
        moved = (new != labels[live]).any(axis=1)
        live = live[moved]
        if live.size == 0:
            break
        labels[live] = new[moved]
        cent[live] = _member_means(px[live], py[live], labels[live], cent[live])
    return cent, labels, cluster_counts(labels, c)


def cluster_counts(labels: np.ndarray, n_clusters: int) -> np.ndarray:
    """(B, C) members of each cluster; ``labels`` (B, K), -1 for inactive points."""
    n, c = labels.shape[0], n_clusters
    valid = labels >= 0
    flat = (np.arange(n)[:, None] * c + labels)[valid]
    return np.bincount(flat, minlength=n * c).reshape(n, c)


def inertia(points: np.ndarray, mask: np.ndarray | None, centroids: np.ndarray) -> np.ndarray:
    """(B,) sum over the active points of the squared distance to the nearest centroid."""
    if mask is None:
        mask = np.ones(points.shape[:2], bool)
    out = np.zeros(points.shape[0])
    k, c = points.shape[1], centroids.shape[1]
    step = max(1, _CHUNK_ELEMENTS // max(1, k * c))
    for lo in range(0, points.shape[0], step):
        sl = slice(lo, lo + step)
        d2 = _sq_dist(points[sl, :, 0], points[sl, :, 1], centroids[sl]).min(axis=2)
        out[sl] = np.where(mask[sl], d2, 0.0).sum(axis=1)
    return out


def kmeans_batched(
    points: np.ndarray,
    mask: np.ndarray | None,
    n_clusters: int,
    rng: np.random.Generator,
    restarts: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """KMeans of B point sets at once: k-means++ seeding, Lloyd iterations.

    ``points`` (B, K, 2), ``mask`` (B, K) bool or None. Returns ``(centroids
    (B, C, 2), labels (B, K))``; the best of ``restarts`` runs by inertia.
    Masked points take label -1. With fewer active points than clusters some
    centroids coincide. With no active point the centroids are all zero.
    """
    bsz, k, dim = points.shape
    if dim != 2:
        raise ValueError(f"points must have shape (B, K, 2), got {points.shape}")
    c = n_clusters
    if mask is None:
        mask = np.ones((bsz, k), bool)
    reps = restarts
    pts = np.repeat(points, reps, axis=0)  # (B*R, K, 2)
    msk = np.repeat(mask, reps, axis=0)
    n = pts.shape[0]
    rows = np.arange(n)
    weight = msk.astype(float)
    has_any = msk.any(axis=1)
    centroids = np.zeros((n, c, dim))
    if k == 0:
        return centroids[::reps], np.zeros((bsz, 0), dtype=np.int64)
    px, py = pts[..., 0], pts[..., 1]
    # k-means++ seeding: first centre uniform over active points, then by D^2.
    best_d2 = np.full((n, k), np.inf)
    for j in range(c):
        if j == 0:
            prob = weight
        else:
            prob = np.where(msk, best_d2, 0.0)
            degenerate = prob.sum(axis=1) <= 0
            prob = np.where(degenerate[:, None], weight, prob)
        cum = np.cumsum(prob, axis=1)
        total = cum[:, -1]
        u = rng.random(n) * total
        idx = np.minimum((cum <= u[:, None]).sum(axis=1), k - 1)
        centroids[:, j] = pts[rows, idx]
        dx = px - centroids[:, j, 0][:, None]
        dy = py - centroids[:, j, 1][:, None]
        best_d2 = np.minimum(best_d2, dx * dx + dy * dy)
    centroids, labels, _ = lloyd(pts, msk, centroids)
    best = inertia(pts, msk, centroids).reshape(bsz, reps).argmin(axis=1)
    pick = np.arange(bsz) * reps + best
    cent, lab = centroids[pick], labels[pick]
    cent = np.where(has_any[pick][:, None, None], cent, 0.0)
    return cent, lab


MAX_KMEANS_WORK = 10**8
"""Largest ``n_init x max(K, C) x C`` of :func:`kmeans_sklearn` (about 15 s of CPU)."""


def kmeans_sklearn(points: np.ndarray, n_clusters: int, seed: int = 0, n_init: int = 10):
    """scikit-learn KMeans of one point set (K, D) -> (centroids (C, D), labels (K,)).

    ``seed`` is an int in [0, :data:`MAX_SKLEARN_SEED`] (scikit-learn's range), ``points``
    a finite (K, D) array with D >= 1 whose coordinates lie within
    +-:data:`~mapopt.validation.MAX_COORDINATE_M` (beyond, squared distances overflow);
    anything else raises ``ValueError`` naming it.

    With fewer distinct points than clusters some centroids coincide (each point lies on
    its own centroid); points at a tiny scale (1e-300 m) are clustered as if magnified,
    so that their squared distances do not underflow to 0.
    """
    points = as_float_array("points", points)
    if points.ndim != 2 or points.shape[1] < 1:
        raise invalid("points", points.shape, "the shape (K, D) of K points, D >= 1")
    magnitude = np.abs(points)
    scale = float(np.max(magnitude, initial=0.0))
    if scale > MAX_COORDINATE_M:
        i = int(np.flatnonzero(np.any(magnitude > MAX_COORDINATE_M, axis=1))[0])
        raise invalid(
            f"points[{i}]",
            tuple(points[i].tolist()),
            f"within +-{MAX_COORDINATE_M:g} m on every axis (MAX_COORDINATE_M)",
        )
    n_clusters = validate("n_clusters", n_clusters, Integer(1, MAX_COUNT))
    seed = validate("seed", seed, Integer(0, MAX_SKLEARN_SEED))
    n_init = validate("n_init", n_init, Integer(1, MAX_COUNT))
    work = n_init * max(points.shape[0], n_clusters) * n_clusters
    if work > MAX_KMEANS_WORK:
        # each restart's Lloyd iterations cost max(K, C) x C distances (K is padded to C):
        # 3000 clusters of 6 points at n_init = 10 (9e7) already took about 15 s
        raise invalid(
            "n_clusters",
            n_clusters,
            f"small enough that n_init x max(K, C) x C = {n_init} x "
            f"{max(points.shape[0], n_clusters)} x {n_clusters} = {work:.3g} fits "
            f"MAX_KMEANS_WORK = {MAX_KMEANS_WORK:.0e} (fewer clusters, points or restarts)",
        )
    if 0.0 < scale < _TINY_SCALE:
        # magnify by 2**-e (exact), cluster, shrink the centroids back by the same power
        exponent = math.frexp(scale)[1]
        cent, lab = _kmeans_sklearn(np.ldexp(points, -exponent), n_clusters, seed, n_init)
        return np.ldexp(cent, exponent), lab
    return _kmeans_sklearn(points, n_clusters, seed, n_init)


def _kmeans_sklearn(points: np.ndarray, n_clusters: int, seed: int, n_init: int):
    """:func:`kmeans_sklearn` of checked arguments."""
    from sklearn.cluster import KMeans
    from sklearn.exceptions import ConvergenceWarning

    k = points.shape[0]
    if k == 0:
        return np.zeros((n_clusters, points.shape[1])), np.zeros(0, dtype=np.int64)
    if k < n_clusters:  # sklearn needs K >= C: pad by repeating points
        reps = points[np.arange(n_clusters - k) % k]
        cent, lab = _kmeans_sklearn(np.concatenate([points, reps]), n_clusters, seed, n_init)
        return cent, lab[:k]
    # One thread: a few hundred points gain nothing from OpenMP, whose spinning
    # threads slow each call ~10x when the cores are shared (parallel sweeps).
    # Fewer distinct points than clusters (duplicated UEs, or the padding above): scikit-
    # learn warns that some clusters coincide, and its result is still right (every point
    # lies on its centroid, inertia 0), so the warning is silenced for that case only.
    # (catch_warnings is entered only then: it swaps the process-wide filters)
    few_distinct = _fewer_distinct(points, n_clusters)
    silenced = warnings.catch_warnings() if few_distinct else contextlib.nullcontext()
    with _threadpools().limit(limits=1), silenced:
        if few_distinct:
            warnings.filterwarnings(
                "ignore", "Number of distinct clusters", category=ConvergenceWarning
            )
        km = KMeans(n_clusters=n_clusters, n_init=n_init, random_state=seed).fit(points)
    return km.cluster_centers_, km.labels_.astype(np.int64)


def _fewer_distinct(points: np.ndarray, n_clusters: int) -> bool:
    """Whether ``points`` (K, D) has fewer distinct rows than ``n_clusters``.

    The distinct values of the first coordinate bound the distinct rows from below: enough
    of them settle it (the usual case) without sorting whole rows.
    """
    if n_clusters <= 1 or np.unique(points[:, 0]).size >= n_clusters:
        return False
    return np.unique(points, axis=0).shape[0] < n_clusters


@lru_cache(maxsize=1)
def _threadpools():
    """threadpoolctl controller of the native thread pools, scikit-learn's OpenMP included."""
    import sklearn.cluster  # noqa: F401  (loads its OpenMP runtime, so the controller sees it)
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def centroid_targets(
    centroids_xy: np.ndarray, labels: np.ndarray, ue_xy: np.ndarray, cfg: ScenarioConfig
) -> np.ndarray:
    """(B, C, 3) targets: centroid xy and the altitude covering its cluster.

    ``centroids_xy`` (B, C, 2), ``labels`` (B, K) (-1 for inactive), ``ue_xy``
    (B, K, 2). The altitude is r / tan(aperture / 2) above the UEs, r the
    largest member distance to the centroid, clipped to the zone (C4).
    """
    bsz, c = centroids_xy.shape[:2]
    valid = labels >= 0
    own = np.take_along_axis(centroids_xy, np.maximum(labels, 0)[..., None], axis=1)  # B,K,2
    dx, dy = ue_xy[..., 0] - own[..., 0], ue_xy[..., 1] - own[..., 1]
    dist = np.sqrt(dx * dx + dy * dy)  # each UE to its own centroid
    radius = np.zeros(bsz * c)
    np.maximum.at(radius, (np.arange(bsz)[:, None] * c + labels)[valid], dist[valid])
    radius = radius.reshape(bsz, c)
    alt = covering_altitude_m(radius, cfg.map_radio.aperture_deg, cfg.link.ue_height_m)
    alt = np.clip(alt, cfg.min_altitude_m, cfg.max_altitude_m)
    return np.concatenate([centroids_xy, alt[..., None]], axis=-1)


def cluster_ues(
    ue_positions_m: np.ndarray,
    mask: np.ndarray | None,
    cfg: ScenarioConfig,
    rng: np.random.Generator,
    n_clusters: int | None = None,
) -> np.ndarray:
    """(B, C, 3) centroid targets of B scenarios (batched KMeans back-end)."""
    c = cfg.clusters if n_clusters is None else n_clusters
    xy = ue_positions_m[..., :2]
    cent, lab = kmeans_batched(xy, mask, c, rng, restarts_for(cfg, xy.shape[1], c))
    return centroid_targets(cent, lab, xy, cfg)


def restarts_for(cfg: ScenarioConfig, n_points: int, n_clusters: int) -> int:
    """k-means++ restarts of a full clustering of ``n_points`` UEs into ``n_clusters``.

    ``reward.kmeans_restarts``, capped at ``reward.kmeans_restart_budget_pairs //
    (n_points n_clusters)`` (at least 1) so that a large scenario's cost stays bounded.
    """
    rcfg = cfg.reward
    budget = rcfg.kmeans_restart_budget_pairs
    if budget is None:
        return rcfg.kmeans_restarts
    return max(1, min(rcfg.kmeans_restarts, budget // max(1, n_points * n_clusters)))


def warm_targets(
    ue_positions_m: np.ndarray,
    mask: np.ndarray,
    previous_targets_m: np.ndarray,
    cfg: ScenarioConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Targets of B scenarios refreshed by Lloyd iterations from the previous centroids.

    ``ue_positions_m`` (B, K, 3), ``mask`` (B, K), ``previous_targets_m`` (B, C, 3)
    (their xy are the previous centroids). One run, at most
    ``reward.target_warm_iterations`` iterations, no randomness. Returns
    ``(targets (B, C, 3), stale (B,))``: ``stale`` marks the scenarios where a
    cluster emptied, whose targets the caller must re-cluster fully (their rows
    of ``targets`` hold the previous targets).
    """
    xy = ue_positions_m[..., :2]
    cent, lab, counts = lloyd(
        xy, mask, previous_targets_m[..., :2], cfg.reward.target_warm_iterations
    )
    stale = (counts == 0).any(axis=1)
    out = previous_targets_m.copy()
    ok = ~stale
    if ok.any():
        out[ok] = centroid_targets(cent[ok], lab[ok], xy[ok], cfg)
    return out, stale


@lru_cache(maxsize=16)
def _permutations(m: int) -> np.ndarray:
    return np.array(list(itertools.permutations(range(m))), dtype=np.int64)


def assign_targets(map_positions_m: np.ndarray, targets_m: np.ndarray) -> np.ndarray:
    """(B, M) index of the target assigned to each MAP, one-to-one.

    Minimises the total MAP-to-target distance (Hungarian). With more MAPs
    than targets the surplus MAPs take their nearest target (so two MAPs may
    share one); with more targets than MAPs some targets stay unassigned.
    Small square problems (M = C <= 7) are solved by vectorised enumeration.
    """
    bsz, m = map_positions_m.shape[:2]
    c = targets_m.shape[1]
    dist = np.linalg.norm(map_positions_m[:, :, None, :] - targets_m[:, None, :, :], axis=-1)
    if m == c and m <= 7:
        perms = _permutations(m)  # (P, M)
        cost = dist[:, np.arange(m)[None, :], perms].sum(axis=2)  # (B, P)
        return perms[cost.argmin(axis=1)]
    out = dist.argmin(axis=2)
    for b in range(bsz):
        rows, cols = linear_sum_assignment(dist[b])
        out[b, rows] = cols
    return out


#: Largest candidates x UEs :func:`map_aware_targets` checks in its one ``los_mask`` call
#: (a few tens of bytes a segment: about 1 GB here; 2783 x 25 = 7e4 by default).
MAX_MAP_AWARE_SEGMENTS = 2 * 10**7


def map_aware_targets(
    city: City,
    ue_positions_m: Any,
    labels: Any,
    anchors_m: Any,
    config: ScenarioConfig,
    *,
    weights: Any = None,
    offsets_m: Any = None,
    altitudes_m: Any = None,
) -> np.ndarray:
    """(C, 3) targets that see their clusters through the city: the map-aware target rule.

    Each cluster ``c`` (the UEs with ``labels == c``) gets, among its candidates, the one
    of highest **score**: the ``weights``-weighted count of its UEs that the candidate sees
    in LoS (:func:`mapopt.city.los_mask`) *and* inside the MAP's aperture (the rate of a
    UE outside it takes the sidelobe gain, LoS or not). Ties go to the candidate nearest
    (3D) to the cluster's anchor, then to the first in candidate order: deterministic.

    ``anchors_m`` (C, 3) are the blind targets (e.g. :func:`centroid_targets`: centroid xy,
    covering altitude). A cluster's candidates are its anchor's xy plus each of
    ``offsets_m`` ((N, 2) metres; None: the ``step_m`` lattice offsets within
    +-``cluster_radius_m`` per axis, 11 x 11 by default), at each of ``altitudes_m``
    (None: the zone's ``step_m`` levels, :func:`mapopt.kinematics.lattice_axes`) and at the
    anchor itself; those outside the zone (C4) or inside a building are dropped. A
    cluster with no member, or whose candidates all lie in buildings, keeps its anchor.
    With an anchor on the zone's lattice and the default offsets and altitudes every
    candidate is a lattice node. All candidates of all clusters are checked against all
    UEs in one ``los_mask`` call.

    ``ue_positions_m`` (K, 3); ``labels`` (K,) ints in [-1, C) (-1: not in a cluster);
    ``weights`` (K,) non-negative (e.g. the demands; None: 1 each). Invalid inputs raise
    ``ValueError`` naming the argument.

    >>> from mapopt.city import read_footprints
    >>> wall = {"type": "Polygon", "coordinates": [[[90, 0], [95, 0], [95, 200], [90, 200]]]}
    >>> city = read_footprints({"type": "FeatureCollection", "features": [
    ...     {"type": "Feature", "geometry": wall, "properties": {"height_m": 80.0}}]}, 200.0)
    >>> cfg = ScenarioConfig()
    >>> ues = np.array([[100.0, 100.0, 1.5], [110.0, 100.0, 1.5]])
    >>> anchor = np.array([[80.0, 100.0, 30.0]])  # behind the wall: neither UE in sight
    >>> bool(los_mask(city, anchor, ues).any())
    False
    >>> target = map_aware_targets(city, ues, np.array([0, 0]), anchor, cfg)
    >>> target.tolist(), bool(los_mask(city, target, ues).all())  # on the wall's face: outside
    ([[95.0, 100.0, 30.0]], True)
    """
    if not isinstance(city, City):
        raise invalid_type("city", city, "a City (generate_city, read_footprints)")
    validate("config", config, InstanceOf(ScenarioConfig))
    ues = as_float_array("ue_positions_m", ue_positions_m)
    if ues.ndim != 2 or ues.shape[1] != 3:
        raise invalid("ue_positions_m", ues.shape, "the shape (K, 3) of K UE positions")
    k = ues.shape[0]
    anchors = as_float_array("anchors_m", anchors_m)
    if anchors.ndim != 2 or anchors.shape[1] != 3:
        raise invalid("anchors_m", anchors.shape, "the shape (C, 3) of C anchor positions")
    c = anchors.shape[0]
    for name, arr in (("ue_positions_m", ues), ("anchors_m", anchors)):
        if arr.size and float(np.abs(arr).max()) > MAX_COORDINATE_M:
            i = int(np.flatnonzero(np.any(np.abs(arr) > MAX_COORDINATE_M, axis=1))[0])
            within = f"within +-{MAX_COORDINATE_M:g} m on every axis (MAX_COORDINATE_M)"
            raise invalid(f"{name}[{i}]", tuple(arr[i].tolist()), within)
    try:
        lab = np.asarray(labels)
    except (TypeError, ValueError):  # ragged nested lists
        raise invalid("labels", labels, f"(K,) = ({k},) integers") from None
    if lab.shape != (k,) or (k and lab.dtype.kind not in "iu"):
        raise invalid(
            "labels",
            f"<array {lab.dtype} {lab.shape}>",
            f"(K,) = ({k},) integers, one per row of ue_positions_m",
        )
    lab = lab.astype(np.int64)
    if k and (lab.min() < -1 or lab.max() >= c):
        bad = int(np.flatnonzero((lab < -1) | (lab >= c))[0])
        raise invalid(
            f"labels[{bad}]", int(lab[bad]), f"a cluster in [-1, {c}) (C = {c} rows of anchors_m)"
        )
    if weights is None:
        w = np.ones(k)
    else:
        w = as_float_array("weights", weights)
        if w.shape != (k,) or np.any(w < 0):
            raise invalid("weights", f"<array {w.shape}>", f"(K,) = ({k},) non-negative values")
    lo, hi = np.asarray(config.zone_low_m), np.asarray(config.zone_high_m)
    if offsets_m is None:
        reach = int(np.floor(config.cluster_radius_m / config.step_m + 1e-9))
        grid = config.step_m * np.arange(-reach, reach + 1)
        gx, gy = np.meshgrid(grid, grid, indexing="ij")
        offsets = np.stack([gx.ravel(), gy.ravel()], axis=1)
    else:
        offsets = as_float_array("offsets_m", offsets_m)
        if offsets.ndim != 2 or offsets.shape[1] != 2 or offsets.shape[0] < 1:
            raise invalid("offsets_m", offsets.shape, "the shape (N, 2), N >= 1, of xy offsets")
    if altitudes_m is None:
        alts = lattice_axes(config)[2]
    else:
        alts = np.atleast_1d(as_float_array("altitudes_m", altitudes_m))
        if alts.ndim != 1 or alts.size < 1:
            raise invalid("altitudes_m", alts.shape, "a non-empty (L,) array of altitudes")
        alts = np.array([validate("altitudes_m", a, Real(lo[2], hi[2])) for a in alts])
    n_cand = offsets.shape[0] * alts.size + 1
    if n_cand * k > MAX_MAP_AWARE_SEGMENTS:
        raise invalid(
            "offsets_m",
            f"<{offsets.shape[0]} offsets x {alts.size} altitudes>",
            f"few enough that candidates x K = {n_cand} x {k} fits "
            f"MAX_MAP_AWARE_SEGMENTS = {MAX_MAP_AWARE_SEGMENTS:.0e} link checks",
        )
    out = anchors.copy()
    if k == 0 or c == 0:
        return out
    # (C, N, 3) candidates: the anchor first, then every offset at every altitude
    xy = anchors[:, None, :2] + offsets[None]  # (C, n_off, 2)
    grid_xyz = np.concatenate(
        [
            np.repeat(xy, alts.size, axis=1),
            np.broadcast_to(
                np.tile(alts, offsets.shape[0])[None, :, None], (c, xy.shape[1] * alts.size, 1)
            ),
        ],
        axis=2,
    )
    cand = np.concatenate([anchors[:, None, :], grid_xyz], axis=1)
    usable = np.all((cand >= lo - 1e-9) & (cand <= hi + 1e-9), axis=2)
    usable &= ~inside_buildings(city, cand)
    # each member against its own cluster's usable candidates, in the aperture first: only
    # those pairs go to the one los_mask call (a UE outside the aperture scores nothing)
    n = cand.shape[1]
    ue = np.flatnonzero(lab >= 0)
    flat = (lab[ue, None] * n + np.arange(n)[None, :]).ravel()  # (members x N) candidates
    ue = np.repeat(ue, n)
    pts = cand.reshape(-1, 3)[flat]
    horiz = np.hypot(pts[:, 0] - ues[ue, 0], pts[:, 1] - ues[ue, 1])
    keep = usable.ravel()[flat]
    keep &= in_aperture(elevation_deg(horiz, pts[:, 2] - ues[ue, 2]), config.map_radio.aperture_deg)
    keep[keep] = los_mask(city, pts[keep], ues[ue[keep]])
    score = np.bincount(flat[keep], weights=w[ue[keep]], minlength=c * n).reshape(c, n)
    member = np.bincount(lab[lab >= 0], minlength=c) > 0
    dist = np.linalg.norm(cand - anchors[:, None, :], axis=2)
    for j in np.flatnonzero(member & usable.any(axis=1)):
        ok = np.flatnonzero(usable[j])
        # lexsort: the last key sorts first (highest score, then nearest, then index)
        order = np.lexsort((ok, dist[j, ok], -score[j, ok]))
        out[j] = cand[j, ok[order[0]]]
    return out
