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
from _shared import suite_config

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
    cfg = suite_config()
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


# ----------------------------------------------------------------------------------------
# a 500-serial lot summary, from synthetic serial statuses (in-process: no pipeline run)

BIG_N = 500
BIG_LOT = "LBIG-500"
# codes of pipeline.FLAG_CODES and the copy check, long ones included
MANY_FLAGS = ["temperature_drift", "temperature_model_lack_of_fit",
              "temperature_model_unchecked", "drift_extrapolated", "settling", "identical_data"]


def _big_status(i, rng):
    """Serial i's status: rejected when i % 25 == 7; verdict fail when i % 10 == 3,
    inconclusive when i % 10 == 5, partial when i % 50 == 9, else pass; flags: all six
    codes when i % 16 == 2, two when i % 4 == 1, else none."""
    serial = f"AL15-{10000 + i}"
    if i % 25 == 7:
        return {"serial": serial, "status": "rejected", "reasons": [
            {"file": f"{serial}/mountOA/T+20/cycle1.csv", "line": 12,
             "message": "column 'I_mA': 'abc' is not a number"}]}
    verdict = ("fail" if i % 10 == 3 else "inconclusive" if i % 10 == 5
               else "partial" if i % 50 == 9 else "pass")
    flags = MANY_FLAGS if i % 16 == 2 else MANY_FLAGS[:2] if i % 4 == 1 else []
    key = {"K1": 1.30 + 0.02 * rng.standard_normal(), "k0": 2.5e-3 + 3e-4 * rng.standard_normal(),
           "k2": 1e-5 * rng.standard_normal(), "k3": 1e-6 * rng.standard_normal(),
           "deltaO": 1e-4 * rng.standard_normal(), "deltaP": 1e-4 * rng.standard_normal(),
           "betaT1": 450 + 20 * rng.standard_normal(), "betaT2": 440 + 20 * rng.standard_normal(),
           "lambdaT1": 2e-6 * rng.standard_normal(), "lambdaT2": 2e-6 * rng.standard_normal(),
           "k0L": 8e-6 * (1 + 0.2 * rng.random()), "k1": 12 + rng.random()}
    unc = {k: {"U": abs(v) * 2e-3 + 1e-9, "k": 2.0, "coverage_interval": None}
           for k, v in key.items()}
    for k in ("k0L", "k1"):         # chi-square intervals, U null (as results.json)
        unc[k] = {"U": None, "k": None, "coverage_interval": [0.8 * key[k], 1.4 * key[k]]}
    if i == 0:  # hand-rounded below (GUM 7.2.6: U to 2 digits, the value to match)
        key.update(K1=1.300123456, k0=0.00251234, betaT1=451.234, k1=12.3456)
        unc["K1"]["U"], unc["k0"]["U"], unc["betaT1"]["U"] = 0.000262, 0.0000123, 12.3
        unc["k1"]["coverage_interval"] = [9.87, 17.2]
    return {"serial": serial, "status": "accepted", "certificate_id":
            f"CAL/{BIG_LOT}/{serial}/R1", "revision": 1, "verdict": verdict, "flags": flags,
            "key": key, "key_uncertainty": unc}


def big_lot_expected():
    """Counts the synthetic lot is built with (by construction, not from the page)."""
    idx = range(BIG_N)
    acc = [i for i in idx if i % 25 != 7]
    return {"rejected": BIG_N - len(acc),
            "fail": sum(1 for i in acc if i % 10 == 3),
            "settling": sum(1 for i in acc if i % 16 == 2),
            "temperature_drift": sum(1 for i in acc if i % 16 == 2 or i % 4 == 1),
            "no_flag": sum(1 for i in acc if not (i % 16 == 2 or i % 4 == 1))
            + (BIG_N - len(acc))}


@pytest.fixture(scope="module")
def big_summary(tmp_path_factory):
    """lot-summary.html of a 500-serial lot written by issue_job.write_lot_summary."""
    base = tmp_path_factory.mktemp("big")
    cfg = suite_config()
    rng = np.random.default_rng(500)
    statuses = [_big_status(i, rng) for i in range(BIG_N)]
    meta = {"lot": BIG_LOT, "product": "AL-15", "test_date": "2026-12-01",
            "operator": "test", "stand": {"id": "STAND-1"},
            "serials": [{"serial": s["serial"], "sense_resistor_ohm": 1000.0}
                        for s in statuses]}
    out = base / BIG_LOT
    issue_job.write_lot_summary(base / "archive" / BIG_LOT, out, meta,
                             {s["serial"]: s for s in statuses}, [], cfg)
    return {"root": base, "page": out / "lot-summary.html",
            "serials": [s["serial"] for s in statuses]}


