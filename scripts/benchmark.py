"""Benchmark of the batch pipeline on ``--cores 2``: what a serial costs, what a run costs.

A run's wall time is T(N) ≈ F + s·N: a fixed cost F (Snakemake's start, the batch jobs'
interpreters, imports and cold first serials, the issue job, the exit) and a marginal
cost s per serial.  The two are measured and judged apart (issue 26, item 4):

* **marginal cost** s: the slope between N and 2N serials, (T(2N) − T(N)) / N, each
  wall time in units of the *reference render* measured just before and after its own
  run (a shared machine's speed drifts between runs; the ratio holds).  At sizes up to
  ``--repeat-max-n`` every size is run ``--repeats`` times, each into a fresh results
  folder with its own reference, and the slope is taken between the medians; the
  spread of the slopes of every pair of runs is printed beside it.  Target: s ≤ 0.6 ×
  the reference render.
* **fixed cost** F: the wall time of a run of one serial (``--fixed R`` runs, the
  median).  Target: ≤ 8 s.
* the **no-op rerun** of the largest lot (target ≤ 5 s, defined at 500 serials), and
  that appending one serial reprocesses exactly that serial;
* **grouping**: the same 60 serials as 20 lots of 3 and as 1 lot of 60,
  T(20 × 3) / T(1 × 60) ≤ 1.15;
* the peak RSS of the largest process at the largest N (≤ 600 MB), and a lot.yaml of
  1,000 / 5,000 / 10,000 listed serials costing O(N) (slope ratio ≤ 1.5).

The reference render: WeasyPrint renders a 3-page A4 document (two 40-row tables, four
2,000-point SVG plots) in a fresh warm process, median of 3 (``bench_lib``).  Serials
come from the simulator (the full test programme), simulated once into a pool under the
work folder and hard-linked into each lot.  Usage::

    make bench                               # N = 125 250 500 (about 15 min on 2 cores)
    BENCH_N="20 40" make bench               # quick mode
    .venv/bin/python scripts/benchmark.py --sizes 50 100 --json out.json --strict
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))   # bench_lib beside this file

from bench_lib import (  # noqa: E402
    LOT_PREFIX,
    POOL_PARTS,
    ROOT,
    TARGETS,
    batch_accounting,
    build_lot,
    changed,
    ensure_pool,
    machine_facts,
    measure_breakdown,
    measure_reference,
    output_mtimes,
    run_measured,
    snakemake_cmd,
)
from bench_lots import bench_grouping, bench_lotyaml  # noqa: E402
from bench_report import print_report  # noqa: E402

DEFAULT_SIZES = (125, 250, 500)


# --------------------------------------------------------------------------- the runs
def full_run(n, cmd, results, lot, log, k=None):
    """One full run into a fresh ``results``, the reference render just before and after.

    Returns the run's measurements, the reference (mean of before and after) and
    ``per_serial_over_ref``.

    Parameters
    ----------
    n : int
        Serials in the lot.
    cmd : list of str
        The pipeline's command line (:func:`snakemake_cmd`).
    results : Path
        Results folder (removed first).
    lot : str
        Lot id.
    log : callable
        ``log(message)``: progress on stderr.
    k : int, optional
        Run number, for the log.

    Returns
    -------
    dict
        ``full`` (:func:`run_measured`: wall s, CPU s, peak RSS MB ...), ``reference``
        (``median_s``, ``cpu_median_s``: mean of before and after, s), ``results`` (number of
        results.json), ``accounting`` (:func:`batch_accounting`) and ``per_serial_over_ref``.
    """
    if results.exists():
        shutil.rmtree(results)
    tag = f"N={n}" + (f" run {k}" if k else "")
    ref = measure_reference()
    log(f"{tag}: reference render {ref['median_s']:.3f} s ({ref['pages']} pages); "
        "running the pipeline ...")
    full = run_measured(cmd, ROOT)
    if full["returncode"] != 0:
        raise SystemExit(f"pipeline failed at N={n}:\n{full['output'][-4000:]}")
    # the load of a shared machine drifts: the reference is the mean of before and after
    after_ref = measure_reference()
    ref = {"median_s": (ref["median_s"] + after_ref["median_s"]) / 2,
           "cpu_median_s": (ref["cpu_median_s"] + after_ref["cpu_median_s"]) / 2,
           "pages": ref["pages"], "before": ref, "after": after_ref}
    full.pop("output")                   # only needed when the run fails (above)
    ratio = full["wall_s"] / n / ref["median_s"]
    log(f"{tag}: {full['wall_s']:.1f} s wall, {full['cpu_s']:.1f} s CPU; reference after "
        f"the run {after_ref['median_s']:.3f} s; per-serial wall / ref {ratio:.3f}")
    return {"full": full, "reference": ref, "results": len(output_mtimes(results, lot)),
            "accounting": batch_accounting(results),   # before a rerun rewrites the logs
            "per_serial_over_ref": ratio}


def bench_size(n, pool, serials, work, cores, log, repeats=1):
    """Full run(s), no-op rerun and +1 serial twice at lot size ``n``.

    With ``repeats`` > 1 the full run is made that many times, each into a fresh
    results folder with its own reference render: the row's figures are those of the
    run with the median ratio (on a shared machine, runs of the same code differ by
    ±0.04 in the ratio; the no-op and +1 reruns follow the last run).

    Parameters
    ----------
    n : int
        Lot size.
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
    repeats : int
        Full runs at this size.

    Returns
    -------
    dict
        The row: ``N``, ``runs`` (each ``wall_s``, ``cpu_s``, ``reference_s``), the median
        run's ``full`` and ``reference``, ``noop``, ``noop_changed``, ``add_one`` (each with
        ``reprocessed``), ``accounting``, per-serial figures.
    """
    lot = f"{LOT_PREFIX}-{n:04d}"
    base = work / f"N{n:04d}"
    if base.exists():
        shutil.rmtree(base)
    archive, results = base / "archive", base / "results"
    build_lot(pool, serials[:n], archive, lot)
    cmd = snakemake_cmd(archive, results, cores)
    runs = [full_run(n, cmd, results, lot, log, k if repeats > 1 else None)
            for k in range(1, repeats + 1)]
    # the median; of an even number of runs the higher of the two middle ones
    med = sorted(runs, key=lambda r: r["per_serial_over_ref"])[len(runs) // 2]
    full, ref, acct, n_ok = med["full"], med["reference"], med["accounting"], med["results"]
    done = output_mtimes(results, lot)
    ratios = ", ".join(f"{r['per_serial_over_ref']:.3f}" for r in runs)
    log(f"N={n}: {n_ok} results.json"
        + (f"; ratios {ratios}, median {med['per_serial_over_ref']:.3f}" if repeats > 1 else "")
        + "; no-op rerun ...")
    noop = run_measured(cmd, ROOT)
    after = output_mtimes(results, lot)
    noop_changed = changed(done, after)
    adds = []
    for k in (1, 2):  # append one serial, twice
        before = after
        build_lot(pool, serials[:n + k], archive, lot)
        add = run_measured(cmd, ROOT)
        after = output_mtimes(results, lot)
        add["reprocessed"] = changed(before, after)
        add.pop("output")
        adds.append(add)
        log(f"N={n}: +1 serial ({n + k}) rerun {add['wall_s']:.1f} s, reprocessed "
            f"{len(add['reprocessed'])}: {', '.join(add['reprocessed'])}")
    noop.pop("output")
    acct["outside_cpu_s"] = full["cpu_s"] - acct["batch_cpu_s"]
    row = {"N": n, "n_results": n_ok, "reference": ref, "full": full, "noop": noop,
           "noop_changed": noop_changed, "add_one": adds, "accounting": acct,
           "per_serial_wall_s": full["wall_s"] / n,
           "runs": [{"wall_s": r["full"]["wall_s"], "cpu_s": r["full"]["cpu_s"],
                     "reference_s": r["reference"]["median_s"],
                     "per_serial_over_ref": r["per_serial_over_ref"]} for r in runs]}
    row["per_serial_over_ref"] = row["per_serial_wall_s"] / ref["median_s"]
    # load-robust companion: CPU per serial spread over the cores, over the reference's CPU
    row["per_serial_cpu_s"] = full["cpu_s"] / n
    row["cpu_estimate_over_ref"] = row["per_serial_cpu_s"] / cores / ref["cpu_median_s"]
    return row


def bench_fixed(pool, serials, work, cores, log, repeats=3):
    """The fixed cost of a run: ``repeats`` full runs of a one-serial lot, the median wall.

    Each run goes into a fresh results folder (:func:`full_run`, with its own
    reference render), so every run pays the whole start-up: Snakemake, the batch
    job's interpreter, imports and cold first serial, the issue job, the exit.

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
    repeats : int
        One-serial runs.

    Returns
    -------
    dict
        ``wall_s`` (median, s), ``walls_s``, ``cpu_s``, ``reference_s``, ``over_ref``,
        ``results`` (results.json of the least successful run), ``repeats``.
    """
    lot = f"{LOT_PREFIX}-F"
    base = work / "fixed"
    if base.exists():
        shutil.rmtree(base)
    archive, results = base / "archive", base / "results"
    build_lot(pool, serials[:1], archive, lot)
    cmd = snakemake_cmd(archive, results, cores)
    runs = [full_run(1, cmd, results, lot, log, k) for k in range(1, repeats + 1)]
    walls = [r["full"]["wall_s"] for r in runs]
    out = {"repeats": repeats, "wall_s": statistics.median(walls), "walls_s": walls,
           "cpu_s": statistics.median(r["full"]["cpu_s"] for r in runs),
           "reference_s": statistics.median(r["reference"]["median_s"] for r in runs),
           "results": min(r["results"] for r in runs)}
    out["over_ref"] = out["wall_s"] / out["reference_s"]
    log(f"fixed cost: one-serial runs {', '.join(f'{w:.2f}' for w in walls)} s, median "
        f"{out['wall_s']:.2f} s ({out['over_ref']:.1f} reference renders)")
    return out


# --------------------------------------------------------------------------- the figures
def marginal(rows):
    """The marginal cost of a serial between each N and 2N of ``rows``.

    Parameters
    ----------
    rows : list of dict
        :func:`bench_size` rows: ``N`` and ``runs`` (each ``wall_s`` and
        ``reference_s``, the run's reference render, s).

    Returns
    -------
    list of dict
        Per pair (N, 2N): ``slope_over_ref`` — (median T(2N)/ref − median T(N)/ref) / N,
        reference renders of wall time per added serial; ``slope_s`` — the same in
        seconds at the pair's mean reference; ``spread`` — (min, max) of the slope over
        every pair of single runs; ``intercept_s`` — T(N) − N·slope_s, the fixed cost
        the pair extrapolates to (s; compare with the measured one).
    """
    by = {r["N"]: r for r in rows}
    out = []
    for n in sorted(by):
        if 2 * n not in by:
            continue
        ta = [x["wall_s"] / x["reference_s"] for x in by[n]["runs"]]
        tb = [x["wall_s"] / x["reference_s"] for x in by[2 * n]["runs"]]
        slope = (statistics.median(tb) - statistics.median(ta)) / n
        pairs = [(y - x) / n for x in ta for y in tb]
        ref = statistics.mean(x["reference_s"] for x in by[n]["runs"] + by[2 * n]["runs"])
        out.append({"N": n, "2N": 2 * n, "slope_over_ref": slope, "slope_s": slope * ref,
                    "spread": (min(pairs), max(pairs)), "reference_s": ref,
                    "intercept_s": (statistics.median(ta) - n * slope) * ref})
    return out


def verdicts(rows, slopes, fixed=None, grouping=None, lotyaml=None):
    """(description, measured, target, ok) for every target; a target that could not be
    measured is listed with ``measured`` None and ``ok`` False (never a silent pass).

    Parameters
    ----------
    rows : list of dict
        :func:`bench_size` rows (``N``, ``noop``, ``noop_changed``, ``add_one``, ``full``).
    slopes : list of dict
        :func:`marginal` of the rows.
    fixed, grouping, lotyaml : dict or None
        :func:`bench_fixed`, :func:`bench_grouping`, :func:`bench_lotyaml`; None when
        skipped.

    Returns
    -------
    list of tuple
        ``(description, measured, target, ok)``; ``measured`` None when not measured.
    """
    t = TARGETS
    out = [(f"marginal wall per serial N={s['N']} -> {s['2N']} / reference render "
            f"({s['slope_s']:.3f} s; pairs of runs {s['spread'][0]:.2f}..{s['spread'][1]:.2f})",
            s["slope_over_ref"], t["slope_over_ref"], s["slope_over_ref"] <= t["slope_over_ref"])
           for s in slopes]
    if not slopes:
        out.append(("marginal wall per serial: no N and 2N among the sizes", None,
                    t["slope_over_ref"], False))
    out.append(("fixed cost: wall of a one-serial run (s)", None, t["fixed_s"], False)
               if not fixed else
               (f"fixed cost: wall of a one-serial run, median of {fixed['repeats']} (s)",
                fixed["wall_s"], t["fixed_s"], fixed["wall_s"] <= t["fixed_s"]
                and fixed["results"] == 1))
    if rows:
        big = max(rows, key=lambda r: r["N"])
        note = "" if big["N"] >= t["noop_at_n"] else f" (target defined at {t['noop_at_n']})"
        out.append((f"no-op rerun, N={big['N']}{note} (s)", big["noop"]["wall_s"], t["noop_s"],
                    big["noop"]["wall_s"] <= t["noop_s"] and not big["noop_changed"]))
        for r in rows:
            out.append((f"+1 serial reprocesses only that serial, N={r['N']}",
                        max(len(a["reprocessed"]) for a in r["add_one"]), 1,
                        all(len(a["reprocessed"]) == 1 for a in r["add_one"])))
        out.append((f"peak RSS of any one process, N={big['N']} (MB)",
                    big["full"]["peak_rss_MB"], t["peak_rss_MB"],
                    big["full"]["peak_rss_MB"] <= t["peak_rss_MB"]))
    if grouping:
        g = grouping
        out.append((f"T({g['lots']} lots x {g['per_lot']}) / T(1 lot x {g['lots'] * g['per_lot']})"
                    f", wall (CPU ratio {g['cpu_ratio']:.2f})", g["ratio"], t["grouping"],
                    g["ratio"] <= t["grouping"]))
    else:
        out.append(("T(20 lots x 3) / T(1 lot x 60)", None, t["grouping"], False))
    if lotyaml and lotyaml["slope_ratio"] is not None:
        x = [r["listed"] for r in lotyaml["rows"][-3:]]
        out.append((f"lot.yaml of {x[0]} / {x[1]} / {x[2]} serials: slope ratio of the CPU "
                    f"time outside the batch jobs, medians of {lotyaml['repeats']} "
                    f"({lotyaml['per_listed_ms']:.2f} ms per listed serial)",
                    lotyaml["slope_ratio"], t["lotyaml_linear"],
                    lotyaml["slope_ratio"] <= t["lotyaml_linear"]))
    return out


# --------------------------------------------------------------------------- main
def parse_args(argv):
    """The command line (``$BENCH_N`` gives the default sizes).

    Parameters
    ----------
    argv : list of str or None
        Arguments (None: ``sys.argv[1:]``).

    Returns
    -------
    argparse.Namespace
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    env_n = os.environ.get("BENCH_N", "").split()
    ap.add_argument("--sizes", type=int, nargs="+",
                    default=[int(x) for x in env_n] or list(DEFAULT_SIZES),
                    help="lot sizes N; the slope is judged between each N and 2N "
                         "(default: $BENCH_N or 125 250 500)")
    ap.add_argument("--cores", type=int, default=int(os.environ.get("BENCH_CORES", 2)))
    ap.add_argument("--workdir", default=os.environ.get("BENCH_WORK", str(ROOT / "bench-work")))
    ap.add_argument("--json", default=None, help="write all measurements to this file "
                    "(default: WORKDIR/bench.json)")
    ap.add_argument("--repeats", type=int, default=3, metavar="R",
                    help="full runs at each size up to --repeat-max-n (slope between medians)")
    ap.add_argument("--repeat-max-n", type=int, default=250, metavar="N",
                    help="largest size run --repeats times (larger sizes: once)")
    ap.add_argument("--fixed", type=int, default=3, metavar="R",
                    help="runs of a one-serial lot for the fixed cost (0: skip)")
    ap.add_argument("--breakdown", type=int, default=4, metavar="K",
                    help="serials timed stage by stage in one process (0: skip)")
    ap.add_argument("--grouping", type=int, default=20, metavar="LOTS",
                    help="lots of 3 serials against one lot of the same serials (0: skip)")
    ap.add_argument("--lotyaml", type=int, nargs="*", default=[1000, 5000, 10000], metavar="N",
                    help="lot.yaml sizes (serials listed, 4 with data; 3 sizes test "
                         "linearity); none: skip")
    ap.add_argument("--lotyaml-repeats", type=int, default=3, metavar="R",
                    help="runs per lot.yaml size, interleaved; the medians are judged")
    ap.add_argument("--strict", action="store_true",
                    help="exit with status 1 when a target does not hold or was not measured")
    return ap.parse_args(argv)


def run_all(a, work, log):
    """Every measurement the arguments ask for; the report dict (without verdicts).

    Parameters
    ----------
    a : argparse.Namespace
        :func:`parse_args`.
    work : Path
        The benchmark's work folder.
    log : callable
        ``log(message)``: progress on stderr.

    Returns
    -------
    dict
        ``machine``, ``cores``, ``rows``, ``slopes``, ``fixed``, ``breakdown``, ``grouping``,
        ``lotyaml``, ``targets``, ``simulate_s``.
    """
    facts = machine_facts()
    log(f"{facts['nproc']} CPUs ({facts['cpu']}), load {facts['load_avg']}; sizes {a.sizes}")
    sizes = sorted(set(a.sizes))
    need = max(max(sizes) + 2, 3 * a.grouping, 4 if a.lotyaml else 0)
    pool, serials, sim_s = ensure_pool(work, need)
    log(f"simulated pool of {len(serials)} serials "
        + (f"in {sim_s:.1f} s ({POOL_PARTS} processes)" if sim_s else "(reused)"))
    bd = None
    if a.breakdown > 0:
        lot_dir = build_lot(pool, serials[:a.breakdown + 1], work / "breakdown" / "archive",
                            f"{LOT_PREFIX}-BD")
        bd = measure_breakdown(lot_dir, a.breakdown)
        bd["reference"] = measure_reference()
        if a.cores >= 2:
            bd["pair"] = measure_breakdown(lot_dir, a.breakdown, parallel=2)
        log(f"breakdown: {bd['total_cpu_s']:.3f} CPU s per serial in one process")
    fixed = bench_fixed(pool, serials, work, a.cores, log, a.fixed) if a.fixed > 0 else None
    rows = [bench_size(n, pool, serials, work, a.cores, log,
                       a.repeats if n <= a.repeat_max_n else 1) for n in sizes]
    grouping = bench_grouping(pool, serials, work, a.cores, log, a.grouping) \
        if a.grouping > 0 else None
    lotyaml = bench_lotyaml(pool, serials, work, a.cores, log, sorted(a.lotyaml),
                            repeats=a.lotyaml_repeats) if len(a.lotyaml) >= 2 else None
    facts["load_avg_end"] = os.getloadavg()
    return {"machine": facts, "cores": a.cores, "simulate_s": sim_s, "rows": rows,
            "slopes": marginal(rows), "fixed": fixed, "targets": TARGETS, "breakdown": bd,
            "grouping": grouping, "lotyaml": lotyaml}


def main(argv=None):
    """Run the benchmark, write ``bench.json``, print the report and the verdicts.

    Parameters
    ----------
    argv : list of str or None
        Arguments (None: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 1 under ``--strict`` when a target is not met or not measured.
    """
    a = parse_args(argv)
    work = Path(a.workdir).resolve()
    work.mkdir(parents=True, exist_ok=True)

    def log(msg):
        print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)

    rep = run_all(a, work, log)
    vs = verdicts(rep["rows"], rep["slopes"], rep["fixed"], rep["grouping"], rep["lotyaml"])
    Path(a.json or work / "bench.json").write_text(json.dumps(
        {**rep, "verdicts": [{"what": w, "measured": m, "target": t, "ok": ok}
                             for w, m, t, ok in vs]}, indent=1))
    print_report(rep, vs)
    return 0 if all(ok for *_, ok in vs) or not a.strict else 1


if __name__ == "__main__":
    sys.exit(main())
