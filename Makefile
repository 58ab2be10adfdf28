# uavnav: set-up, tests and the processing chain as file rules.
#
#   make pipeline                     run the whole chain on samples/ into out/
#   make pipeline DEM=my.tif LOG=my.mcap START=lon,lat GOAL=lon,lat OUT=myout
#   make test | make lint | make bench | make samples | make clean
#
# Each output depends on its inputs, so make re-runs only the stages whose inputs changed.

PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
UAVNAV  = $(BIN)/uavnav
STAMP   = $(VENV)/.installed-$(EXTRAS)
EXTRAS ?= test

DEM   ?= samples/dem.tif
LOG   ?= samples/flight.mcap
OUT   ?= out
# Start and goal of the sample mission, WGS 84 lon,lat (degrees); see samples/README.md.
START ?= -122.2808,37.3215
GOAL  ?= -122.2797,37.3210
# Geoid undulation N (m) of the log's area: ellipsoidal = orthometric + N (-32 for the samples).
GEOID ?= -32.0
# Extra options per stage (the sample flight flew 25-28 m above ground).
PLAN_GLOBAL_OPTS ?= --agl 25
RISKMAP_OPTS     ?=
PLAN_LOCAL_OPTS  ?= --agl 25

.PHONY: pipeline test lint bench samples clean venv print-%
.DELETE_ON_ERROR:

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[$(EXTRAS)]'
	touch $@

pipeline: $(OUT)/local.geojson
	@echo "pipeline done: outputs in $(OUT)/" >&2

# 1. strategic planner: DEM -> route
$(OUT)/route.geojson: $(DEM) | $(STAMP)
	$(UAVNAV) plan-global $(DEM) --start=$(START) --goal=$(GOAL) -o $@ \
	    --qgc-plan $(OUT)/route.plan --png $(OUT)/route.png $(PLAN_GLOBAL_OPTS)

# 2. vision pipeline: flight log (+ route corridor, DEM prior) -> depth maps and risk map
$(OUT)/riskmap.tif: $(LOG) $(OUT)/route.geojson $(DEM) | $(STAMP)
	$(UAVNAV) build-riskmap $(LOG) --route $(OUT)/route.geojson --dem $(DEM) -o $(OUT) --geoid-offset=$(GEOID) \
	    --png $(OUT)/riskmap.png $(RISKMAP_OPTS)

# 3. tactical planner: risk map + route -> local path and trajectory
$(OUT)/local.geojson: $(OUT)/riskmap.tif $(OUT)/route.geojson | $(STAMP)
	$(UAVNAV) plan-local $(OUT)/riskmap.tif --route $(OUT)/route.geojson -o $@ \
	    --csv $(OUT)/local.csv --qgc-plan $(OUT)/local.plan --png $(OUT)/local.png \
	    --geoid-offset=$(GEOID) --replay $(OUT)/riskmap.mcap $(PLAN_LOCAL_OPTS)

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check uavnav cli tests benchmarks

bench:
	$(MAKE) EXTRAS=test,bench venv
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

# Regenerate the shipped samples deterministically (same seed -> same bytes).
samples: $(STAMP)
	$(UAVNAV) simulate --seed 7 -o samples --png samples/overview.png

clean:
	rm -rf $(OUT)

# `make print-START` etc.: show a variable (used by the tests to read the sample mission).
print-%:
	@echo $($*)
