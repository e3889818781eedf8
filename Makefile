# FAVORITE as a service — run `make help` for the targets.
SHELL := /bin/bash
.DEFAULT_GOAL := help

PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
STAMP := $(VENV)/.installed
OWLVIT_OUT ?= models/owlvit
PYTEST_ARGS ?=
SCALE ?=

.PHONY: setup-web demo-local up down test-services test-faults bench-services data data-sequences data-keyframes help setup setup-system test test-all test-unit lint format bench demo schemas clean export-owlvit train-knet export-knet

help: ## list the targets
	@awk 'BEGIN {FS = ":.*## "} /^[a-zA-Z_-]+:.*## / {printf "  \033[36m%-14s\033[0m %s\n", $$1, $$2}' $(MAKEFILE_LIST)

setup: setup-system $(STAMP) setup-web ## install Debian packages, the pinned virtual environment (.venv) and the node tools

setup-web: ## npm ci (package-lock.json: gltf-validator, three, esbuild) and the viewer bundled into gateway/static/vendor
	@bash scripts/setup_web.sh

setup-system: ## Debian packages only (EGL/OSMesa, redis-server); idempotent
	@PYTHON=$(PYTHON) bash scripts/setup_system.sh

$(STAMP): pyproject.toml deploy/install.toml scripts/install.py
	@command -v $(PYTHON) >/dev/null || { echo "$(PYTHON) not found (Python 3.11 is required)"; exit 1; }
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# deploy/install.toml's dev target: the same definition every image is built from (Dockerfile)
	$(PY) scripts/install.py pip dev --editable
	@touch $(STAMP)
	@echo "setup: $(VENV) ready; the favor command is $(VENV)/bin/favor"

test: setup ## run the test suite (unit + integration + e2e; Redis on 127.0.0.1:6379)
	$(VENV)/bin/pytest $(PYTEST_ARGS)

test-unit: setup ## unit tests only (no Redis, no processes)
	$(VENV)/bin/pytest tests/unit -m unit $(PYTEST_ARGS)

lint: setup ## ruff (lint + format check) and mypy on the library, the gateway and the workers
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy shared/favor gateway services

format: setup ## apply ruff's formatter and autofixes
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: setup ## benchmarks: medians and ratios, printed as JSON lines
	@for b in bench/bench_*.py; do echo "== $$b"; PYTHONPATH=. $(PY) $$b || exit 1; done

up: setup ## start the stack as local processes (SCALE=keyframe=2,inbetween=2; FAVOR_GATEWAY_PORT=8000)
	$(PY) scripts/localrun.py up $(if $(SCALE),--scale=$(SCALE))

down: ## stop everything `make up` started
	$(PY) scripts/localrun.py down

test-services: setup ## queue, gateway, services and e2e tests (no slow ones)
	$(VENV)/bin/pytest tests/unit/test_pipeline_registry.py tests/integration tests/e2e -m "not slow"

test-faults: setup ## kill -9 / restart / poison / 500 POSTs / schemathesis
	$(VENV)/bin/pytest tests/integration tests/e2e -m slow

bench-services: setup ## service latency, throughput and overhead
	PYTHONPATH=. $(PY) bench/bench_services.py --out bench/services.json

demo: setup ## run the example through the service stack (make up's runner): progress, motion and summary in out/demo/
	$(PY) scripts/demo_stack.py

demo-local: setup ## the same example in-process, without services
	$(PY) scripts/demo.py

schemas: setup ## regenerate docs/schemas from the pydantic models
	$(VENV)/bin/favor schemas --out docs/schemas

export-owlvit: setup ## MODEL_DIR=<local OWL-ViT checkpoint> [OWLVIT_OUT=models/owlvit]: ONNX fp32 + int8 + tokenizer
	@test -n "$(MODEL_DIR)" || { echo "usage: make export-owlvit MODEL_DIR=path/to/checkpoint [OWLVIT_OUT=models/owlvit]"; exit 2; }
	$(PY) scripts/export_owlvit.py "$(MODEL_DIR)" "$(OWLVIT_OUT)"

