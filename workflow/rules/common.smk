# The plan of a run (lots, batches of serials across lots), input functions, the run lock.
# Jobs are keyed by a batch index only: no lot or serial name is ever a wildcard value or
# part of a path pattern (folder names may hold spaces, brackets, unicode).
# The package accelcal is installed in the venv (pyproject.toml; `make` installs it).
from pathlib import Path

from accelcal.issuance import register as _register
from accelcal.run import batches as _batches
from accelcal.run import fingerprint as _fingerprint
from snakemake.exceptions import WorkflowError

ARCHIVE = Path(config["archive"])
RESULTS = Path(config["results"])
REGISTER_ON = config["register"].get("enabled", True)
REGISTER = _register.register_location(config, RESULTS)
_REG_KIND, _REG_FILE = _register.parse_location(REGISTER)
# lot.yaml of every lot read once here (O(N)); jobs get their serials' entries as params
# (memoised per lot in <results>/.accelcal/plan-cache, written by the main process only: a
# job that re-reads the workflow on another node does not parse lot.yaml again)
PLAN = _batches.plan(
    ARCHIVE,
    RESULTS,
    config,
    _REG_FILE if _REG_KIND == "sqlite" else None,
    cache=True,
    write_cache=workflow.is_main_process,
)
N_BATCHES = len(PLAN["batches"])
# settings that change results (not paths, job sizes, trends): a change reruns every batch
CONFIG_FP = _fingerprint.run_config_sha256(config)
# the package sources and templates; the version file: new software reruns every batch
# (a new revision is issued only where the statement of a certificate changes)
CODE_FP = _fingerprint.code_sha256()
VERSION = _fingerprint.software_version()


def _esc(path):
    """A path as a Snakemake pattern: braces in the results root are literal."""
    return str(path).replace("{", "{{").replace("}", "}}")


def state(*parts):
    return _esc(_batches.state_dir(RESULTS).joinpath(*parts))


def state_pattern(folder, name):
    """A pattern under the state folder: the root escaped, ``name``'s wildcards kept."""
    return f"{state(folder)}/{name}"


def get_results_root(wildcards):
    return str(RESULTS)


def get_progress_file(wildcards):
    return str(_batches.state_dir(RESULTS) / "progress.log")


def _register_gone(_receipt):
    if REGISTER_ON and _REG_KIND == "sqlite" and not Path(_REG_FILE).is_file():
        return [(_REG_FILE, "(the register) is missing")]
    return []


if workflow.is_main_process:
    # a manifest vouching for a deleted or altered output is set aside: its batch is redone
    # (and the receipt with it: Snakemake redoes a job whose output is missing only when a
    # job after it needs to run)
    _redo = [
        _i
        for _i in range(N_BATCHES)
        if _batches.check_manifest(_batches.manifest_path(RESULTS, _i), RESULTS)
        or not _batches.manifest_path(RESULTS, _i).is_file()
    ]
    _batches.check_manifest(
        _batches.receipt_path(RESULTS),
        RESULTS,
        extra=lambda _r: _register_gone(_r) or [(f"batch{_i}.json", "set aside") for _i in _redo],
    )


wildcard_constraints:
    batch=r"\d+",


def get_all_outputs():
    return [state("issued.json")]


def get_batch_groups(wildcards):
    """Per lot of the batch: folder, results folder, lot-level fields, serial entries."""
    return _batches.batch_groups(PLAN, int(wildcards.batch))


_FILES_FP = {}


def get_batch_files_fingerprint(wildcards):
    # once per batch and process: Snakemake asks for a job's params more than once while
    # it builds the DAG, and each answer walks the batch's folders (O(N) lstat)
    i = int(wildcards.batch)
    if i not in _FILES_FP:
        _FILES_FP[i] = _fingerprint.files_fingerprint(get_batch_groups(wildcards))
    return _FILES_FP[i]


def get_manifests(wildcards):
    return [state("batches", f"batch{i}.json") for i in range(N_BATCHES)]


def get_plan_fingerprint(wildcards):
    return _fingerprint.plan_fingerprint(PLAN)


onstart:
    # one run at a time on a results folder and on a register (kernel locks: a killed
    # run leaves none behind); taken before any job starts
    _locks = [_batches.state_dir(RESULTS) / "run.lock"]
    _what = ["the results folder"]
    if REGISTER_ON and _REG_KIND == "sqlite":
        _locks.append(Path(f"{_REG_FILE}.lock"))
        _what.append("the register of issued certificates at")
    try:
        _batches.lock_run(_locks, _what)
    except _batches.RunLocked as _e:
        raise WorkflowError(str(_e)) from None
    if REGISTER_ON:  # created or upgraded before the batch jobs read it
        _register.Register(REGISTER).close()
    try:  # serials of the batch jobs this run will run (for the progress count)
        _n = sum(
            len(PLAN["batches"][int(j.wildcards.batch)])
            for j in workflow.dag.needrun_jobs()
            if j.rule.name == "calibrate_batch"
        )
        _head = f"total {_n}\n"
    except Exception:  # noqa: BLE001 - a count only; Snakemake's DAG API may change
        _head = "total ?\n"
    _p = _batches.state_dir(RESULTS) / "progress.log"
    _p.parent.mkdir(parents=True, exist_ok=True)
    _p.write_text(_head)


# the issue job's trends: every lot's summary (written by that job) and the lots' test dates
def get_trend_summaries(wildcards):
    return [str(Path(lot["out"]) / "lot-summary.csv") for lot in PLAN["lots"]]


def get_trend_test_dates(wildcards):
    return {lot["folder"]: str((lot["fields"] or {}).get("test_date", "")) for lot in PLAN["lots"]}
