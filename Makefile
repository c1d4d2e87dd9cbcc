# Twist Refiner: set-up, tests on Blender 4.2 / 4.5 / 5.0, extension build, demo, benchmarks.
#
#   make demo    refine the built-in example clip headlessly (sets up what it needs)
#   make test    lint, pure-numpy tests, then the Blender tests on bpy 4.2, 4.5 and 5.0
#   make lint    ruff check and ruff format --check (settings in pyproject.toml)
#   make build   dist/twist_refiner-0.1.0.zip, built and validated by Blender's own tool
#
# Each venv is made once, in a cache folder outside the repository (.venvs is a link to it), so a
# second clone or a second run on the same machine reuses it; a stamp file inside a venv makes later
# runs skip pip entirely.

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
BPY_PYS := $(PY42) $(PY45) $(PY50)

# The stamp's name changes with what a venv holds, so a change of packages reinstalls it.
STAMP := .installed-1
CORE_STAMP := $(VENVS)/core/$(STAMP)
STAMP42 := $(VENVS)/bpy42/$(STAMP)
STAMP45 := $(VENVS)/bpy45/$(STAMP)
STAMP50 := $(VENVS)/bpy501/$(STAMP)

.PHONY: setup lint test test-core test-4.2 test-4.5 test-5.0 build validate demo bench clean

setup: $(CORE_STAMP) $(STAMP42) $(STAMP45) $(STAMP50)

# $(call venv,DIR,PACKAGES): create DIR (if missing) and install PACKAGES plus the test tools.
venv = test -x $(1)/bin/python || $(PYTHON) -m venv $(1); \
	$(1)/bin/python $(PIP_INSTALL) $(2) $(TEST_DEPS) && touch $(1)/$(STAMP)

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
test-4.2: $(STAMP42)
	@$(call pytest,Blender 4.2,$(PY42),tests/blender)
test-4.5: $(STAMP45)
	@$(call pytest,Blender 4.5,$(PY45),tests/blender)
test-5.0: $(STAMP50)
	@$(call pytest,Blender 5.0,$(PY50),tests/blender)

# Every run goes ahead even when an earlier one failed (-k); the result fails if any did.
test: setup
	@$(MAKE) --no-print-directory -k lint test-core test-4.2 test-4.5 test-5.0 || \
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

clean:
	rm -rf build dist .pytest_cache .hypothesis