@pytest.fixture(scope="module")
def big_page(browser, big_summary):
    """The 500-serial page loaded once per width (a load is most of these tests' time):
    ``big_page(width)`` -> (page, record).  Tests that sort or filter put it back."""
    pages = {}

    def get(width):
        if width not in pages:
            pages[width] = open_page(browser, big_summary["page"], width, big_summary["root"])
        return pages[width]
    yield get
    for page, _ in pages.values():
        page.close()


def _visible_serials(page):
    return page.eval_on_selector_all(
        "#serials tbody tr:not([hidden]) td.serial", "els => els.map(e => e.textContent)")


@pytest.mark.parametrize("width", WIDTHS)
def test_big_lot_summary_reads_at_width(big_page, big_summary, artifacts, width):
    root = big_summary["root"]
    page, rec = big_page(width)
    page.screenshot(path=str(artifacts / f"big-lot-summary-{width}px.png"))
    assert rec["errors"] == [] and outside(rec["requests"], root) == []
    sw, vw = page.evaluate("[document.documentElement.scrollWidth, window.innerWidth]")
    assert sw <= vw, (sw, vw)                      # the table scrolls in its own box
    assert _visible_serials(page) == big_summary["serials"]
    # serial names, statuses and verdicts each on one line (never broken letter-wise)
    lines = page.evaluate("""[...document.querySelectorAll(
        '#serials td.serial, #serials td.st')].filter(td => td.textContent).map(td => {
          const r = document.createRange(); r.selectNodeContents(td);
          return new Set([...r.getClientRects()].map(x => Math.round(x.top))).size; })""")
    assert len(lines) == BIG_N + 2 * (BIG_N - big_lot_expected()["rejected"]) + \
        big_lot_expected()["rejected"] and set(lines) == {1}, sorted(set(lines))
    box = page.locator(".scroll.tall")
    # the table is wider than its box at both widths, so the box scrolls sideways ...
    sw_box, cw_box = box.evaluate("b => [b.scrollWidth, b.clientWidth]")
    assert sw_box > cw_box
    before = page.evaluate("""() => { const r = document.querySelector(
        '#serials tbody tr:nth-child(40)'); return [r.cells[0], r.cells[6]].map(
        c => c.getBoundingClientRect().left); }""")
    box.evaluate("b => { b.scrollIntoView({block: 'start'}); b.scrollLeft = b.scrollWidth; "
                 "b.scrollTop = 1500; }")
    page.wait_for_timeout(50)
    page.screenshot(path=str(artifacts / f"big-lot-summary-{width}px-scrolled.png"))
    state = page.evaluate("""() => {
        const box = document.querySelector('.scroll.tall').getBoundingClientRect();
        const head = document.querySelector('#serials thead th.serial')
            .getBoundingClientRect();
        const r = document.querySelector('#serials tbody tr:nth-child(40)');
        const y = (Math.max(box.top, 0) + Math.min(box.bottom, innerHeight)) / 2;
        const td = x => { const e = document.elementFromPoint(x, y);
                          return e && e.closest('td'); };
        const atLeft = td(box.left + 5), atMiddle = td(box.left + box.width / 2);
        return {box: [box.left, box.top], head: [head.left, head.top],
                left: [r.cells[0], r.cells[6]].map(c => c.getBoundingClientRect().left),
                hit: [atLeft.className, atMiddle.className],
                same: atLeft.parentElement === atMiddle.parentElement,
                text: atLeft.textContent}; }""")
    # ... the serial column stays at the box's left edge, on top of the scrolled cells,
    assert abs(state["left"][0] - state["box"][0]) <= 2, state
    assert state["left"][1] < before[1] - 100, (before, state)
    assert state["hit"] == ["serial", "num"] and state["same"], state
    assert big_summary["serials"].index(state["text"]) > 10, state    # scrolled down
    # ... and so does the heading row while the rows scroll under it
    assert abs(state["head"][1] - state["box"][1]) <= 2 and \
        abs(state["head"][0] - state["box"][0]) <= 2, state


@pytest.mark.parametrize("width", WIDTHS)
def test_big_lot_flags_wrap_as_whole_codes(big_page, width):
    page, _ = big_page(width)
    codes = page.evaluate("""[...document.querySelectorAll('#serials td.flags')]
        .filter(td => td.querySelector('code')).map(td => ({
          lines: new Set([...td.querySelectorAll('code')].map(
              c => Math.round(c.getBoundingClientRect().top))).size,
          parts: [...td.querySelectorAll('code')].map(c => c.getClientRects().length),
          text: [...td.querySelectorAll('code')].map(c => c.textContent)}))""")
    assert len(codes) == 480 - big_lot_expected()["no_flag"] + 20
    six = [c for c in codes if len(c["text"]) == 6]
    assert six and all(c["text"] == MANY_FLAGS for c in six)
    for c in codes:
        assert set(c["parts"]) == {1}, c            # no code broken across lines
    # the six-code cells do wrap, between codes: more than one line, at most one a code
    assert all(1 < c["lines"] <= 6 for c in six), [c["lines"] for c in six][:5]
    # every code is at least as wide as its text set on one line
    narrow = page.evaluate("""[...document.querySelectorAll('#serials code.flag')]
        .filter(c => c.scrollWidth > c.clientWidth + 1).length""")
    assert narrow == 0


