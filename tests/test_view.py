"""The flight viewer (evaluation/view.py): a page of a tiny stored sweep, checked as a file and
in a real headless browser (the system's Chromium driven by playwright).

Without Chromium or playwright the browser tests are skipped here and fail under CI (the
environment variable ``CI`` set): there they must run."""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from evaluation import store, view
from evaluation.harness import run_sweep, scenario_seed
from mapopt.config import ScenarioConfig
from mapopt.network import INACTIVE, MBS
from mapopt.units import BPS_PER_GBPS

POLICIES = ["hover", "random"]  # random's MAPs move every slot, hover's never
STEPS = 10
CONFIG = ScenarioConfig()


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("view") / "sweep"
    run_sweep(CONFIG, POLICIES, runs=1, steps=STEPS, seed=3, out_dir=out, progress=False,
              plots=False)  # fmt: skip
    return out


@pytest.fixture(scope="module")
def page(sweep) -> Path:
    return view.flight_page(sweep)


# -- the file ---------------------------------------------------------------------------------


def test_page_is_written_beside_the_runs(sweep, page):
    assert page == sweep / "view-run0.html"
    assert page.stat().st_size > 3_000_000  # plotly's bundle is in it


def test_page_loads_nothing_from_the_network(page):
    html = page.read_text()
    tags = re.findall(r"<script[^>]*>", html, re.I)
    assert tags and not any(re.search(r"\bsrc\s*=", t, re.I) for t in tags)  # all inline
    outside = re.sub(r"<script[^>]*>.*?</script>", "", html, flags=re.I | re.S)
    assert not re.search(r"(src|href)\s*=", outside, re.I)  # no stylesheet, image, link
    assert "plotly.js v" in html  # the bundle itself


def test_frames_one_a_slot(sweep):
    figure = view.flight_figure(sweep)
    assert [f["name"] for f in figure["frames"]] == [str(t) for t in range(STEPS + 1)]
    labels = [s["label"] for s in figure["layout"]["sliders"][0]["steps"]]
    assert labels == [str(t) for t in range(STEPS + 1)]


def test_long_runs_are_subsampled_and_say_so(sweep, monkeypatch):
    monkeypatch.setattr(view, "MAX_FRAMES", 4)  # 10 slots: stride 3, the last slot kept
    figure = view.flight_figure(sweep)
    assert [f["name"] for f in figure["frames"]] == ["0", "3", "6", "9", "10"]
    notes = " ".join(a["text"] for a in figure["layout"]["annotations"])
    assert "stride 3" in notes


def test_every_planner_has_a_panel_with_its_rate(sweep):
    figure = view.flight_figure(sweep)
    scenes = {t["scene"] for t in figure["data"]}
    assert scenes == {"scene", "scene2"}
    heads = [a["text"] for a in figure["frames"][4]["layout"]["annotations"][:2]]
    for policy, head in zip(POLICIES, heads, strict=True):
        rate = store.load_run(sweep, policy, 0)["sum_rate_bps"][3] / BPS_PER_GBPS
        assert f"<b>{policy}</b>" in head and f"{rate:.3f} Gbps" in head


def test_axes_are_titled_in_metres(sweep):
    layout = view.flight_figure(sweep)["layout"]
    for scene in ("scene", "scene2"):
        titles = [layout[scene][f"{a}axis"]["title"]["text"] for a in "xyz"]
        assert titles == ["x [m]", "y [m]", "z [m]"]


def test_policies_picks_and_orders_the_panels(sweep):
    figure = view.flight_figure(sweep, policies=["random"])
    assert {t["scene"] for t in figure["data"]} == {"scene"}
    assert "<b>random</b>" in figure["layout"]["annotations"][0]["text"]


def test_path_argument_is_where_the_page_goes(sweep, tmp_path):
    target = tmp_path / "flight.html"
    assert view.flight_page(sweep, path=target, policies="hover") == target
    assert target.is_file()


# -- the replay -------------------------------------------------------------------------------


@pytest.mark.parametrize("policy", POLICIES)
def test_replay_reproduces_the_stored_run_bit_for_bit(sweep, policy):
    arrays = store.load_run(sweep, policy, 0)
    serving, exact = view.replay_serving(arrays, CONFIG, scenario_seed(3, 0))
    assert exact
    assert serving.shape == (STEPS, CONFIG.ue_capacity)
    active = arrays["ue_mask"][1:]  # slot t's association is of the UEs after its step
    assert ((serving == INACTIVE) == ~active).all()
    assert ((serving >= MBS) | ~active).all() and (serving < CONFIG.n_maps).all()
    assert (serving >= 0).any()  # some UE is on a MAP: the links are not all MBS ones


def test_replay_of_another_deployment_is_refused(sweep):
    arrays = store.load_run(sweep, "random", 0)
    with pytest.raises(ValueError, match="does not reproduce it"):
        view.replay_serving(arrays, CONFIG, scenario_seed(3, 1), "policy 'random' run 0")


