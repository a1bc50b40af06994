# usdibl: `make demo` runs the main job on built-in sample data; `make test` runs the tests.
# Both bootstrap idempotently on a fresh Debian 12 machine: apt packages if missing, a .venv,
# and an editable install of usdibl with its native core.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.usdibl-installed
APT_PKGS := g++ make python3-venv python3-dev libopenvdb-dev libboost-iostreams-dev libopenvdb-tools
DEMO_OUT ?= demo-out
NATIVE_SRC := $(wildcard src/native/*.cpp src/native/*.h src/native/*.map)

.PHONY: all bootstrap apt demo test bench schemas clean interop

all: test

apt:
	@missing=""; for p in $(APT_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "usdibl: installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(STAMP): pyproject.toml CMakeLists.txt $(NATIVE_SRC) schemas/plugInfo.json | $(VENV)/bin/python
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

bootstrap: apt $(STAMP)

demo: bootstrap
	$(VENV)/bin/usdibl demo -o $(DEMO_OUT)

test: bootstrap
	$(PY) -m pytest -q tests

bench: bootstrap
	$(VENV)/bin/usdibl bench all -o docs/bench

schemas: bootstrap
	cd schemas && ../$(PY) -m pxr.Usd.usdGenSchema schema.usda . && ../$(PY) ../tools/fix_pluginfo.py plugInfo.json

clean:
	rm -rf build $(DEMO_OUT) .pytest_cache

# make interop: proof that real renderers consume the layers (tools/interop/, docs/interop.md).
# Hydra Storm (headless, Mesa llvmpipe through EGL) and Blender's USD import + Cycles, both from
# Blender's bpy wheel in a separate .venv-interop (Python 3.11, numpy<2: never in .venv), compared
# with usdibl_hydra in .venv. Downloads about 400 MB once (the bpy wheel); EXRs in build/interop.
# Two parts: the temporal dome layer (docs/interop/*.png, docs/interop/report.json) and the spatial
# stage's layers through a camera inside the room (docs/interop/spatial/, the "Spatial layers"
# section of docs/interop.md); each part replaces only its own outputs. `make interop-spatial`
# runs the spatial part alone. The spatial views include the RectLight encodings of method.md
# section 4 (their normalised light textures are written in build/interop/spatial/lights_B).
INTEROP_PYTHON ?= $(shell command -v /usr/bin/python3.11 || command -v python3.11)
INTEROP_VENV := .venv-interop
INTEROP_PY := $(INTEROP_VENV)/bin/python
INTEROP_STAMP := $(INTEROP_VENV)/.usdibl-interop-installed
INTEROP_APT := libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libopengl0 libglx0 libx11-6 libxext6 \
	libxrender1 libxfixes3 libxi6 libxkbcommon0 libsm6 libice6 python3.11-venv
INTEROP_LAYER ?= $(DEMO_OUT)/temporal/temporal.usda
INTEROP_WORK := build/interop
INTEROP_WIDTH ?= 256
INTEROP_SPP ?= 512
INTEROP_SPATIAL_LAYER ?= $(DEMO_OUT)/spatial/spatial.usda
INTEROP_SPATIAL_WORK := $(INTEROP_WORK)/spatial
INTEROP_SPATIAL_DOCS := docs/interop/spatial
INTEROP_SPATIAL_WIDTH ?= 320
INTEROP_SPATIAL_SPP ?= 128
INTEROP_SPATIAL_CYCLES_SPP ?= 64

# shell fragments of the two recipes (one line each once make joins the continuations)
INTEROP_ENV_SH = \
	missing=""; for p in $(INTEROP_APT); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "interop: installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi; \
	if [ ! -f $(INTEROP_STAMP) ]; then \
	  echo "interop: creating $(INTEROP_VENV) with Blender's bpy 5.0 wheel (about 400 MB download, 1 GB on disk)"; \
	  rm -rf $(INTEROP_VENV); $(INTEROP_PYTHON) -m venv $(INTEROP_VENV); echo '*' > $(INTEROP_VENV)/.gitignore; \
	  $(INTEROP_PY) -m pip install -q --upgrade pip; \
	  $(INTEROP_PY) -m pip install -q 'bpy==5.0.*' 'numpy<2'; \
	  touch $(INTEROP_STAMP); \
	fi
INTEROP_SPATIAL_SH = \
	if [ ! -f $(INTEROP_SPATIAL_LAYER) ]; then \
	  echo "interop: no spatial layer at $(INTEROP_SPATIAL_LAYER): spatial part skipped (run make demo, which writes it, or pass INTEROP_SPATIAL_LAYER=path/to/spatial.usda)"; \
	else \
	  s0=$$(date +%s); \
	  rm -rf $(INTEROP_SPATIAL_WORK); mkdir -p $(INTEROP_SPATIAL_WORK) $(INTEROP_SPATIAL_DOCS); \
	  rm -f $(INTEROP_SPATIAL_DOCS)/*.png $(INTEROP_SPATIAL_DOCS)/report.json; \
	  $(PY) tools/interop/scene.py room-views --layer $(INTEROP_SPATIAL_LAYER) --out $(INTEROP_SPATIAL_WORK)/views.json; \
	  $(INTEROP_PY) tools/interop/storm.py --layer $(INTEROP_SPATIAL_LAYER) --room-views $(INTEROP_SPATIAL_WORK)/views.json --out $(INTEROP_SPATIAL_WORK)/storm --width $(INTEROP_SPATIAL_WIDTH); \
	  $(INTEROP_PY) tools/interop/cycles.py --layer $(INTEROP_SPATIAL_LAYER) --room-views $(INTEROP_SPATIAL_WORK)/views.json --out $(INTEROP_SPATIAL_WORK)/cycles --width $(INTEROP_SPATIAL_WIDTH) --spp $(INTEROP_SPATIAL_CYCLES_SPP); \
	  $(PY) tools/interop/compare.py --layer $(INTEROP_SPATIAL_LAYER) --room-views $(INTEROP_SPATIAL_WORK)/views.json --work $(INTEROP_SPATIAL_WORK) --docs $(INTEROP_SPATIAL_DOCS) --md docs/interop.md --spp $(INTEROP_SPATIAL_SPP); \
	  echo "interop: wrote the spatial section of docs/interop.md, $(INTEROP_SPATIAL_DOCS)/report.json and $$(ls $(INTEROP_SPATIAL_DOCS)/*.png | wc -l) PNGs (EXRs in $(INTEROP_SPATIAL_WORK)) in $$(( $$(date +%s) - s0 )) s"; \
	fi

.PHONY: interop-spatial

interop: bootstrap
	@set -e -o pipefail; start=$$(date +%s); \
	$(INTEROP_ENV_SH); \
	[ -f $(INTEROP_LAYER) ] || $(MAKE) --no-print-directory demo; \
	rm -rf $(INTEROP_WORK)/storm $(INTEROP_WORK)/cycles $(INTEROP_WORK)/hydra; mkdir -p $(INTEROP_WORK) docs/interop; \
	rm -f docs/interop/*.png docs/interop/report.json; \
	$(INTEROP_PY) tools/interop/storm.py --layer $(INTEROP_LAYER) --out $(INTEROP_WORK)/storm --width $(INTEROP_WIDTH); \
	$(INTEROP_PY) tools/interop/cycles.py --layer $(INTEROP_LAYER) --out $(INTEROP_WORK)/cycles --width $(INTEROP_WIDTH); \
	$(PY) tools/interop/compare.py --layer $(INTEROP_LAYER) --work $(INTEROP_WORK) --docs docs/interop --md docs/interop.md --spp $(INTEROP_SPP); \
	echo "interop: wrote docs/interop.md, docs/interop/report.json and $$(ls docs/interop/*.png | wc -l) PNGs (EXRs in $(INTEROP_WORK)) in $$(( $$(date +%s) - start )) s"; \
	$(INTEROP_SPATIAL_SH); \
	echo "interop: done in $$(( $$(date +%s) - start )) s"

interop-spatial: bootstrap
	@set -e -o pipefail; \
	$(INTEROP_ENV_SH); \
	$(INTEROP_SPATIAL_SH)
