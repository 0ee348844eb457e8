"""Benchmark of the batch pipeline (issue 7): lots of N serials on ``--cores 2``.

For every lot size N this

1. simulates N serials with the full test programme (2 mounts x 3 setpoints x
   3 cycles, 5 stability launches of which one long, a thermal ramp) with
   :func:`accelcal.simulate.write_lot` -- once, into a pool under the work
   folder (default ``bench-work/``, gitignored), in 2 processes; each lot of
   the benchmark hard-links its serials from the pool;
2. runs the pipeline (``scripts/run_snakemake.py --cores 2``, what ``make batch``
   runs) on a fresh results folder and measures wall time, CPU time of the whole
   process tree, the peak resident set size of the largest single process of the
   tree (``ru_maxrss`` from ``wait4``) and the peak of the tree's summed RSS
   (psutil sampling, 0.1 s); at N <= 200 (``--repeat-max-n``) three times
   (``--repeats``), each into a fresh folder with its own reference render, and
   the run with the median ratio is the row (runs of the same code differ by
   ±0.04 in the ratio on this shared machine, more than a run's fixed cost at
   N = 100);
3. reruns it unchanged (the no-op rerun);
4. appends one serial to lot.yaml and reruns, twice (the second lands in the
   chunk job of the first, so the per-serial stamps are exercised), counting
   the serials whose results were rewritten;
5. measures the **reference render** just before and just after the run, each
   time in a separate warm process: WeasyPrint renders a 3-page A4 HTML
   document with a 40-row table twice and four SVG line plots of 2,000 points
   each; the median of 3 renders (after one warm-up) is taken, and the mean of
   the before and after medians is the reference of that row.

Ratios to the reference render are the figures that count (shared machines are
noisy).  Usage::

    make bench                               # N = 100 200 500
    BENCH_N="20 40" make bench               # quick mode
    .venv/bin/python scripts/benchmark.py --sizes 50 100 --json out.json
"""
from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import json
import math
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

DEFAULT_SIZES = (100, 200, 500)
POOL_PARTS = 2          # simulation processes
SEED = 20261207
LOT_PREFIX = "LBENCH"

TARGETS = {
    "per_serial_over_ref": 0.7,     # per-serial wall <= 0.7 x reference render
    "noop_s": 5.0,                  # no-op rerun of the 500-serial lot
    "scaling": 2.1,                 # T(2N)/T(N)
    "peak_rss_MB": 600.0,           # largest single process, N = 500
    "grouping": 1.15,               # T(20 lots x 3) / T(1 lot x 60)   (issue 12)
    "lotyaml_linear": 1.5,          # slope ratio of T(listed serials): 1 linear, ~2.5 quadratic
}


# --------------------------------------------------------------------------- reference
REF_CSS = ("@page { size: A4; margin: 20mm } body { font-family: sans-serif; font-size: 8pt } "
           "table { border-collapse: collapse; width: 100% } "
           "td, th { border-bottom: 0.4pt solid #bbb; padding: 0.8mm; text-align: left } "
           ".n { text-align: right; font-family: monospace } h1 { break-before: page } "
           ".plots svg { width: 49%; height: auto }")


def _ref_svg(k, n=2000):
    pts = " ".join(f"{20 + 440 * i / (n - 1):.2f},"
                   f"{130 + 90 * math.sin(i / (60 + 7 * k)) * math.cos(i / 400):.2f}"
                   for i in range(n))
    return ('<svg xmlns="http://www.w3.org/2000/svg" width="480" height="260" '
            'viewBox="0 0 480 260"><rect x="20" y="10" width="440" height="240" fill="none" '
            f'stroke="#444"/><polyline points="{pts}" fill="none" stroke="#1f4e79" '
            f'stroke-width="1"/><text x="24" y="24" font-size="10">plot {k + 1}</text></svg>')


def _ref_table(tag, rows=40):
    body = "".join(f"<tr><td>{tag}-{i + 1}</td><td>coefficient {i + 1}</td>"
                   f"<td class=n>{1.234567e-3 * (i + 1):.6e}</td>"
                   f"<td class=n>{2.5e-6 * (i + 1):.2e}</td><td>g</td></tr>" for i in range(rows))
    return ("<table><thead><tr><th>#</th><th>name</th><th>value</th><th>U</th><th>unit</th>"
            f"</tr></thead><tbody>{body}</tbody></table>")


