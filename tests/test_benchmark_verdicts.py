"""scripts/benchmark.py computes and judges its figures as docs/performance.md says.

No timing here: rows are built from a known cost model T(N) = F + s·N (in reference
renders), and the benchmark must give back s and F, and judge them against the targets.
"""
import pytest
from _scripts import load_script


@pytest.fixture(scope="module")
def b():
    return load_script("benchmark")


@pytest.fixture(scope="module")
def report(b):
    return load_script("bench_report")     # importable once benchmark put scripts/ on the path


def _row(n, walls, refs, noop=1.0, reprocessed=1, rss=200.0):
    """A bench_size row whose runs took ``walls`` s with reference renders ``refs`` s."""
    runs = [{"wall_s": w, "cpu_s": 2 * w, "reference_s": r, "per_serial_over_ref": w / n / r}
            for w, r in zip(walls, refs)]
    mid = sorted(runs, key=lambda x: x["per_serial_over_ref"])[len(runs) // 2]
    return {"N": n, "runs": runs, "full": {"wall_s": mid["wall_s"], "cpu_s": mid["cpu_s"],
                                           "peak_rss_MB": rss},
            "reference": {"median_s": mid["reference_s"]}, "noop": {"wall_s": noop},
            "noop_changed": [], "add_one": [{"reprocessed": ["x"] * reprocessed}] * 2}


def _model(n, fixed_ref, slope_ref, ref_s):
    """Wall s of a run of n serials: fixed + slope·n reference renders of ref_s s each."""
    return (fixed_ref + slope_ref * n) * ref_s


def _fixed(wall, results=1):
    return {"repeats": 3, "wall_s": wall, "walls_s": [wall] * 3, "results": results,
            "cpu_s": 2 * wall, "over_ref": wall / 0.35}


def _grouping(ratio):
    return {"lots": 20, "per_lot": 3, "ratio": ratio, "cpu_ratio": ratio}


def _by(vs, start):
    (v,) = [v for v in vs if v[0].startswith(start)]
    return v


def test_slope_and_intercept_recovered_from_a_linear_cost(b):
    # 10 reference renders fixed, 0.55 per serial; the machine 10 % slower at 2N: the
    # slope is taken in reference renders of each run, so the slowdown does not count
    rows = [_row(100, [_model(100, 10, 0.55, 0.35)] * 3, [0.35] * 3),
            _row(200, [_model(200, 10, 0.55, 0.385)] * 3, [0.385] * 3)]
    (s,) = b.marginal(rows)
    assert (s["N"], s["2N"]) == (100, 200)
    assert s["slope_over_ref"] == pytest.approx(0.55, rel=1e-12)
    assert s["spread"] == pytest.approx((0.55, 0.55), rel=1e-12)
    ref = (0.35 + 0.385) / 2
    assert s["slope_s"] == pytest.approx(0.55 * ref, rel=1e-12)
    assert s["intercept_s"] == pytest.approx(10 * ref, rel=1e-12)
    # raw walls would have read a slope of (55 + 77 - 22.5 - 19.25) / 100 s: not judged
    assert (rows[1]["runs"][0]["wall_s"] - rows[0]["runs"][0]["wall_s"]) / 100 / 0.35 > 0.6


def test_slope_between_medians_and_the_spread_of_single_runs(b):
    # three runs per size, one of them slow (a busy minute): medians 30 and 90 ref
    rows = [_row(50, [30 * 0.4, 31 * 0.4, 45 * 0.4], [0.4] * 3),
            _row(100, [60 * 0.4, 59 * 0.4, 62 * 0.4], [0.4] * 3)]
    (s,) = b.marginal(rows)
    assert s["slope_over_ref"] == pytest.approx((60 - 31) / 50, rel=1e-12)
    assert s["spread"] == pytest.approx(((59 - 45) / 50, (62 - 30) / 50), rel=1e-12)


def test_only_n_and_2n_pairs_give_slopes(b):
    rows = [_row(n, [n * 0.2] * 1, [0.35]) for n in (125, 250, 400, 500)]
    assert [(s["N"], s["2N"]) for s in b.marginal(rows)] == [(125, 250), (250, 500)]
    assert b.marginal([_row(20, [5.0], [0.35]), _row(30, [7.0], [0.35])]) == []


def test_slope_verdict_at_and_around_the_target(b):
    for slope, ok in ((0.59, True), (0.6, True), (0.61, False)):
        rows = [_row(20, [_model(20, 8, slope, 0.5)], [0.5]),      # 0.5: exact in binary
                _row(40, [_model(40, 8, slope, 0.5)], [0.5])]
        vs = b.verdicts(rows, b.marginal(rows), _fixed(5.0), _grouping(1.0))
        v = _by(vs, "marginal wall per serial N=20 -> 40")
        assert v[1] == pytest.approx(slope) and v[2] == 0.6 and v[3] is ok, (slope, v)


def test_fixed_cost_judged_in_seconds(b):
    rows = [_row(20, [8.0], [0.35]), _row(40, [12.0], [0.35])]
    sl = b.marginal(rows)
    assert _by(b.verdicts(rows, sl, _fixed(7.9), _grouping(1.0)), "fixed cost")[3]
    assert not _by(b.verdicts(rows, sl, _fixed(8.1), _grouping(1.0)), "fixed cost")[3]
    # a one-serial run that certified nothing is no measurement of the fixed cost
    assert not _by(b.verdicts(rows, sl, _fixed(3.0, results=0), _grouping(1.0)),
                   "fixed cost")[3]


def test_grouping_and_noop_verdicts(b):
    rows = [_row(250, [60.0], [0.35]), _row(500, [115.0], [0.35], noop=4.9)]
    vs = b.verdicts(rows, b.marginal(rows), _fixed(5.0), _grouping(1.15))
    assert _by(vs, "T(20 lots x 3)")[3] and _by(vs, "no-op rerun, N=500")[3]
    vs = b.verdicts(rows, b.marginal(rows), _fixed(5.0), _grouping(1.16))
    assert not _by(vs, "T(20 lots x 3)")[3]
    rows[1]["noop"]["wall_s"] = 5.1
    assert not _by(b.verdicts(rows, b.marginal(rows), _fixed(5.0), _grouping(1.0)),
                   "no-op rerun")[3]
    # a no-op rerun that rewrote an output fails however fast it was
    rows[1]["noop"]["wall_s"], rows[1]["noop_changed"] = 1.0, ["AL15-1"]
    assert not _by(b.verdicts(rows, b.marginal(rows), _fixed(5.0), _grouping(1.0)),
                   "no-op rerun")[3]


def test_noop_below_500_serials_says_where_the_target_is_defined(b):
    rows = [_row(20, [8.0], [0.35]), _row(40, [12.0], [0.35], noop=1.2)]
    v = _by(b.verdicts(rows, b.marginal(rows), _fixed(5.0), _grouping(1.0)), "no-op rerun")
    assert v[0] == "no-op rerun, N=40 (target defined at 500) (s)" and v[3]


def test_plus_one_serial_must_reprocess_exactly_one(b):
    rows = [_row(20, [8.0], [0.35], reprocessed=2), _row(40, [12.0], [0.35])]
    vs = b.verdicts(rows, b.marginal(rows), _fixed(5.0), _grouping(1.0))
    assert not _by(vs, "+1 serial reprocesses only that serial, N=20")[3]
    assert _by(vs, "+1 serial reprocesses only that serial, N=40")[3]


def test_what_was_not_measured_fails_and_says_so(b, report):
    rows = [_row(20, [8.0], [0.35]), _row(30, [10.0], [0.35])]      # no N, 2N pair
    vs = b.verdicts(rows, b.marginal(rows), None, None)
    missing = [v for v in vs if v[1] is None]
    assert {v[0].split(":")[0].split(" (")[0] for v in missing} == {
        "marginal wall per serial", "fixed cost", "T(20 lots x 3) / T(1 lot x 60)"}
    assert all(v[3] is False for v in missing)
    assert all(report.format_verdict(v).startswith("NOT MEASURED") for v in missing)
    assert report.format_verdict(("x", 0.5, 0.6, True)) == "PASS  x: 0.5 (target <= 0.6)"
    assert report.format_verdict(("x", 0.7, 0.6, False)).startswith("FAIL")
