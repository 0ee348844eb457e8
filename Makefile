# Two entry points: `make run` (demo lot -> certificates) and `make test`.
# Both create .venv, install the exact pins of requirements.txt and the package accelcal
# (pyproject.toml: editable, no build isolation, so nothing is fetched beyond the pins).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
SMK    := $(VENV)/bin/snakemake
# snakemake's command line, without its one-second wait at exit (scripts/run_snakemake.py)
RUN    := $(PY) scripts/run_snakemake.py
CORES  ?= 2
STAMP  := $(VENV)/.installed

ARCHIVE ?= demo/archive
RESULTS ?= results

# A lock left by a killed run is stale when no snakemake runs in this checkout:
# clear it, so that the next run completes (outputs are atomic, jobs rerun as needed).
UNLOCK = $(PY) scripts/unlock_stale.py

.PHONY: env run batch test test-slow test-slurm lint bench clean validation

$(STAMP): requirements.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-build-isolation --no-deps \
		--editable .
	touch $(STAMP)

# every time: the venv holds exactly the pins of requirements.txt (a package added by hand
# is removed, a changed one reinstalled) and scripts/accelcal is compiled to bytecode
# (scripts/sync_env.py)
env: $(STAMP)
	@$(PY) scripts/sync_env.py

run: env
	@bash scripts/install-system-deps.sh --runtime || echo "warning: libharfbuzz-subset0 missing: PDF bytes differ from machines that have it"
	@$(UNLOCK)
	$(RUN) --cores $(CORES) --quiet rules
	@echo
	@echo "Certificates of the demo lot:"
	@find results -name certificate.pdf | sort
	@echo "Lot summary: results/*/lot-summary.html  (rejections: results/*/rejected.json)"

# nightly: make batch ARCHIVE=/data/archive RESULTS=/data/results
batch: env
	@bash scripts/install-system-deps.sh --runtime || echo "warning: libharfbuzz-subset0 missing: PDF bytes differ from machines that have it"
	@$(UNLOCK)
	$(RUN) --cores $(CORES) --quiet rules --config archive=$(ARCHIVE) results=$(RESULTS)

test: env
	@bash scripts/install-system-deps.sh || echo "warning: chromium or poppler-utils missing: the browser and PDF word-position tests cannot run"
	$(PY) -m pytest -q -m "not slow" tests

# the marked long end-to-end cases (CI runs them after make test)
test-slow: env
	$(PY) -m pytest -q -m slow tests

# one-node SLURM cluster from Debian packages (root), demo lot through profiles/slurm,
# compared byte for byte with a local run (docs/cluster.md)
test-slurm: env
	scripts/slurm-test-cluster.sh

# snakemake --lint, ruff (config in pyproject.toml), snakefmt on the Snakefile and rules, and
# our own rules (scripts/lint_code.py: modules <= 600 lines, functions <= 80, numpy docstrings)
lint: env
	$(SMK) --lint
	$(VENV)/bin/ruff check .
	$(VENV)/bin/snakefmt --check Snakefile workflow/rules
	$(PY) scripts/lint_code.py

# make bench                 marginal cost per serial (slope N -> 2N, N = 125 250 500) and fixed
#                            cost (one-serial runs) apart, lots grouping (20 lots x 3 vs 1 x 60),
#                            lot.yaml of 1,000 / 5,000 / 10,000 serials (about 20 min on 2 cores)
# BENCH_N="20 40" make bench  quick mode; BENCH_ARGS="--breakdown 0 --grouping 0 --lotyaml" skips
bench: env
	$(PY) scripts/benchmark.py $(BENCH_ARGS)

clean:
	rm -rf results .snakemake

# validation study (issue 11, docs/validation-study.md): 200 + 8 x 30 simulated serials,
# in-process on 2 workers, a few minutes; VALIDATION_ARGS="--serials 50" for a shorter one
validation: env
	@mkdir -p results
	$(PY) scripts/validation_study.py --json results/validation-study.json $(VALIDATION_ARGS) \
		| tee results/validation-study.md
