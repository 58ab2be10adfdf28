# uavnav: set-up, tests and the processing chain as file rules.
#
#   make pipeline                     run the whole chain on samples/ into out/
#   make pipeline DEM=my.tif LOG=my.mcap START=lon,lat GOAL=lon,lat OUT=myout
#   make pipelines                    the same chain, once per flight of FLIGHTS (default: the sample)
#   make pipelines FLIGHTS="a b" LOG_a=a.mcap START_a=lon,lat GOAL_a=lon,lat ...   -> out/a/, out/b/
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

.PHONY: pipeline pipelines test lint bench samples clean venv print-%
.DELETE_ON_ERROR:

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[$(EXTRAS)]'
	touch $@

pipeline: $(OUT)/local.geojson
	@echo "pipeline done: outputs in $(OUT)/" >&2

# Several flights: one OUT per flight. A flight NAME takes its inputs from NAME-suffixed variables
# (DEM_NAME, LOG_NAME, START_NAME, GOAL_NAME, GEOID_NAME, *_OPTS_NAME), given on the command line or
# in flights/NAME.mk, each defaulting to the variable without suffix; its outputs go to $(OUTROOT)/NAME.
# The flight "sample" is the shipped sample into $(OUT), so `make pipelines` = `make pipeline`.
FLIGHTS ?= sample
OUTROOT ?= out
-include $(wildcard flights/*.mk)

pipelines: $(addprefix pipeline-,$(FLIGHTS))
	@echo "pipelines done: $(FLIGHTS)" >&2

pipeline-%: | $(STAMP)
	$(MAKE) --no-print-directory pipeline \
	    OUT="$(if $(filter sample,$*),$(OUT),$(OUTROOT)/$*)" \
	    DEM="$(or $(DEM_$*),$(DEM))" LOG="$(or $(LOG_$*),$(LOG))" \
	    START="$(or $(START_$*),$(START))" GOAL="$(or $(GOAL_$*),$(GOAL))" GEOID="$(or $(GEOID_$*),$(GEOID))" \
	    PLAN_GLOBAL_OPTS="$(or $(PLAN_GLOBAL_OPTS_$*),$(PLAN_GLOBAL_OPTS))" \
	    RISKMAP_OPTS="$(or $(RISKMAP_OPTS_$*),$(RISKMAP_OPTS))" \
	    PLAN_LOCAL_OPTS="$(or $(PLAN_LOCAL_OPTS_$*),$(PLAN_LOCAL_OPTS))"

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
