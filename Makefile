# One entry per task; each creates the virtual environment and installs on first use.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
CONFIG  ?= smoke
OUT     ?=
ARGS    ?=

.PHONY: run test test-x64 bench bench-quick clean video-deps

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[test]"
	touch $(STAMP)

# `make run [CONFIG=NAME|PATH] [OUT=DIR] [ARGS="--generations 3 ..."]`: a second `make run` replaces the
# smoke result of the first; any other CONFIG, or an OUT, refuses a folder that holds a result (continue it
# with ARGS=--resume, replace it with ARGS=--overwrite)
RUN_FLAGS = $(if $(OUT),--out $(OUT),$(if $(filter smoke,$(CONFIG)),$(if $(findstring --resume,$(ARGS)),,--overwrite),)) $(ARGS)

run: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/neuromech run $(CONFIG) $(RUN_FLAGS)

# two workers: XLA compiles on one core, and compiling is most of the suite's time
# then the replay and regression tests once per XLA:CPU vector ISA: float32 results differ in their last
# bits between ISAs, and a committed gait must run on every host, not on the bits of one (docs/model.md);
# the three run side by side, one process each: their time is mostly single-threaded compiling
ISAS    := SSE4_2 AVX AVX2
test: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/python -m pytest -q -n 2 --dist loadgroup tests
	d=$$(mktemp -d); for isa in $(ISAS); do \
	  ( JAX_PLATFORMS=cpu XLA_FLAGS=--xla_cpu_max_isa=$$isa $(BIN)/python -m pytest -q -p no:xdist -m isa tests \
	    > $$d/$$isa.log 2>&1; echo $$? > $$d/$$isa.rc ) & done; wait; rc=0; \
	for isa in $(ISAS); do echo "== XLA_FLAGS=--xla_cpu_max_isa=$$isa"; cat $$d/$$isa.log; \
	  r=$$(cat $$d/$$isa.rc 2>/dev/null || echo 1); [ "$$r" = 0 ] || rc=$${r:-1}; done; rm -rf $$d; exit $$rc

test-x64: $(STAMP)
	JAX_PLATFORMS=cpu JAX_ENABLE_X64=1 $(BIN)/python -m pytest -q -n 2 --dist loadgroup tests

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_step.py

bench-quick: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/python benchmarks/bench_step.py --quick

# headless rendering and mp4 encoding for `neuromech replay --video` (docs/figures.md): the OSMesa
# software OpenGL library (CPU machines; GPU machines use EGL) and the `video` extra (imageio-ffmpeg)
video-deps: $(STAMP)
	apt-get install -y libosmesa6 || (apt-get update && apt-get install -y libosmesa6)
	$(BIN)/pip install -q -e ".[test,video]"

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
