# Twist Refiner: set-up, tests on Blender 4.2 to 5.2, extension build, demo, benchmarks.
#
#   make demo         refine the built-in example clip headlessly (sets up what it needs)
#   make test         everything below: lint, numpy tests, bpy 4.2 / 4.5 / 5.0 / 5.2, real binaries, window
#   make lint         ruff check and ruff format --check (settings in pyproject.toml)
#   make test-package pip install of the repository into a fresh venv, the twist-refiner command
#   make test-dask    a real Dask scheduler and two workers running the command's files
#   make test-app     the real Blender binaries (Debian's 4.3.2 and 5.2.2 LTS, or BLENDER=/path/to/blender)
#   make test-5.2     the Blender tests on the bpy 5.2 module (Python 3.13, inside the trixie root)
#   make test-window  Blender's full UI under Xvfb, driven with real mouse and key events
#   make roots        build the Debian roots that hold those binaries (done by the targets above)
#   make build        dist/twist_refiner-0.1.0.zip, built and validated by Blender's own tool
#
# Each venv is made once, in a cache folder outside the repository (.venvs is a link to it), so a
# second clone or a second run on the same machine reuses it; a stamp file inside a venv makes later
# runs skip pip entirely. The Debian roots live in the same cache (tools/blender_roots.sh, stamped and
# locked the same way).

PYTHON ?= python3.11
CACHE  ?= $(or $(XDG_CACHE_HOME),$(HOME)/.cache)/twist_refiner
VENVS  := .venvs
PIP_INSTALL = -m pip install --quiet --disable-pip-version-check
TEST_DEPS := pytest hypothesis

CORE_PY := $(VENVS)/core/bin/python
RUFF    := $(VENVS)/core/bin/ruff
PY42    := $(VENVS)/bpy42/bin/python
PY45    := $(VENVS)/bpy45/bin/python
PY50    := $(VENVS)/bpy501/bin/python
DASK_PY := $(VENVS)/dask/bin/python
BPY_PYS := $(PY42) $(PY45) $(PY50)

# The stamp's name changes with what a venv holds, so a change of packages reinstalls it.
STAMP := .installed-1
CORE_STAMP := $(VENVS)/core/$(STAMP)
STAMP42 := $(VENVS)/bpy42/$(STAMP)
STAMP45 := $(VENVS)/bpy45/$(STAMP)
STAMP50 := $(VENVS)/bpy501/$(STAMP)
DASK_VERSION := 2026.8
DASK_STAMP := $(VENVS)/dask/$(STAMP)-distributed-$(DASK_VERSION)

# Real binaries: Debian roots built by tools/blender_roots.sh, run through tools/blender_root.
ROOTS := PYTHON=$(CORE_PY) tools/blender_roots.sh
IN_TRIXIE := tools/blender_root trixie
# The real-binary tests fail, instead of skipping, when a root they need is missing.
REAL_ENV := TWIST_REFINER_ROOTS=required

.PHONY: setup lint test test-core test-package test-dask test-4.2 test-4.5 test-5.0 test-5.2 test-app test-window roots build validate demo \
	bench clean

setup: $(CORE_STAMP) $(STAMP42) $(STAMP45) $(STAMP50)

# $(call venv,DIR,PACKAGES): create DIR (if missing) and install PACKAGES plus the test tools. pip runs
# through the cache's own path, so the scripts it writes name an interpreter every clone has.
venv = test -x $(1)/bin/python || $(PYTHON) -m venv $(1); \
	"$$(cd $(1) && pwd -P)/bin/python" $(PIP_INSTALL) $(2) $(TEST_DEPS) && touch $(1)/$(STAMP)

$(VENVS):
	mkdir -p $(CACHE)/venvs && ln -sfn $(CACHE)/venvs $(VENVS)

$(CORE_STAMP): | $(VENVS)
	$(call venv,$(VENVS)/core,numpy ruff==0.17.5)
$(STAMP42): | $(VENVS)
	$(call venv,$(VENVS)/bpy42,"bpy==4.2.*")