def reference_html():
    """The reference document: 3 A4 pages, a 40-row table twice, 4 plots of 2,000 points."""
    return (f"<html><head><style>{REF_CSS}</style></head><body><h2>Reference document</h2>"
            f"<p>{'Lorem ipsum dolor sit amet. ' * 4}</p>{_ref_table('A')}"
            f"<h1>Second table</h1>{_ref_table('B')}<h1>Plots</h1><div class=plots>"
            + "".join(_ref_svg(k) for k in range(4)) + "</div></body></html>")


def reference_render(repeats=3):
    """Median wall time (s) of ``repeats`` warm renders of the reference document."""
    import io

    import weasyprint
    from weasyprint.text.fonts import FontConfiguration

    html = reference_html()
    fonts = FontConfiguration()

    def once():
        t, c = time.perf_counter(), time.process_time()
        pdf = weasyprint.HTML(string=html).write_pdf(font_config=fonts)
        return time.perf_counter() - t, time.process_time() - c, pdf

    pdf = once()[2]                       # warm-up (fonts, caches)
    runs = [once()[:2] for _ in range(repeats)]
    times = [w for w, _ in runs]
    pages = None
    try:
        from pypdf import PdfReader

        pages = len(PdfReader(io.BytesIO(pdf)).pages)
    except Exception:  # pragma: no cover - pypdf is pinned, but the count is informative only
        pass
    return {"median_s": statistics.median(times), "times_s": times,
            "cpu_median_s": statistics.median(c for _, c in runs), "pages": pages}


def measure_reference():
    """Run :func:`reference_render` in a fresh interpreter (no state shared with us)."""
    out = subprocess.run([sys.executable, __file__, "--reference-only"], capture_output=True,
                         text=True, check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- breakdown
STAGES = (("accelcal.run.serial", "measure", "ingest + solve + T-models + stability"),
          ("accelcal.run.serial", "evaluate", "uncertainty + conformity + provenance"),
          ("accelcal.issuance.report", "certificate_context", "certificate context + plots"),
          ("accelcal.issuance.cert_render", "render_certificate", "Jinja2 HTML"),
          ("accelcal.issuance.cert_render", "html_to_pdf", "WeasyPrint PDF"))


def breakdown(lot_dir, k):
    """CPU seconds per serial of each stage, in one warm process (like a chunk job)."""
    import importlib
    import tempfile

    import yaml

    from accelcal.run import issue_job

    cpu = {}

    def wrap(mod, name):
        f = getattr(mod, name)

        def timed(*args, **kw):
            c = time.process_time()
            try:
                return f(*args, **kw)
            finally:
                cpu[name] = cpu.get(name, 0.0) + time.process_time() - c
        setattr(mod, name, timed)

    for modname, name, _ in STAGES:
        mod = importlib.import_module(modname)
        if hasattr(mod, name):
            wrap(mod, name)
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    cfg.setdefault("register", {})["enabled"] = False
    names = [s["serial"] for s in yaml.safe_load((Path(lot_dir) / "lot.yaml").read_text())
             ["serials"]][:k + 1]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / Path(lot_dir).name
        issue_job.run_chunk(lot_dir, out, names[:1], cfg, Path(tmp) / "warm.json")  # warm-up
        cpu.clear()
        c = time.process_time()
        issue_job.run_chunk(lot_dir, out, names[1:], cfg, Path(tmp) / "st.json")
        total = time.process_time() - c
    n = len(names) - 1
    return {"serials": n, "total_cpu_s": total / n,
            "stages": {name: cpu.get(name, 0.0) / n for _, name, _ in STAGES}}


def measure_breakdown(lot_dir, k, parallel=1):
    """:func:`breakdown` in a fresh interpreter; with ``parallel`` = 2, two at once.

    Two at once is how the batch jobs of a run share the machine's 2 cores: the
    difference to one alone is what the cores' sharing (caches, memory bandwidth,
    SMT siblings) adds to a serial's CPU time in a run.  Returns the mean of the
    processes (``runs``: each one's result).
    """
    cmd = [sys.executable, __file__, "--breakdown-only", str(lot_dir), str(k)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                              cwd=ROOT) for _ in range(parallel)]
    runs = []
    for pr in procs:
        out, _ = pr.communicate()
        if pr.returncode:
            raise SystemExit(f"breakdown failed (exit {pr.returncode})")
        runs.append(json.loads(out.strip().splitlines()[-1]))
    if parallel == 1:
        return runs[0]
    return {"serials": runs[0]["serials"],
            "total_cpu_s": statistics.mean(r["total_cpu_s"] for r in runs),
            "stages": {k: statistics.mean(r["stages"][k] for r in runs) for k in runs[0]["stages"]},
            "runs": runs}


