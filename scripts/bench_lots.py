"""The lot-layout parts of the benchmark (issue 12): grouping into lots, lot.yaml size.

Used by ``scripts/benchmark.py``; the measuring primitives are ``bench_lib``'s.
"""
from __future__ import annotations

import shutil
import statistics

from bench_lib import LOT_PREFIX, ROOT, build_lot, run_measured, snakemake_cmd


def bench_grouping(pool, serials, work, cores, log, lots=20, per_lot=3):
    """T(``lots`` lots of ``per_lot`` serials) / T(1 lot of the same serials) (issue 12).

    Parameters
    ----------
    pool : Path
        The simulated pool (:func:`ensure_pool`).
    serials : list of dict
        The pool's serials (``part``, ``serial``, ``sense_resistor_ohm``), in order.
    work : Path
        The benchmark's work folder.
    cores : int
        ``--cores`` of the pipeline runs.
    log : callable
        ``log(message)``: progress on stderr.
    lots : int
        Lots of the many-lots archive.
    per_lot : int
        Serials a lot.

    Returns
    -------
    dict
        ``one_lot``, ``many_lots`` (:func:`run_measured` each, with ``jobs``), ``ratio``
        (wall), ``cpu_ratio``, ``lots``, ``per_lot``.
    """
    n = lots * per_lot
    out = {}
    for kind in ("one_lot", "many_lots"):
        base = work / f"grouping-{kind}"
        if base.exists():
            shutil.rmtree(base)
        archive, results = base / "archive", base / "results"
        if kind == "one_lot":
            build_lot(pool, serials[:n], archive, f"{LOT_PREFIX}-G1")
        else:
            for k in range(lots):
                build_lot(pool, serials[k * per_lot:(k + 1) * per_lot], archive,
                          f"{LOT_PREFIX}-G{k + 1:02d}")
        r = run_measured(snakemake_cmd(archive, results, cores), ROOT)
        if r["returncode"] != 0:
            raise SystemExit(f"pipeline failed ({kind}):\n{r['output'][-4000:]}")
        r["n_results"] = len(list(results.glob("*/*/results.json")))
        r["jobs"] = r["output"].count("Rule: calibrate_batch")
        r.pop("output")
        out[kind] = r
        log(f"grouping: {kind}: {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU, "
            f"{r['jobs']} batch jobs, {r['n_results']} results.json")
    out["ratio"] = out["many_lots"]["wall_s"] / out["one_lot"]["wall_s"]
    out["cpu_ratio"] = out["many_lots"]["cpu_s"] / out["one_lot"]["cpu_s"]
    out["lots"], out["per_lot"] = lots, per_lot
    return out


