"""The SLURM profile (profiles/slurm, issue 14) as Snakemake reads it.

The real cluster test is scripts/slurm-test-cluster.sh (`make test-slurm`, root);
these checks need no SLURM: the pins agree with the plugins' requirements, every
profile key is an option of this Snakemake with the plugin, and a dry run through the
profile gives each rule the resources the profile sets, with partition and account
taken from the documented environment variables when they are exported and the
cluster's defaults (none given) when they are not.
"""
import os
import re
import subprocess
from importlib import metadata
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "profiles" / "slurm" / "config.yaml"
PLUGINS = ("snakemake-executor-plugin-slurm", "snakemake-executor-plugin-slurm-jobstep")


def pins():
    out = {}
    for line in (ROOT / "requirements.txt").read_text().splitlines():
        if "==" in line and not line.startswith("#"):
            name, version = line.strip().split("==")
            out[re.sub(r"[-_.]+", "-", name).lower()] = version
    return out


def test_plugin_pins_satisfy_their_requirements():
    p = pins()
    for plugin in PLUGINS:
        assert p.get(plugin) == metadata.version(plugin), f"{plugin}: pin vs installed"
        for spec in metadata.requires(plugin) or []:
            req = Requirement(spec)
            if req.marker and not req.marker.evaluate():
                continue
            name = re.sub(r"[-_.]+", "-", req.name).lower()
            assert name in p, f"{plugin} needs {req}, not pinned in requirements.txt"
            assert req.specifier.contains(p[name], prereleases=True), (
                f"{plugin} needs {req}; requirements.txt pins {name}=={p[name]}")


def test_profile_keys_are_options_of_this_snakemake():
    from snakemake.cli import get_argument_parser

    options = {o for a in get_argument_parser()._actions for o in a.option_strings}
    for key in yaml.safe_load(PROFILE.read_text()):
        assert f"--{key}" in options, f"profiles/slurm: unknown option {key}"


SITE_VARS = ("AL15_SLURM_PARTITION", "AL15_SLURM_ACCOUNT")


def dry_run_resources(env_extra, tmp_path):
    """{rule: [resources of each job]} of a dry run through the profile.

    ``env_extra``: variables to set; a value None removes the variable.  Fails unless
    the dry run lists the workflow's jobs (a regex that matched nothing would make
    every check below vacuous).
    """
    env = {k: v for k, v in os.environ.items() if k not in SITE_VARS}
    env.update({k: v for k, v in env_extra.items() if v is not None})
    r = subprocess.run(
        [str(ROOT / ".venv" / "bin" / "snakemake"), "--profile", "profiles/slurm",
         "--dry-run", "--config", f"results={tmp_path / 'results'}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    out = {}
    for rule, res in re.findall(r"^(?:local)?rule (\w+):\n(?:    .*\n)*?    resources: (.*)$",
                                r.stdout, re.M):
        out.setdefault(rule, []).append(dict(kv.split("=", 1) for kv in res.split(", ")))
    # the demo lot (4 serials, batch.min_jobs = 2): two calibration jobs, one issue job
    assert len(out.get("calibrate_batch", [])) >= 2 and len(out.get("issue", [])) == 1, (
        f"the dry run's jobs were not found (rules parsed: {sorted(out)}):\n{r.stdout}")
    return out


def test_dry_run_gives_each_rule_its_resources(tmp_path):
    prof = yaml.safe_load(PROFILE.read_text())
    got = dry_run_resources(
        {"AL15_SLURM_PARTITION": "part-x", "AL15_SLURM_ACCOUNT": "acct-y"}, tmp_path)
    assert set(prof["set-resources"]) <= set(got), (
        f"set-resources names rules the workflow lacks: {set(prof['set-resources']) - set(got)}")
    for rule, jobs in got.items():
        want = {**prof["default-resources"], **prof["set-resources"].get(rule, {})}
        for job in jobs:
            assert job["slurm_partition"] == "part-x" and job["slurm_account"] == "acct-y"
            for k in ("mem_mb", "runtime", "cpus_per_task"):
                assert int(job[k]) == want[k], (rule, k, job[k], want[k])


@pytest.mark.parametrize("value", [None, ""], ids=["unset", "empty"])
def test_without_site_variables_the_cluster_defaults_are_used(value, tmp_path):
    """No variable exported (or exported empty): no partition and no account reach the
    plugin, which then submits to the cluster's default partition without an account
    (scripts/slurm-test-cluster.sh proves that on a real cluster)."""
    got = dry_run_resources(dict.fromkeys(SITE_VARS, value), tmp_path)
    for jobs in got.values():
        for job in jobs:
            assert job["slurm_partition"] == "" and job["slurm_account"] == ""


@pytest.mark.parametrize("key", ["keep-going", "rerun-incomplete"])
def test_nightly_batch_settings_of_the_default_profile_kept(key):
    default = yaml.safe_load((ROOT / "profiles" / "default" / "config.yaml").read_text())
    slurm = yaml.safe_load(PROFILE.read_text())
    assert default.get(key) is True and slurm.get(key) is True