BATCH_DONE = re.compile(r"^batch done: (\d+) serials \((\d+) processed, (\d+) unchanged, "
                        r"(\d+) software faults\) in ([\d.]+) s \(([\d.]+) s CPU\)", re.M)


def batch_accounting(results):
    """What a run's batch jobs report in their logs (``batch_job.run_batch``'s last line).

    Returns ``{"jobs", "processed", "batch_cpu_s"}``: the CPU time spent inside
    ``run_batch`` (all serials, the first one of each job with its imports included),
    summed over the jobs; the rest of a run's CPU time is interpreter start-up of the
    jobs, Snakemake and the issue job (register, summaries, trends).
    """
    jobs = processed = 0
    cpu = 0.0
    for log in sorted((Path(results) / ".accelcal" / "logs").glob("batch*.log")):
        for m in BATCH_DONE.finditer(log.read_text(errors="replace")):
            jobs += 1
            processed += int(m.group(2))
            cpu += float(m.group(6))
    return {"jobs": jobs, "processed": processed, "batch_cpu_s": cpu}


# --------------------------------------------------------------------------- simulation
def _sim_sources_sha():
    h = hashlib.sha256()
    for f in ("simulate.py", "model.py"):
        h.update((ROOT / "scripts" / "accelcal" / f).read_bytes())
    return h.hexdigest()


def _simulate_part(args):
    pool, part, n, seed = args
    from accelcal import simulate

    simulate.write_lot(pool, f"part{part}", n, seed=seed, serial_prefix=f"AL15-{part}")
    return part


def ensure_pool(work, n_needed):
    """Simulated serials for every lot of the benchmark; reused when still valid."""
    import yaml

    pool = work / "pool"
    manifest = pool / "manifest.json"
    per_part = int(math.ceil(n_needed / POOL_PARTS))
    want = {"sources_sha256": _sim_sources_sha(), "per_part": per_part, "seed": SEED}
    if manifest.is_file():
        have = json.loads(manifest.read_text())
        if have.get("sources_sha256") == want["sources_sha256"] and have.get("seed") == SEED \
                and have.get("per_part", 0) >= per_part:
            return pool, have["serials"], 0.0
    if pool.exists():
        shutil.rmtree(pool)
    pool.mkdir(parents=True)
    t = time.perf_counter()
    with ProcessPoolExecutor(POOL_PARTS) as ex:
        list(ex.map(_simulate_part, [(pool, p, per_part, SEED + p) for p in range(POOL_PARTS)]))
    dt = time.perf_counter() - t
    serials = []
    # interleave the parts so every prefix of the list is a mix of both
    parts = [yaml.safe_load((pool / f"part{p}" / "lot.yaml").read_text())["serials"]
             for p in range(POOL_PARTS)]
    for i in range(per_part):
        for p in range(POOL_PARTS):
            s = parts[p][i]
            serials.append({"part": p, "serial": s["serial"],
                            "sense_resistor_ohm": s["sense_resistor_ohm"]})
    manifest.write_text(json.dumps({**want, "serials": serials, "simulate_s": dt}, indent=1))
    return pool, serials, dt


def build_lot(pool, serials, archive, lot):
    """Lot folder of ``serials`` (hard links into the pool) and its lot.yaml."""
    lot_dir = archive / lot
    lot_dir.mkdir(parents=True, exist_ok=True)
    for s in serials:
        dst = lot_dir / s["serial"]
        if dst.exists():
            continue
        src = pool / f"part{s['part']}" / s["serial"]
        shutil.copytree(src, dst, copy_function=os.link)
    write_lot_yaml(lot_dir, lot, serials)
    return lot_dir