$(STAMP45): | $(VENVS)
	$(call venv,$(VENVS)/bpy45,"bpy==4.5.*")
$(STAMP50): | $(VENVS)
	$(call venv,$(VENVS)/bpy501,"bpy==5.0.1")
# Only the cluster tests use it: Dask's scheduler and workers, without Blender.
$(DASK_STAMP): | $(VENVS)
	$(call venv,$(VENVS)/dask,numpy "distributed==$(DASK_VERSION).*") && touch $@

# $(call pytest,LABEL,PYTHON,TESTS): run pytest; "no tests collected" (exit 5) is a failure too.
pytest = echo "=== $(1): $(3) ($(2)) ==="; \
	$(2) -m pytest $(3); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "*** $(1): no tests collected in $(3)"; fi; \
	if [ $$rc -ne 0 ]; then echo "*** $(1): FAILED (pytest exit code $$rc)"; exit 1; fi

lint: $(CORE_STAMP)
	$(RUFF) check .
	$(RUFF) format --check .

test-core: $(CORE_STAMP)
	@$(call pytest,core (numpy only),$(CORE_PY),tests/core)
# The pip-installed package and its command in a fresh temp venv (needs PyPI), and the command on a terminal.
test-package: $(CORE_STAMP)
	@$(call pytest,package (pip install into a fresh venv),$(CORE_PY),tests/package)
# A real Dask scheduler and two workers on 127.0.0.1, in the Dask venv (made only for this).
test-dask: $(DASK_STAMP)
	@$(call pytest,Dask cluster,$(DASK_PY),tests/cluster)
test-4.2: $(STAMP42)
	@$(call pytest,Blender 4.2,$(PY42),tests/blender)
test-4.5: $(STAMP45)
	@$(call pytest,Blender 4.5,$(PY45),tests/blender)
test-5.0: $(STAMP50)
	@$(call pytest,Blender 5.0,$(PY50),tests/blender)

roots: $(CORE_STAMP)
	@$(ROOTS) trixie sid bpy52

test-5.2: $(CORE_STAMP)
	@$(ROOTS) bpy52
	@$(call pytest,Blender 5.2 (bpy module in the trixie root),$(IN_TRIXIE) /opt/bpy52/bin/python,tests/blender)

# With BLENDER=/path/to/blender the user's own binary is tested instead, and no root is built.
test-app: $(CORE_STAMP)
	@$(if $(BLENDER),echo "=== real Blender: BLENDER=$(BLENDER)",$(ROOTS) trixie sid)
	@$(call pytest,real Blender binaries,$(REAL_ENV) $(CORE_PY),tests/app)

test-window: $(CORE_STAMP)
	@$(if $(BLENDER),echo "=== Blender window: BLENDER=$(BLENDER)",$(ROOTS) trixie sid)
	@$(call pytest,Blender in a window,$(REAL_ENV) $(CORE_PY),tests/window)

# Every run goes ahead even when an earlier one failed (-k); the result fails if any did.
test: setup
	@$(MAKE) --no-print-directory -k lint test-core test-package test-dask test-4.2 test-4.5 test-5.0 test-5.2 test-app test-window || \
		{ echo "*** make test: at least one run failed (see the *** lines above)"; exit 1; }

# Built with the oldest supported Blender's tool; `validate` checks with all three.
build: $(STAMP42)
	$(PY42) tools/build_extension.py --output-dir dist

validate: $(STAMP42) $(STAMP45) $(STAMP50)
	@for py in $(BPY_PYS); do echo "=== $$py"; $$py tools/build_extension.py --validate-only || exit 1; done

demo: $(STAMP45)
	$(PY45) tools/demo.py

bench: setup
	$(CORE_PY) benchmarks/experiment.py
	@for py in $(BPY_PYS); do \
		echo "=== $$py"; \
		$$py benchmarks/operator_speed.py && $$py benchmarks/batch_speed.py || exit 1; \
	done
	$(MAKE) --no-print-directory $(DASK_STAMP)
	$(PY45) benchmarks/library_speed.py

clean:
	rm -rf build dist .pytest_cache .hypothesis