# -- bad input --------------------------------------------------------------------------------


def test_missing_directory_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"out_dir=.* is invalid: must be a compare or sweep"):
        view.flight_page(tmp_path / "none")


def test_directory_without_a_sweep_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"out_dir=.* is invalid: must be a compare or sweep"):
        view.flight_page(tmp_path)


@pytest.mark.parametrize("run", [1, 5])
def test_run_not_stored_is_refused(sweep, run):
    with pytest.raises(ValueError, match=rf"run={run} is invalid: must be a run stored"):
        view.flight_page(sweep, run=run)


@pytest.mark.parametrize("run", [-1, 1.5, "0", True])
def test_run_not_an_index_is_refused(sweep, run):
    with pytest.raises(ValueError, match=r"run=.* is invalid: must be an integer in \[0, inf\]"):
        view.flight_page(sweep, run=run)


def test_policy_not_stored_is_refused(sweep):
    with pytest.raises(ValueError, match=r"policies\[1\]='centralized' is invalid: .*hover"):
        view.flight_page(sweep, policies=["hover", "centralized"])


def test_policy_not_a_string_is_refused(sweep):
    with pytest.raises(ValueError, match=r"policies\[0\]=3 is invalid: must be a policy string"):
        view.flight_page(sweep, policies=[3])


def test_no_policy_is_refused(sweep):
    with pytest.raises(ValueError, match=r"policies=\[\] is invalid: must be at least one"):
        view.flight_page(sweep, policies=[])


def test_policies_of_another_type_is_refused(sweep):
    with pytest.raises(TypeError, match=r"policies=\{.*\} is invalid"):
        view.flight_page(sweep, policies={"hover"})


