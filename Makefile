# Quick start: `make demo`, `make test`. Everything runs from the virtual environment in .venv/.
PY ?= python3.11
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
TRAIN_STAMP := $(VENV)/.installed-train
CLUSTER_STAMP := $(VENV)/.installed-cluster

.PHONY: setup demo test bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.txt
	@bash tools/setup.sh "$(PY)" "$(VENV)"
	@touch $(STAMP)

$(TRAIN_STAMP): $(STAMP) requirements-train.txt
	@$(VPY) -m pip install -q -r requirements-train.txt
	@touch $(TRAIN_STAMP)

demo: $(STAMP)
	$(VPY) app.py demo --out out/demo

$(CLUSTER_STAMP): $(STAMP) requirements-cluster.txt
	@$(VPY) -m pip install -q -r requirements-cluster.txt
	@touch $(CLUSTER_STAMP)

test: $(STAMP) $(TRAIN_STAMP) $(CLUSTER_STAMP)
	$(VPY) -m pytest -n auto

bench: $(STAMP)
	$(VPY) -m bench

clean:
	rm -rf out bench/results.json .pytest_cache