def bench_lotyaml(pool, serials, work, cores, log, sizes=(1000, 5000, 10000), with_data=4,
                  repeats=3):
    """A lot.yaml listing N serials of which ``with_data`` have data folders (issue 12).

    The others are rejected from lot.yaml alone ("no data folder"), so the
    run's work is the same; what grows with N is reading and checking lot.yaml
    (once per run) and the lot's summary.  Measured: the full run, the no-op
    rerun (DAG only), and the batch jobs' own time from their logs.

    The growth being judged (≈ 0.4 CPU ms per listed serial: ≈ 4 s at 10,000) is
    small against a run's fixed ≈ 9 CPU s, whose noise on a shared VM is ±1 s: one
    run per size made the slope ratio swing 0.8-1.6 for the same code.  So every
    size is run ``repeats`` times, the sizes interleaved (1,000, 5,000, 10,000,
    1,000, ...: a slow minute of the machine spreads over all sizes), and the
    figure judged is the **median** per size of the run's CPU time **outside the
    batch jobs** (their CPU time, from their logs, is the same work of 4 serials
    at every size and only adds noise; it is reported on its own).

    Parameters
    ----------
    pool : Path
        The simulated pool (:func:`ensure_pool`).
    serials : list of dict
        The pool's serials (``part``, ``serial``, ``sense_resistor_ohm``), in order.
    work : Path
        The benchmark's work folder.
    cores : int
        ``--cores`` of the pipeline runs.
    log : callable
        ``log(message)``: progress on stderr.
    sizes : sequence of int
        Serials listed.
    with_data : int
        Of which with data folders.
    repeats : int
        Runs per size.

    Returns
    -------
    dict
        ``rows`` (medians per size), ``per_listed_ms``, ``slope_ratio``, ``batch_job_ratio``.
    """
    from accelcal import simulate

    out = {"with_data": with_data, "repeats": repeats, "rows": []}
    runs = {n: [] for n in sizes}
    for rep in range(repeats):
        for n in sizes:
            base = work / f"lotyaml-{n}"
            if base.exists():
                shutil.rmtree(base)
            archive, results = base / "archive", base / "results"
            lot_dir = build_lot(pool, serials[:with_data], archive, f"{LOT_PREFIX}-Y")
            names = [(s["serial"], s["sense_resistor_ohm"]) for s in serials[:with_data]]
            names += [(f"AL15-X{i:06d}", 1000.0) for i in range(n - with_data)]
            (lot_dir / "lot.yaml").write_text(simulate.lot_yaml_text(
                f"{LOT_PREFIX}-Y", names, simulate.DEFAULT_STAND))
            cmd = snakemake_cmd(archive, results, cores)
            full = run_measured(cmd, ROOT)
            if full["returncode"] != 0:
                raise SystemExit(f"pipeline failed (lot.yaml {n}):\n{full['output'][-4000:]}")
            noop = run_measured(cmd, ROOT)
            jobs = []
            for lg in sorted((results / ".accelcal" / "logs").glob("batch*.log")):
                for line in lg.read_text().splitlines():
                    if line.startswith("batch done:"):   # "... in 2.6 s (2.3 s CPU)": CPU s
                        jobs.append(float(line.split(" in ")[1].split("(")[1].split()[0]))
            for r in (full, noop):
                r.pop("output")
            runs[n].append({"full": full, "noop": noop, "batch_job_s": jobs,
                            "outside_cpu_s": full["cpu_s"] - sum(jobs)})
            log(f"lot.yaml of {n} serials ({with_data} with data), run {rep + 1}/{repeats}: "
                f"{full['wall_s']:.1f} s ({full['cpu_s']:.1f} CPU s, of which outside the "
                f"batch jobs {full['cpu_s'] - sum(jobs):.1f}), no-op {noop['wall_s']:.1f} s")
    return _lotyaml_summary(out, runs, sizes)


def _lotyaml_summary(out, runs, sizes):
    """Medians per size of :func:`bench_lotyaml`'s runs, the cost per listed serial and
    the slope ratio (into ``out``, returned)."""
    def med(rs, f):
        return statistics.median(f(r) for r in rs)

    for n in sizes:
        rs = runs[n]
        out["rows"].append({
            "listed": n, "runs": rs,
            "full": {"wall_s": med(rs, lambda r: r["full"]["wall_s"]),
                     "cpu_s": med(rs, lambda r: r["full"]["cpu_s"])},
            "noop": {"wall_s": med(rs, lambda r: r["noop"]["wall_s"]),
                     "cpu_s": med(rs, lambda r: r["noop"]["cpu_s"])},
            "batch_jobs_cpu_s": med(rs, lambda r: sum(r["batch_job_s"])),
            "jobs": max(len(r["batch_job_s"]) for r in rs),
            "outside_cpu_s": med(rs, lambda r: r["outside_cpu_s"]),
            "outside_cpu_spread_s": (min(r["outside_cpu_s"] for r in rs),
                                     max(r["outside_cpu_s"] for r in rs))})
    rows = out["rows"]
    a, b = rows[0], rows[-1]
    # cost of a listed serial: the growth of the run (outside the batch jobs) per serial listed
    out["per_listed_ms"] = 1e3 * (b["outside_cpu_s"] - a["outside_cpu_s"]) / (
        b["listed"] - a["listed"])
    # linearity: slope of the upper interval over slope of the lower one (1 for O(N); a cost
    # growing as N^2 gives (N3 + N2) / (N2 + N1), 2.5 for 1,000 / 5,000 / 10,000)
    out["slope_ratio"] = None
    if len(rows) >= 3:
        x1, x2, x3 = (r["listed"] for r in rows[-3:])
        t1, t2, t3 = (r["outside_cpu_s"] for r in rows[-3:])
        out["slope_ratio"] = ((t3 - t2) / (x3 - x2)) / max(1e-9, (t2 - t1) / (x2 - x1))
    out["batch_job_ratio"] = b["batch_jobs_cpu_s"] / max(1e-9, a["batch_jobs_cpu_s"])
    return out