INET_DATA ?= $(or $(DATA),data/synth-f16)
INET_CKPT ?= models/inet
INET_MINUTES ?= 40
INET_WEIGHTS ?= shared/favor/weights/inet

.PHONY: train-inet export-inet
train-inet: setup ## INET (0:G and G:P) on INET_DATA (default data/synth-f16; INET_MINUTES=40 in all, resumable) into INET_CKPT
	OMP_NUM_THREADS=2 $(VENV)/bin/favor inet train --data $(INET_DATA) -o $(INET_CKPT) --minutes $(INET_MINUTES) --threads 2

export-inet: setup ## INET_CKPT's checkpoints -> ONNX + inet.json in INET_WEIGHTS (parity-checked; shipped weights by default)
	$(VENV)/bin/favor inet export $(INET_CKPT) -o $(INET_WEIGHTS)

DATA_COUNT ?= 200
DATA_SEED ?= 0
DATA_JOBS ?= 2
DATA_OUT ?= data/synth
KF_COUNT ?= 200
KF_OUT ?= data/keyframes
data: data-sequences data-keyframes data-sequence-keyframes ## all training data (below); resumable; docs/dataset.md

data-sequences: setup ## synthetic sequences into data/synth (DATA_COUNT=200 DATA_JOBS=2 DATA_SEED=0)
	OMP_NUM_THREADS=1 $(VENV)/bin/favor data generate --count $(DATA_COUNT) --seed $(DATA_SEED) --jobs $(DATA_JOBS) -o $(DATA_OUT)
	$(VENV)/bin/favor dataset stats $(DATA_OUT)

data-keyframes: setup ## KNET's keyframe samples into data/keyframes (KF_COUNT=200 DATA_JOBS=2 DATA_SEED=0)
	OMP_NUM_THREADS=1 $(VENV)/bin/favor data keyframes --count $(KF_COUNT) --seed $(DATA_SEED) --jobs $(DATA_JOBS) -o $(KF_OUT)

SEQ_KF_DATA ?= data/synth-f16
SEQ_KF_OUT ?= data/synth-keyframes-f16
data-sequence-keyframes: setup ## the grasp and place keyframes of SEQ_KF_DATA's sequences (synthesized and ingested) into SEQ_KF_OUT
	OMP_NUM_THREADS=1 $(VENV)/bin/favor data keyframes-from-sequences $(SEQ_KF_DATA) -o $(SEQ_KF_OUT)

KNET_DATA ?= $(or $(DATA),data/keyframes-f16 data/synth-keyframes-f16)
KNET_CKPT ?= models/knet
KNET_OUT ?= shared/favor/weights/knet
KNET_MINUTES ?= 45
KNET_SEED ?= 0
KNET_THREADS ?= 2
train-knet: setup ## KNET cVAE on keyframe folders (KNET_DATA="data/keyframes-f16 data/synth-keyframes-f16" KNET_MINUTES=45 -> KNET_CKPT=models/knet; resumable; docs/knet.md)
	OMP_NUM_THREADS=$(KNET_THREADS) $(VENV)/bin/favor knet train $(foreach d,$(KNET_DATA),--data "$(d)") -o "$(KNET_CKPT)" --minutes $(KNET_MINUTES) --seed $(KNET_SEED) --threads $(KNET_THREADS)

export-knet: setup ## KNET decoder -> ONNX + card (KNET_CKPT=models/knet -> KNET_OUT=shared/favor/weights/knet)
	OMP_NUM_THREADS=1 $(VENV)/bin/favor knet export "$(KNET_CKPT)" -o "$(KNET_OUT)"

.PHONY: train export
train: train-knet train-inet ## both learned engines; DATA=DIR retrains both on a user's own data (keyframe shards and sequences; docs/knet.md, docs/inet.md)

export: export-knet export-inet ## both engines' checkpoints -> ONNX + model cards (the shipped weights by default)

clean: ## remove caches and outputs (keeps .venv)
	rm -rf .pytest_cache .mypy_cache .ruff_cache out .run
