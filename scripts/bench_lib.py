"""Measuring primitives of the benchmark (``scripts/benchmark.py``).

The reference render, the simulated pool of serials and the lots built from it, a
measured pipeline run (wall, CPU of the process tree, peak RSS, the other processes'
load), the stage-by-stage breakdown of a warm process, and the facts of the machine.
Run as ``python scripts/bench_lib.py --reference-only`` (or ``--breakdown-only LOT K``)
it prints one JSON line: that is how the benchmark measures in a fresh interpreter.
"""
from __future__ import annotations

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
POOL_PARTS = 2          # simulation processes
SEED = 20261207
LOT_PREFIX = "LBENCH"

#: the targets (docs/performance.md, "The benchmark"; 2 cores)
TARGETS = {
    "slope_over_ref": 0.6,          # marginal wall per serial <= 0.6 x reference render
    "fixed_s": 8.0,                 # a run of one serial, wall s
    "noop_s": 5.0,                  # no-op rerun of the 500-serial lot
    "noop_at_n": 500,               # ... the size that target is defined at
    "peak_rss_MB": 600.0,           # largest single process, largest N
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
    """The reference document: 3 A4 pages, a 40-row table twice, 4 plots of 2,000 points.

    Returns
    -------
    str
        The HTML of the reference document.
    """
    return (f"<html><head><style>{REF_CSS}</style></head><body><h2>Reference document</h2>"
            f"<p>{'Lorem ipsum dolor sit amet. ' * 4}</p>{_ref_table('A')}"
            f"<h1>Second table</h1>{_ref_table('B')}<h1>Plots</h1><div class=plots>"
            + "".join(_ref_svg(k) for k in range(4)) + "</div></body></html>")


def reference_render(repeats=3):
    """Median wall time (s) of ``repeats`` warm renders of the reference document.

    Parameters
    ----------
    repeats : int
        Timed renders after one warm-up.

    Returns
    -------
    dict
        ``median_s``, ``times_s``, ``cpu_median_s`` (s) and ``pages``.
    """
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
    """Run :func:`reference_render` in a fresh interpreter (no state shared with us).

    Returns
    -------
    dict
        :func:`reference_render`'s result.
    """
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
    """CPU seconds per serial of each stage, in one warm process (like a chunk job).

    Parameters
    ----------
    lot_dir : str or Path
        A lot of at least ``k + 1`` serials.
    k : int
        Serials timed (after one warm-up serial).

    Returns
    -------
    dict
        ``serials``, ``total_cpu_s`` and ``stages`` ({stage: CPU s per serial}).
    """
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

    Parameters
    ----------
    lot_dir : str or Path
        As :func:`breakdown`.
    k : int
        As :func:`breakdown`.
    parallel : int
        Processes at once (1 or 2).

    Returns
    -------
    dict
        :func:`breakdown`'s result (the mean of the processes; ``runs``: each one's).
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

    Parameters
    ----------
    results : Path
        A run's results root.

    Returns
    -------
    dict
        ``jobs``, ``processed`` and ``batch_cpu_s`` (s).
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
    """sha256 of the simulator and the package modules it imports (the pool's validity).

    Found by importing it (not by file names), so it holds whatever the package's layout.
    """
    import accelcal.simulate  # noqa: F401  (the import fills sys.modules)

    h = hashlib.sha256()
    files = sorted({Path(m.__file__) for name, m in list(sys.modules.items())
                    if (name == "accelcal" or name.startswith("accelcal."))
                    and getattr(m, "__file__", None)})
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def _simulate_part(args):
    pool, part, n, seed = args
    from accelcal import simulate

    simulate.write_lot(pool, f"part{part}", n, seed=seed, serial_prefix=f"AL15-{part}")
    return part


def ensure_pool(work, n_needed):
    """Simulated serials for every lot of the benchmark; reused when still valid.

    Parameters
    ----------
    work : Path
        The benchmark's work folder.
    n_needed : int
        Serials the benchmark needs.

    Returns
    -------
    tuple
        ``(pool, serials, simulate_s)``: the pool folder, its serials (interleaved parts)
        and the seconds spent simulating (0 when reused).
    """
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
    """Lot folder of ``serials`` (hard links into the pool) and its lot.yaml.

    Parameters
    ----------
    pool : Path
        The simulated pool (:func:`ensure_pool`).
    serials : list of dict
        The lot's serials (pool entries).
    archive : Path
        Archive root.
    lot : str
        Lot id (and folder name).

    Returns
    -------
    Path
        The lot folder.
    """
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
    """Write ``lot_dir/lot.yaml`` listing ``serials`` (atomically).

    Parameters
    ----------
    lot_dir : Path
        Lot folder.
    lot : str
        Lot id.
    serials : list of dict
        Pool entries (``serial``, ``sense_resistor_ohm``).
    """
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

    Parameters
    ----------
    cmd : list of str
        Command line.
    cwd : Path
        Its working folder.
    sample_s : float
        RSS sampling period, s.

    Returns
    -------
    dict
        ``wall_s``, ``cpu_s``, ``others_cpu_s``, ``steal_s`` (s), ``peak_rss_MB``,
        ``peak_tree_rss_MB``, ``returncode``, ``output``.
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
    """The pipeline's command line (what ``make batch`` runs).

    Parameters
    ----------
    archive : Path
        Archive root.
    results : Path
        Results root.
    cores : int
        ``--cores``.

    Returns
    -------
    list of str
    """
    return [sys.executable, str(ROOT / "scripts" / "run_snakemake.py"), "--cores", str(cores),
            "--quiet", "rules", "--config", f"archive={archive}", f"results={results}"]


def output_mtimes(results, lot):
    """Modification times of a lot's results.json files.

    Parameters
    ----------
    results : Path
        Results root.
    lot : str
        Lot folder.

    Returns
    -------
    dict
        {serial: st_mtime_ns}.
    """
    d = results / lot
    return {p.parent.name: p.stat().st_mtime_ns for p in d.glob("*/results.json")}


def changed(before, after):
    """Serials whose results.json was rewritten between two :func:`output_mtimes`.

    Parameters
    ----------
    before : dict
        Earlier mtimes.
    after : dict
        Later mtimes.

    Returns
    -------
    list of str
    """
    return sorted(s for s, m in after.items() if before.get(s) != m)


def machine_facts():
    """What the report says about the machine.

    Returns
    -------
    dict
        ``date``, ``nproc``, ``cpu``, ``mem_GiB``, ``python``, ``weasyprint``, ``load_avg``,
        ``platform``.
    """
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


def main(argv=None):
    """``--reference-only`` or ``--breakdown-only LOT_DIR K``: one JSON line on stdout.

    Parameters
    ----------
    argv : list of str or None
        Arguments (None: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status.
    """
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--reference-only"]:
        print(json.dumps(reference_render()))
        return 0
    if argv[:1] == ["--breakdown-only"] and len(argv) == 3:
        print(json.dumps(breakdown(argv[1], int(argv[2]))))
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
