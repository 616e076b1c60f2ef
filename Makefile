# Two commands on a fresh machine with Python 3.11: `make run` and `make test`.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test venv bench trajectories clean

venv: $(STAMP)

$(STAMP): setup.cfg pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(PY) -m openvins_py.cli.run_default

test: $(STAMP)
	$(PY) -m pytest -q tests

bench: $(STAMP)
	$(PY) benchmarks/bench_sim.py

clean:
	rm -rf $(VENV) build *.egg-info

trajectories: $(STAMP)
	$(PY) scripts/make_trajectories.py

# ---------------------------------------------------------------------------- real datasets
# EuRoC / TUM-VI runs (see docs/euroc.md; nothing is downloaded here).
#   make euroc SEQ=/data/euroc/V1_01_easy [CONFIG=configs/euroc_mav] [MODE=stereo|mono]
#              [INIT=auto|groundtruth] [OUT=output/euroc/V1_01_easy]   (SEQ=x.bag needs GT=)
#   make euroc-table DATA=/data/euroc [MODE=stereo] [WORKERS=N] [SCHEDULER=tcp://host:port] [OUT=...]
#   make tumvi SEQ=/data/tumvi/dataset-room1_512_16 [MODE=...] [INIT=...] [OUT=...]
CONFIG ?= configs/euroc_mav
MODE ?= stereo
INIT ?= auto
MODE_SET = $(if $(filter mono,$(MODE)),--set max_cameras=1,--set max_cameras=2 --set use_stereo=true)
SEQ_NAME = $(basename $(notdir $(patsubst %/,%,$(SEQ))))
SEQ_ARGS = $(if $(filter %.bag,$(SEQ)),--bag $(SEQ) $(if $(GT),--gt $(GT)),$(SEQ))

.PHONY: euroc euroc-table tumvi

euroc: $(STAMP)
	@test -n "$(SEQ)" || { echo "make euroc: give SEQ=DIR (EuRoC folder holding mav0/) or SEQ=FILE.bag GT=..."; exit 2; }
	@mkdir -p $(or $(OUT),output/euroc/$(SEQ_NAME))
	$(PY) -m openvins_py.cli.run_euroc $(CONFIG) $(SEQ_ARGS) --init $(INIT) $(MODE_SET) \
	    --out $(or $(OUT),output/euroc/$(SEQ_NAME)) --json $(or $(OUT),output/euroc/$(SEQ_NAME))/summary.json --plots

euroc-table: $(STAMP)
	@test -n "$(DATA)" || { echo "make euroc-table: give DATA=ROOT (folder holding the EuRoC sequences)"; exit 2; }
	$(PY) -m openvins_py.experiments.euroc_table $(DATA) --config $(CONFIG) --mode $(MODE) --init $(INIT) \
	    $(if $(WORKERS),--workers $(WORKERS)) $(if $(SCHEDULER),--scheduler $(SCHEDULER)) \
	    --out $(or $(OUT),output/euroc_table_$(MODE))

tumvi: $(STAMP)
	@test -n "$(SEQ)" || { echo "make tumvi: give SEQ=DIR (TUM-VI dataset-*_512_16 folder holding mav0/)"; exit 2; }
	@mkdir -p $(or $(OUT),output/tumvi/$(SEQ_NAME))
	$(PY) -m openvins_py.cli.run_euroc $(if $(filter configs/euroc_mav,$(CONFIG)),configs/tum_vi,$(CONFIG)) $(SEQ) \
	    --init $(INIT) $(MODE_SET) --out $(or $(OUT),output/tumvi/$(SEQ_NAME)) \
	    --json $(or $(OUT),output/tumvi/$(SEQ_NAME))/summary.json --plots
