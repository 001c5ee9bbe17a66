# Day 4 — Lagrangian dynamics, the mass matrix, gravity compensation.
# Every command runs the tools in .venv/bin directly: nothing needs activating.
#   make lab     build .venv (first time only), run the lab script, grade the lab notebook
#   make test    unit tests, then the solution notebooks under nbval
# `make help` lists all targets.

SHELL := /bin/bash
# Any Python satisfying [python] requires in environment.toml (make PYTHON=python3.12 ...).
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
# Written by tools/bootstrap.py: the hash of the inputs that decide the venv's contents.
STAMP := $(VENV)/.day4-bootstrap
SOLUTIONS := $(sort $(wildcard solutions/[0-9][0-9]_*.ipynb))

.DEFAULT_GOAL := help
.PHONY: help venv lab test notebook release execute bench lock clean distclean student-bundle gradescope check

help:
	@echo "make lab        run src/day4_grav_comp.py, then grade solutions/03_gravity_comp_lab.ipynb"
	@echo "make test       pytest tests/, then nbval on solutions/ (outputs go to a temp dir)"
	@echo "make notebook   jupyter lab in notebooks/ (the student notebooks)"
	@echo "make check      execute notebooks/ headlessly; public self-checks, the grader's table"
	@echo "make release    regenerate notebooks/ and src/day4_grav_comp.py from solutions/"
	@echo "make execute    re-execute solutions/*.ipynb in place, storing their outputs"
	@echo "make bench      grading benchmark vs issue 10's goals (BENCH_N=20 submissions; exit 1 on a miss),"
	@echo "                then run_autograder vs the CLI and the container tier's cost (issue 18),"
	@echo "                and the class report of 1,000 submissions in < 10 s (bench/class_report.py)"
	@echo "make student-bundle  dist/day4-student/ + .zip: what students receive (no grader, no solutions)"
	@echo "make gradescope ASSIGNMENT=03_gravity_comp_lab  dist/gradescope-ASSIGNMENT.zip (autograder)"
	@echo "make venv       create/update .venv from environment.toml (automatic for the above)"
	@echo "make lock       rewrite the [lock] table of environment.toml from .venv"
	@echo "make clean      remove caches and build debris; make distclean also removes .venv"

venv: $(STAMP)

# A file target: cheap when nothing changed (bootstrap also skips pip on an unchanged hash).
$(STAMP): environment.toml pyproject.toml tools/bootstrap.py
	$(PYTHON) tools/bootstrap.py

lab: $(STAMP)
	MPLBACKEND=Agg $(VPY) src/day4_grav_comp.py
	$(VPY) -m grader solutions/03_gravity_comp_lab.ipynb

# The nbval run writes its figures and metrics into a fresh temp dir (DAY4_OUTPUT_DIR), so
# the working tree is untouched; -p no:cacheprovider keeps .pytest_cache out of solutions/.
test: $(STAMP)
	$(VPY) -m pytest -q tests
ifeq ($(SOLUTIONS),)
	@echo "make test: no solutions/NN_*.ipynb yet — nbval step skipped"
else
	@out=$$(mktemp -d "$${TMPDIR:-/tmp}/day4-nbval.XXXXXX") && trap 'rm -rf "$$out"' EXIT && \
	  echo "DAY4_OUTPUT_DIR=$$out MPLBACKEND=Agg $(VPY) -m pytest -q --nbval-lax --nbval-current-env -p no:cacheprovider solutions/" && \
	  DAY4_OUTPUT_DIR="$$out" MPLBACKEND=Agg PYTHONPATH="$(CURDIR)" \
	  $(VPY) -m pytest -q --nbval-lax --nbval-current-env -p no:cacheprovider solutions/
endif

notebook: $(STAMP)
	$(VENV)/bin/jupyter lab notebooks/ $(if $(filter 0,$(shell id -u)),--allow-root)  # root: containers, CI boxes

check: $(STAMP)
	$(VPY) -m day4.check notebooks/ $(CHECK_ARGS)

release: $(STAMP)
	$(VPY) -m grader.release
	$(VPY) -m grader.public
	$(VPY) -m grader.bundle --catalog

# Kernel cwd = solutions/, PYTHONPATH = the repo, inline figures stored (see grader/release.py execute()).
execute: $(STAMP)
	$(VPY) -m grader.release --execute

student-bundle: $(STAMP)
	$(VPY) -m grader.bundle

ASSIGNMENT ?= 03_gravity_comp_lab
gradescope: $(STAMP)
	$(VPY) -m grader gradescope dist/gradescope-$(ASSIGNMENT).zip --assignment $(ASSIGNMENT)

# Every benchmark runs even when one misses a goal; the exit status is 1 if any did.
bench: $(STAMP)
	@st=0; \
	$(VPY) bench/grading_overhead.py || st=1; \
	$(VPY) bench/gradescope_overhead.py || st=1; \
	$(VPY) bench/class_report.py || st=1; \
	exit $$st

lock: $(STAMP)
	$(PYTHON) tools/bootstrap.py lock

clean:
	find . -path ./$(VENV) -prune -o -type d \( -name __pycache__ -o -name .ipynb_checkpoints \) -print0 | xargs -0r rm -rf
	rm -rf .pytest_cache build *.egg-info

distclean: clean
	rm -rf $(VENV)
