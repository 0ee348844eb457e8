"""lot-summary.html and trends.html in a real headless Chromium (Debian's, driven by Playwright).

No browser download: Playwright drives /usr/bin/chromium (scripts/install-system-deps.sh
installs it; .ci/run runs that before `make test`).  Under CI=true a missing browser
fails these tests; elsewhere they are skipped with the reason.

Screenshots go to $AL15_ARTIFACTS (when set) or the test's tmp folder; the path is
printed (pytest -s) and every test reports where.
"""
import csv
import os
import re
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np
import pytest
import yaml

from accelcal import simulate
from accelcal.issuance import trends
from accelcal.run import issue_job
from accelcal.run.job_files import atomic_write

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--no-first-run", "--disable-sync"]
WIDTHS = (1280, 800)
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}


def _browser_missing():
    if not Path(CHROMIUM).exists():
        return f"{CHROMIUM} not installed (bash scripts/install-system-deps.sh)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright (requirements.txt) not installed"
    return None


@pytest.fixture(scope="module")
def browser():
    why = _browser_missing()
    if why:
        if os.environ.get("CI") == "true":
            pytest.fail(f"browser tests cannot run under CI: {why}")
        pytest.skip(f"SKIPPED browser tests: {why}")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    d = Path(os.environ["AL15_ARTIFACTS"]) if os.environ.get("AL15_ARTIFACTS") \
        else tmp_path_factory.mktemp("screenshots")
    d.mkdir(parents=True, exist_ok=True)
    print(f"\nbrowser screenshots: {d}")
    return d


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A results root: one real lot (3 serials listed, one without data: rejected) and
    eleven more lots' summaries, one with K1 10 % high; trends written."""
    base = tmp_path_factory.mktemp("pages")
    arch, res = base / "archive", base / "results"
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    simulate.write_lot(arch, "LP-00", n_serials=2, seed=51, stand=FAST_STAND)
    y = arch / "LP-00" / "lot.yaml"
    y.write_text(y.read_text().replace("serials:", "serials:\n  - {serial: AL15-00777, "
                                       "sense_resistor_ohm: 1000.0}", 1))
    meta = yaml.safe_load(y.read_text())
    serials = [s["serial"] for s in meta["serials"]]
    out = res / "LP-00"
    issue_job.run_chunk(arch / "LP-00", out, serials, cfg, out / ".chunks" / "chunk0.json")
    issue_job.lot_summary(arch / "LP-00", out, [out / ".chunks" / "chunk0.json"], cfg)
    rng = np.random.default_rng(5)
    lots, dates = ["LP-00"], {"LP-00": str(meta["test_date"])}
    for i in range(1, 12):
        lot = f"LP-{i:02d}"
        p = res / lot / "lot-summary.csv"
        p.parent.mkdir(parents=True)
        f = 1.1 if i == 9 else 1.0
        with p.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["serial", "status", "verdict", "K1_mA_per_g", "k0_g",
                        "betaT1_ppm_per_degC", "k0L_g"])
            for j in range(12):
                w.writerow([f"AL15-{i:02d}{j:03d}", "accepted", "pass",
                            repr(float(rng.normal(1.30, 0.02)) * f),
                            repr(float(rng.normal(2.5e-3, 3e-4))),
                            repr(float(rng.normal(450, 20))),
                            repr(float(abs(rng.normal(8e-6, 2e-6))))])
        lots.append(lot)
        dates[lot] = f"2026-12-{i + 1:02d}"
    trends.write_trends([res / lot / "lot-summary.csv" for lot in lots], dates,
                        res / "trends.csv", res / "trends.html",
                        lab=cfg["laboratory"], write=atomic_write)
    return {"root": res, "serials": serials, "lots": lots}


def open_page(browser, path, width, root):
    """Load ``path`` at ``width``; every request, console error and page error recorded.

    Anything that is not a file: URL is aborted (and recorded), so nothing leaves the
    machine whatever the page asks for.
    """
    page = browser.new_page(viewport={"width": width, "height": 900})
    rec = {"requests": [], "errors": []}
    page.on("request", lambda r: rec["requests"].append(r.url))
    page.on("console", lambda m: rec["errors"].append(f"console {m.type}: {m.text}")
            if m.type in ("error", "warning") else None)
    page.on("pageerror", lambda e: rec["errors"].append(f"page error: {e}"))
    page.on("requestfailed", lambda r: rec["errors"].append(f"request failed: {r.url}"))
    page.route(re.compile(r"^(?!file:).*"), lambda route: route.abort())
    page.goto(Path(path).as_uri(), wait_until="load")
    page.wait_for_timeout(100)
    return page, rec


def outside(urls, root):
    """Requested URLs that are not files inside ``root``."""
    bad = []
    for u in urls:
        p = urlparse(u)
        if p.scheme != "file" or Path(root).resolve() not in Path(unquote(p.path)).resolve() \
                .parents:
            bad.append(u)
    return bad


