"""The benchmark's report: markdown tables and the verdict lines (``scripts/benchmark.py``)."""
from __future__ import annotations

from bench_lib import STAGES, TARGETS


def format_verdict(v):
    """One line of the verdict list: PASS / FAIL / NOT MEASURED.

    Parameters
    ----------
    v : tuple
        ``(description, measured, target, ok)`` of :func:`verdicts`.

    Returns
    -------
    str
        ``PASS  …``, ``FAIL  …`` or ``NOT MEASURED  …``.
    """
    what, measured, target, ok = v
    if measured is None:
        return f"NOT MEASURED  {what} (target <= {target:g})"
    return f"{'PASS' if ok else 'FAIL'}  {what}: {measured:.3g} (target <= {target:g})"


def size_table(rows, cores):
    """Markdown table of the full runs, the no-op and the +1 serial reruns per size.

    Parameters
    ----------
    rows : list of dict
        :func:`bench_size` rows.
    cores : int
        ``--cores`` of the runs.

    Returns
    -------
    str
        The markdown table.
    """
    hdr = ("| N | wall s (runs) | CPU s | reference render s | wall / ref | per-serial wall / ref "
           f"| per-serial CPU / ({cores} x ref CPU) | peak RSS MB, largest process "
           "| no-op rerun s | +1 serial rerun s (serials reprocessed) "
           "| other processes' CPU during the run, cores |")
    out = [hdr, "|" + "---|" * (hdr.count("|") - 1)]
    for r in rows:
        adds = " / ".join(f"{a['wall_s']:.1f} ({len(a['reprocessed'])})" for a in r["add_one"])
        runs = " / ".join(f"{x['wall_s']:.1f}" for x in r["runs"])
        ref, f = r["reference"], r["full"]
        others = "–" if f["others_cpu_s"] is None else f"{f['others_cpu_s'] / f['wall_s']:.2f}"
        out.append(f"| {r['N']} | {f['wall_s']:.1f} ({runs}) | {f['cpu_s']:.1f} | "
                   f"{ref['median_s']:.3f} | {f['wall_s'] / ref['median_s']:.1f} | "
                   f"{r['per_serial_over_ref']:.2f} | {r['cpu_estimate_over_ref']:.2f} | "
                   f"{f['peak_rss_MB']:.0f} | {r['noop']['wall_s']:.2f} | {adds} | {others} |")
    return "\n".join(out)


def cost_table(slopes, fixed):
    """Markdown table: marginal cost per pair (N, 2N) and the fixed cost, apart.

    Parameters
    ----------
    slopes : list of dict
        :func:`marginal`.
    fixed : dict or None
        :func:`bench_fixed`.

    Returns
    -------
    str
        The markdown table.
    """
    out = ["| figure | reference renders | s | target |", "|---|---|---|---|"]
    for s in slopes:
        out.append(f"| marginal wall per serial, N = {s['N']} → {s['2N']} (pairs of runs "
                   f"{s['spread'][0]:.2f}–{s['spread'][1]:.2f}) | **{s['slope_over_ref']:.2f}** | "
                   f"{s['slope_s']:.3f} | ≤ {TARGETS['slope_over_ref']} × ref |")
    for s in slopes:
        out.append(f"| fixed cost extrapolated from N = {s['N']} → {s['2N']} | – | "
                   f"{s['intercept_s']:.1f} | – |")
    if fixed:
        out.append(f"| **fixed cost: a one-serial run** (median of {fixed['repeats']}: "
                   + " / ".join(f"{w:.2f}" for w in fixed["walls_s"]) + f" s; "
                   f"{fixed['cpu_s']:.1f} CPU s) | {fixed['over_ref']:.1f} | "
                   f"**{fixed['wall_s']:.2f}** | ≤ {TARGETS['fixed_s']:g} s |")
    return "\n".join(out)


def print_breakdown(bd):
    """Where a serial's CPU time goes in one warm process (``--breakdown``).

    Parameters
    ----------
    bd : dict
        :func:`measure_breakdown` with its ``reference``.
    """
    ref_cpu = bd["reference"]["cpu_median_s"]
    print(f"\nWhere a serial's time goes (CPU s per serial, one warm process, "
          f"{bd['serials']} serials; reference render {ref_cpu:.3f} CPU s):\n")
    print("| stage | CPU s per serial | x reference render |")
    print("|---|---|---|")
    rest = bd["total_cpu_s"]
    for _, name, what in STAGES:
        v = bd["stages"].get(name, 0.0)
        rest -= v
        print(f"| {what} (`{name}`) | {v:.3f} | {v / ref_cpu:.2f} |")
    print(f"| rest (file hashing, stamps, writes; register off) | {rest:.3f} | "
          f"{rest / ref_cpu:.2f} |")
    print(f"| **total** | **{bd['total_cpu_s']:.3f}** | **{bd['total_cpu_s'] / ref_cpu:.2f}** |")
    if "pair" in bd:
        pr = bd["pair"]
        print(f"\nThe same, two processes at once (as the 2 batch jobs of a run): "
              f"{pr['total_cpu_s']:.3f} CPU s per serial, "
              f"x{pr['total_cpu_s'] / bd['total_cpu_s']:.2f} the process alone.")


