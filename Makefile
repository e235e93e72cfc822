# Whitted: make demo, make test. Everything runs from the .venv that `make setup` builds.
PYTHON3 ?= python3
VENV := .venv
PY := $(VENV)/bin/python
BLENDER_EXT := $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py
VERSION := $(shell sed -n 's/^version = "\(.*\)"/\1/p' blender_manifest.toml)
EMBREEX := 4.4.0.post1
# Blender platform -> pip platform tag of the embreex wheels listed in blender_manifest.toml
WHEEL_PLATFORMS := manylinux_2_28_x86_64 win_amd64 macosx_13_0_arm64 macosx_13_0_x86_64
PLATFORMS := linux_x64 windows_x64 macos_arm64 macos_x64
ZIPS := $(foreach p,$(PLATFORMS),dist/whitted-$(VERSION)-$(p).zip)
SOURCES := blender_manifest.toml __init__.py $(wildcard addon/*.py tracer/*.py)

.PHONY: setup extension test demo compare bench clean

setup: $(VENV)/.setup-stamp

$(VENV)/.setup-stamp: requirements-dev.txt
	test -x $(PY) || $(PYTHON3) -m venv $(VENV)
	$(PY) -m pip install --quiet -r requirements-dev.txt
	touch $@

# Blender extension zips, one per platform, built and validated with Blender's own builder.
extension: $(ZIPS)

wheels/.stamp: blender_manifest.toml | setup
	mkdir -p wheels
	for platform in $(WHEEL_PLATFORMS); do for python in 3.11 3.13; do \
	  $(PY) -m pip download --quiet --no-deps --only-binary=:all: --python-version $$python \
	    --platform $$platform --dest wheels embreex==$(EMBREEX) || exit 1; done; done
	for wheel in $$(sed -n 's|^ *"\./wheels/\(.*\.whl\)",*|\1|p' blender_manifest.toml); do \
	  test -f wheels/$$wheel || { echo "missing wheels/$$wheel (named in blender_manifest.toml)"; exit 1; }; done
	touch $@

$(ZIPS) &: $(SOURCES) wheels/.stamp | setup
	rm -f $(ZIPS)
	mkdir -p dist
	$(PY) $(BLENDER_EXT) build --source-dir . --output-dir dist --split-platforms
	for zip in $(ZIPS); do $(PY) $(BLENDER_EXT) validate $$zip || exit 1; done

# numpy's RuntimeWarnings (invalid values, overflow) fail the tests: in Blender they would print in the user's console
test: setup extension
	$(PY) -m pytest -W error::RuntimeWarning tests

# Builds the demo scene with bpy, renders out/demo.png and out/demo_depth_strip.png through Blender.
demo: setup extension
	$(PY) scripts/demo.py --zip dist/whitted-$(VERSION)-linux_x64.zip --out out

# Parity scenes rendered by Cycles (Whitted's light paths, 2048 and 64 samples, cached in out/compare/cache)
# and by WHITTED; writes out/compare/index.html, report.md and a strip per scene.
compare: setup extension
	$(PY) scripts/compare/run.py --zip dist/whitted-$(VERSION)-linux_x64.zip --out out/compare

# Every benchmark scene through Blender with WHITTED and Cycles 64 spp, one process each: table + out/bench.json.
# BENCH_ROUNDS=2 renders the list twice over and keeps each scene's fastest renders (the machine drifts).
# BENCH_ARGS passes more flags to scripts/bench/run.py, e.g. "--references --scenes glass_suzanne_1m".
BENCH_ROUNDS ?= 1
BENCH_ARGS ?=
bench: setup extension
	$(PY) scripts/bench/run.py --zip dist/whitted-$(VERSION)-linux_x64.zip --out out --rounds $(BENCH_ROUNDS) $(BENCH_ARGS)

clean:
	rm -rf dist wheels out build .pytest_cache
