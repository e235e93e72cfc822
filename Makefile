# Whitted: make demo, make test. Everything runs from the .venv that `make setup` builds (Blender 5.0); the
# add-on tests also run on Blender 4.2 LTS and the newest Blender, each in a virtual environment of its own.
VENV := .venv
PY := $(VENV)/bin/python
BLENDER_EXT := $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py
VERSION := $(shell sed -n 's/^version = "\(.*\)"/\1/p' blender_manifest.toml)
PLATFORMS := linux_x64 windows_x64 macos_arm64 macos_x64
ZIPS := $(foreach p,$(PLATFORMS),dist/whitted-$(VERSION)-$(p).zip)
SOURCES := blender_manifest.toml __init__.py $(wildcard addon/*.py tracer/*.py)

# The Blenders `make test` runs the add-on tests on: each the registry's bpy module, with its own Python,
# numpy and numba, in a virtual environment of its own (requirements-blender-*.txt; 5.0 is .venv itself).
BLENDERS := 4.2 5.0 5.3
VENV_4.2 := .venv-4.2
VENV_5.0 := $(VENV)
VENV_5.3 := .venv-5.3
PYTHON_4.2 := 3.11
PYTHON_5.0 := 3.11
PYTHON_5.3 := 3.13
REQUIREMENTS_4.2 := requirements-blender-4.2.txt
REQUIREMENTS_5.0 := requirements-dev.txt
REQUIREMENTS_5.3 := requirements-blender-5.3.txt
# `make test BLENDER=4.2` (or "4.2 5.3") runs the add-on tests on those alone, without the tracer tests. Only
# a BLENDER given on the command line counts: many people export BLENDER=/path/to/blender.
ifeq ($(origin BLENDER),command line)
TEST_BLENDERS := $(BLENDER)
ifneq ($(filter-out $(BLENDERS),$(BLENDER)),)
$(error BLENDER=$(BLENDER): the tested Blenders are $(BLENDERS))
endif
else
TEST_BLENDERS := $(BLENDERS)
TEST_TRACER := test-tracer
endif

.PHONY: setup extension test test-tracer $(addprefix test-blender-,$(BLENDERS)) demo compare bench clean

setup: $(VENV)/.setup-stamp

# One virtual environment per Blender, built once and reused: find_python.sh finds the Python it needs or
# says what to install.
define blender_environment
$$(VENV_$(1))/.setup-stamp: $$(REQUIREMENTS_$(1)) requirements-test.txt
	test -x $$(VENV_$(1))/bin/python || { python=$$$$(scripts/find_python.sh $$(PYTHON_$(1))) && \
	  $$$$python -m venv $$(VENV_$(1)); }
	$$(VENV_$(1))/bin/python -m pip install --quiet -r $$(REQUIREMENTS_$(1))
	touch $$@
endef
$(foreach blender,$(BLENDERS),$(eval $(call blender_environment,$(blender))))

# Blender extension zips, one per platform, built and validated with Blender's own builder.
extension: $(ZIPS)

wheels/.stamp: blender_manifest.toml scripts/download_wheels.py | setup
	$(PY) scripts/download_wheels.py --manifest blender_manifest.toml --dest wheels
	touch $@

# The Linux zip also carries the kernels, compiled by the bpy module of each Python line it has wheels for
# (3.11: Blender 4.2-5.0, 3.13: 5.1 and later), so its first render after installing loads them
# (scripts/kernel_cache.py; other platforms' zips compile on their first render).
$(ZIPS) &: $(SOURCES) wheels/.stamp scripts/kernel_cache.py | setup $(VENV_5.3)/.setup-stamp
	rm -f $(ZIPS)
	mkdir -p dist
	$(PY) $(BLENDER_EXT) build --source-dir . --output-dir dist --split-platforms
	$(PY) scripts/kernel_cache.py dist/whitted-$(VERSION)-linux_x64.zip --python $(PY) \
	  --python $(VENV_5.3)/bin/python
	for zip in $(ZIPS); do $(PY) $(BLENDER_EXT) validate $$zip || exit 1; done

# The tracer tests once (.venv), then the add-on tests on each Blender, the extension installed from the linux
# zip. numpy's RuntimeWarnings (invalid values, overflow) fail the tests: in Blender they would print in the
# user's console.
PYTEST := -m pytest -W error::RuntimeWarning
# Every environment is set up first, so that a missing Python says so before any test runs.
test: $(foreach blender,$(TEST_BLENDERS),$(VENV_$(blender))/.setup-stamp) extension $(TEST_TRACER) \
      $(addprefix test-blender-,$(TEST_BLENDERS))

test-tracer: setup
	$(PY) $(PYTEST) tests/tracer

# WHITTED_BLENDER tells the tests which Blender they are meant to run on (they fail on another one).
.SECONDEXPANSION:
$(addprefix test-blender-,$(BLENDERS)): test-blender-%: $$(VENV_$$*)/.setup-stamp extension
	@echo "== add-on tests on Blender $* ($(VENV_$*))"
	WHITTED_BLENDER=$* $(VENV_$*)/bin/python $(PYTEST) tests/addon

# Builds the demo scene with bpy, renders out/demo.png and out/demo_depth_strip.png through Blender.
demo: setup extension
	$(PY) scripts/demo.py --zip dist/whitted-$(VERSION)-linux_x64.zip --out out

# Parity scenes rendered by Cycles (Whitted's light paths: 2048 samples, cached in out/compare/cache; 64 samples,
# rendered again each run to race Whitted) and by WHITTED; writes out/compare/index.html, report.md and strips.
compare: setup extension
	$(PY) scripts/compare/run.py --zip dist/whitted-$(VERSION)-linux_x64.zip --out out/compare

# Every benchmark scene through Blender with WHITTED and Cycles 64 spp, one process each: table + out/bench.json.
# BENCH_ROUNDS=2 renders the list twice over and keeps each scene's fastest renders (the machine drifts).
# BENCH_ARGS passes more flags to scripts/bench/run.py, e.g. "--references --scenes glass_suzanne_1m".
# Each scene is also rendered with the zip of git commit BENCH_BASELINE (default: the last numpy tracer, before
# the compiled kernels), and with this zip at that tracer's ray-tree limits (the same image), for the speed-up
# column; BENCH_BASELINE= (empty) leaves both out.
BENCH_ROUNDS ?= 1
BENCH_ARGS ?=
BENCH_BASELINE ?= cd87ae5
bench: setup extension
	$(PY) scripts/bench/run.py --zip dist/whitted-$(VERSION)-linux_x64.zip --out out --rounds $(BENCH_ROUNDS) \
	  $(if $(BENCH_BASELINE),--baseline-zip $$($(PY) scripts/bench/baseline_zip.py --ref $(BENCH_BASELINE))) \
	  $(BENCH_ARGS)

clean:
	rm -rf dist wheels out build .pytest_cache