def write_lot_yaml(lot_dir, lot, serials):
    from accelcal import simulate

    text = simulate.lot_yaml_text(lot, [(s["serial"], s["sense_resistor_ohm"]) for s in serials],
                                  simulate.DEFAULT_STAND)
    tmp = lot_dir / ".lot.yaml.tmp"
    tmp.write_text(text)
    os.replace(tmp, lot_dir / "lot.yaml")


# --------------------------------------------------------------------------- measuring
def _proc_stat():
    """(busy, steal) CPU seconds of the whole machine since boot (Linux /proc/stat)."""
    try:
        f = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return None
    v = [int(x) / os.sysconf("SC_CLK_TCK") for x in f]
    user, nice, system, idle, iowait, irq, softirq = v[:7]
    steal = v[7] if len(v) > 7 else 0.0
    return user + nice + system + irq + softirq, steal


def run_measured(cmd, cwd, sample_s=0.1):
    """Run ``cmd``; wall, CPU (user+sys of the tree), peak RSS of one process and of the tree.

    Also the CPU time the *other* processes of the machine used meanwhile
    (``others_cpu_s``, from /proc/stat) and the hypervisor's steal time: the
    load a shared machine put on the measurement.
    """
    import psutil

    st0 = _proc_stat()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    peak_tree = [0]
    stop = threading.Event()
    lines = []

    def sampler():
        try:
            root = psutil.Process(proc.pid)
        except psutil.NoSuchProcess:
            return
        while not stop.is_set():
            tot = 0
            try:
                procs = [root] + root.children(recursive=True)
            except psutil.NoSuchProcess:
                break
            for p in procs:
                try:
                    tot += p.memory_info().rss
                except psutil.Error:
                    pass
            peak_tree[0] = max(peak_tree[0], tot)
            stop.wait(sample_s)

    def reader():
        for line in proc.stdout:
            lines.append(line)
            if os.environ.get("BENCH_VERBOSE"):
                sys.stderr.write("    | " + line)

    th = threading.Thread(target=sampler, daemon=True)
    rd = threading.Thread(target=reader, daemon=True)
    th.start()
    rd.start()
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    stop.set()
    th.join()
    rd.join()
    st1 = _proc_stat()
    cpu = ru.ru_utime + ru.ru_stime
    others = steal = None
    if st0 and st1:
        others = max(0.0, (st1[0] - st0[0]) - cpu)
        steal = st1[1] - st0[1]
    return {"wall_s": wall, "cpu_s": cpu, "others_cpu_s": others, "steal_s": steal,
            "peak_rss_MB": ru.ru_maxrss / 1024.0, "peak_tree_rss_MB": peak_tree[0] / 2**20,
            "returncode": proc.returncode, "output": "".join(lines)}


def snakemake_cmd(archive, results, cores):
    # what `make batch` runs (scripts/run_snakemake.py: snakemake, ended at once)
    return [sys.executable, str(ROOT / "scripts" / "run_snakemake.py"), "--cores", str(cores),
            "--quiet", "rules", "--config", f"archive={archive}", f"results={results}"]


def output_mtimes(results, lot):
    d = results / lot
    return {p.parent.name: p.stat().st_mtime_ns for p in d.glob("*/results.json")}


def changed(before, after):
    return sorted(s for s, m in after.items() if before.get(s) != m)