def test_big_lot_values_rounded_as_on_the_certificate(big_page):
    page, _ = big_page(1280)
    heads = page.eval_on_selector_all("#serials thead th",
                                      "els => els.map(e => e.firstChild.textContent)")
    first = page.eval_on_selector_all("#serials tbody tr:first-child td",
                                      "els => els.map(e => e.textContent.trim())")
    cell = dict(zip(heads, first))
    assert cell["serial"] == "AL15-10000"
    assert cell["K1"] == "1.30012 ± 0.00026"
    assert cell["k0"] == "0.002512 ± 0.000012"
    assert cell["betaT1"] == "451 ± 12"
    assert cell["k1"] == "12.3 [9.9 … 17.2]"        # chi-square interval, U null
    # a rejected serial has no value cells
    rej = page.eval_on_selector("#serials tbody tr[data-verdict=rejected]", "r => "
                                "[...r.querySelectorAll('td.num')].map(e => e.textContent)")
    assert rej and set(rej) == {""}


def _column(page, name):
    idx = page.eval_on_selector_all("#serials thead th", "els => els.map(e => "
                                    "e.firstChild.textContent)").index(name)
    return idx, page.eval_on_selector_all(
        f"#serials tbody tr:not([hidden]) td:nth-child({idx + 1})",
        "els => els.map(e => e.getAttribute('data-v') ?? e.textContent)")


def test_big_lot_columns_sort(big_page, big_summary):
    page, _ = big_page(1280)
    idx, _ = _column(page, "K1")
    page.locator("#serials thead th").nth(idx).click()
    vals = [float(v) for v in _column(page, "K1")[1] if v != ""]
    assert len(vals) == BIG_N - big_lot_expected()["rejected"]
    assert vals == sorted(vals) and vals[0] < vals[-1]
    # the rejected serials' empty cells go last
    assert _column(page, "K1")[1][-big_lot_expected()["rejected"]:] == \
        [""] * big_lot_expected()["rejected"]
    page.locator("#serials thead th").nth(idx).click()       # again: descending
    vals = [float(v) for v in _column(page, "K1")[1] if v != ""]
    assert vals == sorted(vals, reverse=True)
    assert page.get_attribute(f"#serials thead th:nth-child({idx + 1})",
                              "aria-sort") == "descending"
    page.locator("#serials thead th").nth(0).click()         # serial: back to lot order
    assert _visible_serials(page) == big_summary["serials"]


def test_big_lot_filter_by_verdict_and_flag(big_page, big_summary):
    exp = big_lot_expected()
    page, _ = big_page(800)
    page.select_option("#f-verdict", "fail")
    rows = page.eval_on_selector_all("#serials tbody tr:not([hidden])",
                                     "els => els.map(e => e.cells[3].textContent)")
    assert len(rows) == exp["fail"] and set(rows) == {"fail"}
    assert page.inner_text("#f-count") == f"{exp['fail']} of {BIG_N} serials shown"
    page.select_option("#f-verdict", "rejected")
    assert len(_visible_serials(page)) == exp["rejected"]
    page.select_option("#f-verdict", "")
    page.select_option("#f-flag", "settling")
    flags = page.eval_on_selector_all("#serials tbody tr:not([hidden])",
                                      "els => els.map(e => e.dataset.flags)")
    assert len(flags) == exp["settling"] and all("settling" in f.split() for f in flags)
    page.select_option("#f-flag", "temperature_drift")
    assert len(_visible_serials(page)) == exp["temperature_drift"]
    page.select_option("#f-flag", "(none)")
    assert len(_visible_serials(page)) == exp["no_flag"]
    page.select_option("#f-verdict", "fail")                  # both filters at once
    both = page.eval_on_selector_all("#serials tbody tr:not([hidden])",
                                     "els => [els.length, els.map(e => e.dataset.flags)]")
    assert both[0] == sum(1 for i in range(BIG_N) if i % 25 != 7 and i % 10 == 3
                          and not (i % 16 == 2 or i % 4 == 1))
    assert set(both[1]) == {""}
    page.select_option("#f-verdict", "")
    page.select_option("#f-flag", "")
    assert _visible_serials(page) == big_summary["serials"]