PAGES = ("LP-00/lot-summary.html", "trends.html")


@pytest.mark.parametrize("width", WIDTHS)
@pytest.mark.parametrize("name", PAGES)
def test_page_renders_offline_and_fits(browser, results, artifacts, name, width):
    root = results["root"]
    page, rec = open_page(browser, root / name, width, root)
    try:
        shot = artifacts / f"{name.replace('/', '_')}-{width}px.png"
        page.screenshot(path=str(shot), full_page=True)
        assert shot.stat().st_size > 10_000
        assert rec["errors"] == []
        assert rec["requests"], "the page itself is a request"
        assert outside(rec["requests"], root) == []
        # no horizontal overflow of the page: wide tables scroll inside their box
        sw, vw = page.evaluate("[document.documentElement.scrollWidth, window.innerWidth]")
        assert sw <= vw, (sw, vw)
        # every plot fits the width and is big enough to read
        boxes = page.evaluate("""[...document.querySelectorAll('svg')].map(s => {
            const r = s.getBoundingClientRect(); return [r.left, r.right, r.width]; })""")
        assert boxes
        for left, right, w in boxes:
            assert left >= 0 and right <= vw + 0.5 and w >= 300, (left, right, w)
        smallest = page.evaluate("""Math.min(...[...document.querySelectorAll('svg text')]
            .map(t => t.getBoundingClientRect().height).filter(h => h > 0))""")
        assert smallest >= 8, smallest          # px on screen: tick labels stay legible
    finally:
        page.close()


def test_every_serial_of_the_lot_is_shown(browser, results):
    page, _ = open_page(browser, results["root"] / "LP-00" / "lot-summary.html", 800,
                        results["root"])
    try:
        cells = page.eval_on_selector_all("#serials tr td:first-child",
                                          "els => els.map(e => e.innerText.trim())")
        assert [c.replace("\n", "") for c in cells] == results["serials"]   # 3, in order
        body = page.inner_text("body")
        assert "AL15-00777" in body and "rejected" in body
    finally:
        page.close()


def test_every_lot_is_shown_and_the_shifted_one_flagged(browser, results):
    page, _ = open_page(browser, results["root"] / "trends.html", 1280, results["root"])
    try:
        lots = page.eval_on_selector_all("#lots tr td:first-child",
                                         "els => els.map(e => e.innerText.trim())")
        assert lots == results["lots"]
        alarms = page.inner_text("#alarms")
        assert "LP-09" in alarms and "WE1 on K1_mean_mA_per_g" in alarms
        # the flagged point is marked on the K1 mean chart
        marks = page.eval_on_selector_all("#chart-K1_mean_mA_per_g text.rule",
                                          "els => els.map(e => e.textContent)")
        assert marks == ["WE1"]
    finally:
        page.close()


@pytest.mark.parametrize("name", PAGES)
def test_plots_have_axes_with_units_and_legends(browser, results, name):
    page, _ = open_page(browser, results["root"] / name, 1280, results["root"])
    try:
        svgs = page.eval_on_selector_all("svg", "els => els.map(s => [...s.querySelectorAll("
                                         "'text')].map(t => t.textContent))")
        assert len(svgs) >= 4
        unit = re.compile(r",\s*(mA/g|mg|g|ppm/°C|ppm/degC)$")
        for texts in svgs:
            assert any(unit.search(t) for t in texts), texts          # y or x axis unit
            assert any(t in ("lot value", "2 serials") or t.endswith("serials")
                       for t in texts), texts                          # a legend entry
    finally:
        page.close()


def test_control_an_external_fetch_is_caught(browser, results, tmp_path):
    """The recording is not blind: a page asking for a network image and a file outside
    the results folder is caught on both counts (the network request is aborted)."""
    root = results["root"]
    bad = root / "LP-00" / "bad.html"
    bad.write_text('<!DOCTYPE html><html><body><img src="http://127.0.0.1:9/x.png">'
                   f'<img src="{(tmp_path / "outside.png").as_uri()}"></body></html>')
    try:
        page, rec = open_page(browser, bad, 800, root)
        page.close()
        assert any(u.startswith("http://127.0.0.1:9/") for u in outside(rec["requests"], root))
        assert any("outside.png" in u for u in outside(rec["requests"], root))
        assert rec["errors"]                    # the aborted / missing images are reported
    finally:
        bad.unlink()


def test_screenshots_are_in_the_artifact_folder(artifacts):
    shots = sorted(p.name for p in artifacts.glob("*.png"))
    if not shots:
        pytest.skip("run with the page tests")
    assert len(shots) >= len(PAGES) * len(WIDTHS), shots
    print("screenshots:", ", ".join(shots))