def full_run(n, cmd, results, lot, log, k=None):
    """One full run into a fresh ``results``, the reference render just before and after.

    Returns the run's measurements, the reference (mean of before and after) and
    ``per_serial_over_ref``.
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


def bench_grouping(pool, serials, work, cores, log, lots=20, per_lot=3):
    """T(``lots`` lots of ``per_lot`` serials) / T(1 lot of the same serials) (issue 12)."""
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


def machine_facts():
    model = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import weasyprint

    mem = None
    try:
        import psutil

        mem = round(psutil.virtual_memory().total / 2**30, 1)
    except Exception:
        pass
    return {"date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
            "nproc": os.cpu_count(), "cpu": model, "mem_GiB": mem,
            "python": platform.python_version(), "weasyprint": weasyprint.__version__,
            "load_avg": os.getloadavg(), "platform": platform.platform()}


def table(rows, cores):
    hdr = ("| N | wall s | CPU s | per-serial wall s | reference render s (CPU s) "
           "| **per-serial wall / ref** "
           f"| per-serial CPU / ({cores} x ref CPU) | peak RSS MB, largest process "
           "| peak RSS MB, whole tree | no-op rerun s | +1 serial rerun s (serials reprocessed) "
           "| other processes' CPU during the run, cores |")
    out = [hdr, "|" + "---|" * (hdr.count("|") - 1)]
    for r in rows:
        adds = " / ".join(f"{a['wall_s']:.1f} ({len(a['reprocessed'])})" for a in r["add_one"])
        ref = r["reference"]
        runs = r.get("runs", ())
        each = (" (runs " + " / ".join(f"{x['per_serial_over_ref']:.2f}" for x in runs) + ")"
                if len(runs) > 1 else "")
        out.append(f"| {r['N']} | {r['full']['wall_s']:.1f} | {r['full']['cpu_s']:.1f} | "
                   f"{r['per_serial_wall_s']:.3f} | {ref['median_s']:.3f} "
                   f"({ref['cpu_median_s']:.3f}) | **{r['per_serial_over_ref']:.2f}**{each} | "
                   f"{r['cpu_estimate_over_ref']:.2f} | {r['full']['peak_rss_MB']:.0f} | "
                   f"{r['full']['peak_tree_rss_MB']:.0f} | {r['noop']['wall_s']:.2f} | {adds} | "
                   + ("–" if r["full"]["others_cpu_s"] is None else
                      f"{r['full']['others_cpu_s'] / r['full']['wall_s']:.2f}") + " |")
    return "\n".join(out)


def verdicts(rows):
    """(description, measured, target, ok) for each target of issue 7."""
    out = []
    by = {r["N"]: r for r in rows}
    for r in rows:
        out.append((f"per-serial wall / reference render, N={r['N']}",
                    r["per_serial_over_ref"], TARGETS["per_serial_over_ref"],
                    r["per_serial_over_ref"] <= TARGETS["per_serial_over_ref"]))
    big = max(by)
    out.append((f"no-op rerun, N={big} (s)", by[big]["noop"]["wall_s"], TARGETS["noop_s"],
                by[big]["noop"]["wall_s"] <= TARGETS["noop_s"] and not by[big]["noop_changed"]))
    for r in rows:
        ok = all(len(a["reprocessed"]) == 1 for a in r["add_one"])
        out.append((f"+1 serial reprocesses only that serial, N={r['N']}",
                    max(len(a["reprocessed"]) for a in r["add_one"]), 1, ok))
    for n in sorted(by):
        if 2 * n in by:
            # each wall in units of its own run's reference render: the machine's speed
            # drifts between the runs of the two sizes (as for the per-serial ratio)
            a, b = by[n], by[2 * n]
            q = (b["full"]["wall_s"] / b["reference"]["median_s"]) \
                / (a["full"]["wall_s"] / a["reference"]["median_s"])
            raw = b["full"]["wall_s"] / a["full"]["wall_s"]
            qc = b["full"]["cpu_s"] / a["full"]["cpu_s"]
            out.append((f"T({2 * n})/T({n}), wall in reference renders (raw wall {raw:.2f}, "
                        f"CPU time {qc:.2f})", q, TARGETS["scaling"], q <= TARGETS["scaling"]))
    out.append((f"peak RSS of any one process, N={big} (MB)", by[big]["full"]["peak_rss_MB"],
                TARGETS["peak_rss_MB"], by[big]["full"]["peak_rss_MB"] <= TARGETS["peak_rss_MB"]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    env_n = os.environ.get("BENCH_N", "").split()
    ap.add_argument("--sizes", type=int, nargs="+",
                    default=[int(x) for x in env_n] or list(DEFAULT_SIZES),
                    help="lot sizes N (default: $BENCH_N or 100 200 500)")
    ap.add_argument("--cores", type=int, default=int(os.environ.get("BENCH_CORES", 2)))
    ap.add_argument("--workdir", default=os.environ.get("BENCH_WORK", str(ROOT / "bench-work")))
    ap.add_argument("--json", default=None, help="write all measurements to this file "
                    "(default: WORKDIR/bench.json)")
    ap.add_argument("--repeats", type=int, default=3, metavar="R",
                    help="full runs at each size up to --repeat-max-n; the run with the "
                         "median per-serial ratio is reported and judged")
    ap.add_argument("--repeat-max-n", type=int, default=200, metavar="N",
                    help="largest size run --repeats times (larger sizes: once)")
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
                    help="exit with status 1 when a target does not hold")
    ap.add_argument("--reference-only", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--breakdown-only", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.reference_only:
        print(json.dumps(reference_render()))
        return 0
    if a.breakdown_only:
        print(json.dumps(breakdown(a.breakdown_only[0], int(a.breakdown_only[1]))))
        return 0

    work = Path(a.workdir).resolve()
    work.mkdir(parents=True, exist_ok=True)

    def log(msg):
        print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)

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
        ref = measure_reference()
        bd = measure_breakdown(lot_dir, a.breakdown)
        bd["reference"] = ref
        if a.cores >= 2:
            bd["pair"] = measure_breakdown(lot_dir, a.breakdown, parallel=2)
        log(f"breakdown: {bd['total_cpu_s']:.3f} CPU s per serial in one process"
            + (f", {bd['pair']['total_cpu_s']:.3f} with two at once" if "pair" in bd else "")
            + f"; reference render {ref['cpu_median_s']:.3f} CPU s")
    rows = [bench_size(n, pool, serials, work, a.cores, log,
                       a.repeats if n <= a.repeat_max_n else 1) for n in sizes]
    grouping = bench_grouping(pool, serials, work, a.cores, log, a.grouping) \
        if a.grouping > 0 else None
    lotyaml = bench_lotyaml(pool, serials, work, a.cores, log, sorted(a.lotyaml),
                           repeats=a.lotyaml_repeats) \
        if len(a.lotyaml) >= 2 else None
    facts["load_avg_end"] = os.getloadavg()
    report = {"machine": facts, "cores": a.cores, "simulate_s": sim_s, "rows": rows,
              "targets": TARGETS, "breakdown": bd, "grouping": grouping, "lotyaml": lotyaml}
    vs = verdicts(rows)
    if grouping:
        vs.append((f"T({grouping['lots']} lots x {grouping['per_lot']}) / T(1 lot x "
                   f"{grouping['lots'] * grouping['per_lot']}), wall (CPU ratio "
                   f"{grouping['cpu_ratio']:.2f})", grouping["ratio"], TARGETS["grouping"],
                   grouping["ratio"] <= TARGETS["grouping"]))
    if lotyaml and lotyaml["slope_ratio"] is not None:
        x = [r["listed"] for r in lotyaml["rows"][-3:]]
        vs.append((f"lot.yaml of {x[0]} / {x[1]} / {x[2]} serials: slope ratio of the run's "
                   f"CPU time outside the batch jobs, medians of {lotyaml['repeats']} "
                   f"({lotyaml['per_listed_ms']:.2f} ms per listed serial; batch jobs x"
                   f"{lotyaml['batch_job_ratio']:.2f})", lotyaml["slope_ratio"],
                   TARGETS["lotyaml_linear"],
                   lotyaml["slope_ratio"] <= TARGETS["lotyaml_linear"]))
    Path(a.json or work / "bench.json").write_text(json.dumps(
        {**report, "verdicts": [{"what": w, "measured": m, "target": t, "ok": ok}
                                for w, m, t, ok in vs]}, indent=1))
    print()
    print(f"Machine: {facts['nproc']} x {facts['cpu']}, {facts['mem_GiB']} GiB, "
          f"Python {facts['python']}, WeasyPrint {facts['weasyprint']}, {facts['date']}; "
          f"pipeline run with --cores {a.cores}; load average at start "
          f"{', '.join(f'{x:.2f}' for x in facts['load_avg'])}")
    print()
    print(table(rows, a.cores))
    if bd:
        ref_cpu = bd["reference"]["cpu_median_s"]
        print()
        print(f"Where a serial's time goes (CPU s per serial, one warm process, "
              f"{bd['serials']} serials; reference render {ref_cpu:.3f} CPU s):")
        print()
        print("| stage | CPU s per serial | x reference render |")
        print("|---|---|---|")
        rest = bd["total_cpu_s"]
        for _, name, what in STAGES:
            v = bd["stages"][name]
            rest -= v
            print(f"| {what} (`{name}`) | {v:.3f} | {v / ref_cpu:.2f} |")
        print(f"| rest (file hashing, stamps, writes; register off) | {rest:.3f} | "
              f"{rest / ref_cpu:.2f} |")
        print(f"| **total** | **{bd['total_cpu_s']:.3f}** | **{bd['total_cpu_s'] / ref_cpu:.2f}**"
              " |")
        if "pair" in bd:
            pr = bd["pair"]
            print(f"\nThe same, two processes at once (as the 2 batch jobs of a run): "
                  f"{pr['total_cpu_s']:.3f} CPU s per serial (PDF {pr['stages']['html_to_pdf']:.3f}"
                  f"), x{pr['total_cpu_s'] / bd['total_cpu_s']:.2f} the process alone.")
    print()
    print("Where a run's CPU time goes (CPU s per serial; inside the batch jobs' run_batch, "
          "from their logs, the first serial of each job and its imports included):")
    print()
    print("| N | whole run | inside run_batch | batch jobs | outside (job start-up, Snakemake, "
          "issue, trends) | warm process (breakdown) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        ac, n = r["accounting"], r["N"]
        warm = f"{bd['total_cpu_s']:.3f}" if bd else "–"
        inside = ac["batch_cpu_s"] / ac["processed"] if ac["processed"] else float("nan")
        print(f"| {n} | {r['per_serial_cpu_s']:.3f} | {inside:.3f} | {ac['jobs']} | "
              f"{ac['outside_cpu_s'] / n:.3f} | {warm} |")
    if grouping:
        g = grouping
        print()
        print(f"Grouping into lots (issue 12): {g['lots']} lots x {g['per_lot']} serials vs "
              f"1 lot x {g['lots'] * g['per_lot']}, --cores {a.cores}:")
        print()
        print("| archive | wall s | CPU s | batch jobs |")
        print("|---|---|---|---|")
        for k, label in (("one_lot", f"1 lot x {g['lots'] * g['per_lot']}"),
                         ("many_lots", f"{g['lots']} lots x {g['per_lot']}")):
            print(f"| {label} | {g[k]['wall_s']:.1f} | {g[k]['cpu_s']:.1f} | {g[k]['jobs']} |")
        print(f"\n**T({g['lots']} x {g['per_lot']}) / T(1 x {g['lots'] * g['per_lot']}) = "
              f"{g['ratio']:.2f}** (CPU {g['cpu_ratio']:.2f}; target <= {TARGETS['grouping']})")
    if lotyaml:
        print()
        print(f"lot.yaml size (issue 12): one lot, {lotyaml['with_data']} serials with data, "
              "the rest listed without a data folder:")
        print()
        print("| serials listed | full run s (CPU s) | CPU s outside the batch jobs (min-max) "
              "| no-op rerun s (CPU s) | batch jobs CPU s (from their logs) |")
        print("|---|---|---|---|---|")
        for r in lotyaml["rows"]:
            lo, hi = r["outside_cpu_spread_s"]
            print(f"| {r['listed']} | {r['full']['wall_s']:.1f} ({r['full']['cpu_s']:.1f}) | "
                  f"**{r['outside_cpu_s']:.1f}** ({lo:.1f}-{hi:.1f}) | "
                  f"{r['noop']['wall_s']:.1f} ({r['noop']['cpu_s']:.1f}) | "
                  f"{r['batch_jobs_cpu_s']:.1f} ({r['jobs']} jobs) |")
        print(f"\n(medians of {lotyaml['repeats']} runs per size, the sizes interleaved)")
        sr = lotyaml["slope_ratio"]
        print(f"\nper listed serial: {lotyaml['per_listed_ms']:.2f} CPU ms of the run outside the "
              "batch jobs; slope ratio "
              + ("-" if sr is None else f"{sr:.2f}") + " (1: linear; 2.5: quadratic); "
              f"batch jobs x{lotyaml['batch_job_ratio']:.2f} from the smallest to the largest")
    print()
    for w, m, t, ok in vs:
        print(f"{'PASS' if ok else 'FAIL'}  {w}: {m:.3g} (target <= {t:g})")
    return 0 if all(ok for *_, ok in vs) or not a.strict else 1


if __name__ == "__main__":
    sys.exit(main())
