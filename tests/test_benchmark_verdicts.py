"""scripts/benchmark.py judges its figures as docs/performance.md says (no timing here)."""

from _scripts import load_script


def _row(n, wall, ref, cpu=None):
    return {"N": n, "full": {"wall_s": wall, "cpu_s": cpu or 2 * wall, "peak_rss_MB": 200.0},
            "reference": {"median_s": ref}, "per_serial_over_ref": wall / n / ref,
            "noop": {"wall_s": 1.0}, "noop_changed": [], "add_one": [{"reprocessed": ["x"]}]}


def _scaling(verdicts):
    (v,) = [v for v in verdicts if v[0].startswith("T(200)/T(100)")]
    return v


def test_scaling_is_judged_in_reference_renders_not_raw_walls():
    b = load_script("benchmark")
    # twice the serials, twice the reference-normalised time, on a machine 10 % slower
    name, q, target, ok = _scaling(b.verdicts([_row(100, 25.0, 0.35), _row(200, 55.0, 0.385)]))
    assert abs(q - 2.0) < 1e-12 and ok and target == 2.1
    assert "raw wall 2.20" in name
    # and a real loss of linearity on a steady machine fails
    name, q, target, ok = _scaling(b.verdicts([_row(100, 25.0, 0.35), _row(200, 55.0, 0.35)]))
    assert abs(q - 2.2) < 1e-12 and not ok


def test_per_serial_ratio_and_its_verdict():
    b = load_script("benchmark")
    vs = b.verdicts([_row(100, 24.4, 0.35), _row(200, 49.0, 0.34)])
    per = {v[0]: v for v in vs if v[0].startswith("per-serial")}
    assert per["per-serial wall / reference render, N=100"][3]           # 0.697
    assert not per["per-serial wall / reference render, N=200"][3]       # 0.72