def print_accounting(rows, bd):
    """Where a run's CPU time goes: inside the batch jobs' run_batch and outside.

    Parameters
    ----------
    rows : list of dict
        :func:`bench_size` rows.
    bd : dict or None
        The breakdown (its warm-process figure), if measured.
    """
    print("\nWhere a run's CPU time goes (CPU s per serial; inside the batch jobs' run_batch, "
          "from their logs, the first serial of each job and its imports included):\n")
    print("| N | whole run | inside run_batch | batch jobs | outside (job start-up, Snakemake, "
          "issue) | warm process (breakdown) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        ac, n = r["accounting"], r["N"]
        warm = f"{bd['total_cpu_s']:.3f}" if bd else "–"
        inside = ac["batch_cpu_s"] / ac["processed"] if ac["processed"] else float("nan")
        print(f"| {n} | {r['per_serial_cpu_s']:.3f} | {inside:.3f} | {ac['jobs']} | "
              f"{ac['outside_cpu_s'] / n:.3f} | {warm} |")


def print_grouping(g, cores):
    """The grouping runs (20 lots of 3 against 1 lot of 60).

    Parameters
    ----------
    g : dict
        :func:`bench_grouping`.
    cores : int
        ``--cores`` of the runs.
    """
    n = g["lots"] * g["per_lot"]
    print(f"\nGrouping into lots: {g['lots']} lots x {g['per_lot']} serials vs 1 lot x {n}, "
          f"--cores {cores}:\n")
    print("| archive | wall s | CPU s | batch jobs |")
    print("|---|---|---|---|")
    for k, label in (("one_lot", f"1 lot x {n}"), ("many_lots", f"{g['lots']} lots x "
                                                                f"{g['per_lot']}")):
        print(f"| {label} | {g[k]['wall_s']:.1f} | {g[k]['cpu_s']:.1f} | {g[k]['jobs']} |")
    print(f"\n**T({g['lots']} x {g['per_lot']}) / T(1 x {n}) = {g['ratio']:.2f}** "
          f"(CPU {g['cpu_ratio']:.2f}; target <= {TARGETS['grouping']})")


def print_lotyaml(ly):
    """The lot.yaml size runs (medians per size).

    Parameters
    ----------
    ly : dict
        :func:`bench_lotyaml`.
    """
    print(f"\nlot.yaml size: one lot, {ly['with_data']} serials with data, the rest listed "
          "without a data folder:\n")
    print("| serials listed | full run s (CPU s) | CPU s outside the batch jobs (min-max) "
          "| no-op rerun s (CPU s) | batch jobs CPU s (from their logs) |")
    print("|---|---|---|---|---|")
    for r in ly["rows"]:
        lo, hi = r["outside_cpu_spread_s"]
        print(f"| {r['listed']} | {r['full']['wall_s']:.1f} ({r['full']['cpu_s']:.1f}) | "
              f"**{r['outside_cpu_s']:.1f}** ({lo:.1f}-{hi:.1f}) | "
              f"{r['noop']['wall_s']:.1f} ({r['noop']['cpu_s']:.1f}) | "
              f"{r['batch_jobs_cpu_s']:.1f} ({r['jobs']} jobs) |")
    sr = ly["slope_ratio"]
    print(f"\n(medians of {ly['repeats']} runs per size, the sizes interleaved) per listed "
          f"serial: {ly['per_listed_ms']:.2f} CPU ms outside the batch jobs; slope ratio "
          + ("-" if sr is None else f"{sr:.2f}") + " (1: linear; 2.5: quadratic)")


def print_report(rep, vs):
    """The whole report on stdout (markdown tables, then the verdicts).

    Parameters
    ----------
    rep : dict
        :func:`run_all`.
    vs : list of tuple
        :func:`verdicts`.
    """
    m, cores = rep["machine"], rep["cores"]
    print(f"\nMachine: {m['nproc']} x {m['cpu']}, {m['mem_GiB']} GiB, Python {m['python']}, "
          f"WeasyPrint {m['weasyprint']}, {m['date']}; pipeline run with --cores {cores}; "
          f"load average at start {', '.join(f'{x:.2f}' for x in m['load_avg'])}, at the end "
          f"{', '.join(f'{x:.2f}' for x in m['load_avg_end'])}\n")
    print(cost_table(rep["slopes"], rep["fixed"]))
    print()
    print(size_table(rep["rows"], cores))
    if rep["breakdown"]:
        print_breakdown(rep["breakdown"])
    if rep["rows"]:
        print_accounting(rep["rows"], rep["breakdown"])
    if rep["grouping"]:
        print_grouping(rep["grouping"], cores)
    if rep["lotyaml"]:
        print_lotyaml(rep["lotyaml"])
    print()
    for v in vs:
        print(format_verdict(v))
