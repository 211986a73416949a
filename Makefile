# icm3d: `make demo` and `make test` set everything up on first use (a .venv in this folder).
# Needs Python >= 3.11 with venv, and root or sudo once for the system library libusb-1.0 (Open3D).

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.icm3d-installed
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
OUT    ?= out/demo

.PHONY: setup demo test test-fast clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@# Open3D needs libusb-1.0 at import time; Debian's python3 needs python3-venv for venvs.
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then \
	  echo "installing libusb-1.0-0 (needed by Open3D)"; \
	  $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq libusb-1.0-0; fi
	@if ! $(PYTHON) -c 'import ensurepip, venv' 2>/dev/null; then \
	  echo "installing python3-venv"; \
	  $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq python3-venv; fi
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	@# torch first, pinned: the CPU build; a loose pin would pull a multi-GB CUDA build.
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[test,las,e57]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/icm3d info examples/room.ply
	$(BIN)/icm3d segment examples/room.ply -o $(OUT) --overwrite --preview
	$(BIN)/icm3d evaluate $(OUT) --gt examples --exclude-classes wall,floor,ceiling
	@echo "outputs: $(OUT)/room.icm3d.ply, room.icm3d.json, room.icm3d.png"

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

clean:
	rm -rf $(VENV) out