def test_damaged_run_is_named(sweep, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(sweep, copy)
    js = store.run_paths(copy, "random", 0)[1]
    record = json.loads(js.read_text())
    js.write_text(json.dumps({**record, "sum_rate_mbps": 1.0}))
    with pytest.raises(ValueError, match=r"run_00000.json: record checksum mismatch"):
        view.flight_page(copy)


# -- in the browser ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser():
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if chromium is None or sync_playwright is None:
        why = "no chromium on PATH" if chromium is None else "playwright is not installed"
        if os.environ.get("CI"):
            pytest.fail(f"the browser tests must run under CI: {why}")
        pytest.skip(f"{why} (apt-get install chromium; pip install playwright)")
    with sync_playwright() as p:
        # no GPU: WebGL (plotly's 3D) on the SwiftShader software renderer
        args = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
        b = p.chromium.launch(executable_path=chromium, args=args)
        yield b
        b.close()


@pytest.fixture(scope="module")
def loaded(browser, page):
    """The page open in the browser: (page, console errors and page errors, requests)."""
    tab = browser.new_page(viewport={"width": 1600, "height": 800})
    errors, requests = [], []
    tab.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    tab.on("pageerror", lambda e: errors.append(str(e)))
    tab.on("request", lambda r: requests.append(r.url))
    tab.goto(page.as_uri(), timeout=180_000)
    tab.wait_for_selector("#flight .main-svg", timeout=60_000)
    yield tab, errors, requests
    tab.close()


HEADING = "document.getElementById('flight').layout.annotations[1].text"  # random's panel


def _maps_x(tab, scene: str) -> list[float]:
    return tab.evaluate(
        f"document.getElementById('flight').data.find(t => t.uid === 'maps-{scene}').x"
    )


def _wait_for(tab, js: str, timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while not tab.evaluate(js):
        assert time.monotonic() < end, f"timed out waiting for {js}"
        tab.wait_for_timeout(100)


def test_browser_page_loads_without_errors_or_network(loaded, page):
    tab, errors, requests = loaded
    assert errors == []
    assert [u for u in requests if not u.startswith("file:")] == []
    assert tab.evaluate("document.querySelectorAll('#flight .gl-container canvas').length") > 0
    assert tab.evaluate("document.getElementById('flight').data.length") > 0


def test_browser_slider_moves_the_maps(loaded):
    tab, errors, _ = loaded
    hover, moving = _maps_x(tab, "scene"), _maps_x(tab, "scene2")
    box = tab.locator(".slider-rail-rect").bounding_box()  # a click near the rail's end
    tab.mouse.click(box["x"] + 0.95 * box["width"], box["y"] + box["height"] / 2)
    _wait_for(tab, "document.getElementById('flight').layout.sliders[0].active > 5")
    slot = tab.evaluate("document.getElementById('flight').layout.sliders[0].active")
    _wait_for(tab, f"{HEADING}.includes('slot {slot}:')")  # the frame is drawn
    assert _maps_x(tab, "scene2") != moving  # random's MAPs have moved
    assert _maps_x(tab, "scene") == hover  # hover's have not
    paths = "document.getElementById('flight').data.filter(t => t.name.endsWith('path'))"
    assert min(tab.evaluate(f"{paths}.map(t => t.x.length)")) > 5  # the paths so far grew
    assert errors == []


def test_browser_animate_shows_that_slot(loaded, sweep):
    tab, errors, _ = loaded
    tab.evaluate(  # not awaited: its promise may never settle if another animation cuts in
        "() => { Plotly.animate('flight', ['4'], {mode: 'immediate', transition: {duration: 0},"
        " frame: {duration: 0, redraw: true}}); }"
    )
    _wait_for(tab, f"{HEADING}.includes('slot 4:')")
    stored = store.load_run(sweep, "random", 0)["map_positions_m"][4, :, 0]
    assert _maps_x(tab, "scene2") == pytest.approx(stored, abs=0.006)
    assert errors == []


def test_browser_screenshot_is_not_blank(loaded, tmp_path):
    tab, _, _ = loaded
    from PIL import Image

    shot = tmp_path / "flight.png"
    tab.locator("#flight").screenshot(path=str(shot))
    pixels = np.asarray(Image.open(shot).convert("RGB")).reshape(-1, 3)
    colours = np.unique(pixels, axis=0)
    assert len(colours) > 50  # text, axes, markers and lines: not one flat colour
    tab10 = np.array([[0x1F, 0x77, 0xB4], [0xFF, 0x7F, 0x0E], [0x2C, 0xA0, 0x2C]])
    near = np.abs(pixels[:, None].astype(int) - tab10[None]).max(axis=-1) < 12
    assert near.any(axis=0).all()  # each MAP's colour is drawn (the 3D view rendered)


# -- a city ------------------------------------------------------------------------------------

CITY = ScenarioConfig.preset("city")


@pytest.fixture(scope="module")
def city_sweep(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("view-city") / "sweep"
    run_sweep(CITY, POLICIES, runs=1, steps=4, seed=3, out_dir=out, progress=False, plots=False)
    return out


def _meshes(figure) -> list[dict]:
    return [t for t in figure["data"] if t["type"] == "mesh3d"]


def test_a_page_without_a_city_has_no_buildings(sweep):
    assert _meshes(view.flight_figure(sweep)) == []


def test_city_buildings_are_one_prism_trace_a_panel(city_sweep):
    from mapopt.city import scenario_city

    city = scenario_city(CITY)
    figure = view.flight_figure(city_sweep)
    meshes = _meshes(figure)
    assert [m["scene"] for m in meshes] == ["scene", "scene2"]
    assert [m["showlegend"] for m in meshes] == [True, False]  # one legend key
    assert not any(m in f["data"] for f in figure["frames"] for m in meshes)  # drawn once
    mesh = meshes[0]
    assert mesh["name"] == "buildings" and 0 < mesh["opacity"] < 1
    xyz = np.column_stack([mesh[k] for k in "xyz"])
    corners = sum(len(f) for f in city.footprints_m)
    assert xyz.shape == (2 * corners, 3)  # every corner on the ground and on its roof
    roofs = xyz[xyz[:, 2] > 0]
    assert set(np.round(roofs[:, 2], 2)) == set(np.round(city.heights_m, 2))
    assert np.allclose(roofs[:, :2], np.concatenate(city.footprints_m), atol=0.006)
    ijk = np.column_stack([mesh[k] for k in "ijk"])
    assert ijk.min() == 0 and ijk.max() == len(xyz) - 1
    # per building: 2 triangles a wall, V - 2 for its roof, whose area is the footprint's
    assert len(ijk) == sum(3 * len(f) - 2 for f in city.footprints_m)
    top = ijk[np.all(xyz[ijk, 2] > 0, axis=1)]
    a, b, c = (xyz[top[:, k], :2] for k in range(3))
    (ux, uy), (vx, vy) = (b - a).T, (c - a).T
    area = 0.5 * np.abs(ux * vy - uy * vx).sum()
    assert area == pytest.approx(city.built_up_ratio * CITY.area_size_m**2, rel=1e-3)


@pytest.fixture(scope="module")
def city_loaded(browser, city_sweep):
    tab = browser.new_page(viewport={"width": 1600, "height": 800})
    errors = []
    tab.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    tab.on("pageerror", lambda e: errors.append(str(e)))
    tab.goto(view.flight_page(city_sweep).as_uri(), timeout=180_000)
    tab.wait_for_selector("#flight .main-svg", timeout=60_000)
    yield tab, errors
    tab.close()


def test_browser_city_page_loads_with_its_buildings(city_loaded):
    tab, errors = city_loaded
    assert errors == []
    kinds = tab.evaluate("document.getElementById('flight')._fullData.map(t => t.type)")
    assert kinds.count("mesh3d") == 2  # the buildings of each panel, as plotly drew them
    assert tab.evaluate("document.querySelectorAll('#flight .gl-container canvas').length") > 0
