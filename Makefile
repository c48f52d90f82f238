# mirrorbench: two commands work on a fresh machine: `make table1` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed
# A separate venv holding the stock djitellopy 2.5.0 client (the emulator's reference client);
# --no-deps because its metadata pulls opencv-python (see tests/djitellopy_requirements.txt).
DJT_VENV  ?= .venv-djitellopy
DJT_STAMP  = $(DJT_VENV)/.installed

.PHONY: setup test table1 reports bench doctor clean djitellopy-venv

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	$(PY) -m mirrorbench.render.variant --setup
	touch $(STAMP)

$(DJT_STAMP): tests/djitellopy_requirements.txt
	$(PYTHON) -m venv $(DJT_VENV)
	$(DJT_VENV)/bin/python -m pip install --quiet --no-deps -r tests/djitellopy_requirements.txt
	touch $(DJT_STAMP)

djitellopy-venv: $(DJT_STAMP)

setup: $(STAMP) $(DJT_STAMP)

test: $(STAMP) $(DJT_STAMP)
	$(PY) -m pytest -q

table1: $(STAMP)
	$(VENV)/bin/mirrorbench run experiments/table1.toml

reports: $(STAMP)
	experiments/regenerate_reports.sh

bench: $(STAMP)
	$(PY) experiments/perf/run_all.py

doctor: $(STAMP)
	$(VENV)/bin/mirrorbench doctor

clean:
	rm -rf $(VENV) $(DJT_VENV) *.egg-info
