# Set-up and entry points. `make demo` and `make test` work on a fresh clone: they create the
# venv, install the pinned packages (requirements.lock) and the Debian package libusb-1.0-0 that
# open3d needs when it is missing; `make test` also installs chromium (the report view's check).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test setup bench clean-venv chromium

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  echo "installing libusb-1.0-0 (needed by open3d)"; \
	  if [ "$$(id -u)" = 0 ]; then apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	  else sudo apt-get update -qq && sudo apt-get install -y -qq libusb-1.0-0 >/dev/null; fi; \
	fi
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check -c requirements.lock -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/workflow run projects/demo/project.yaml

# lint-imports first: the import contracts of pyproject.toml ([tool.importlinter]); --no-cache,
# since a cache built before a package was added reports stale results
# headless Chromium for tests/test_texture_stage.py's screenshot of the report's interactive 3D
# view (issue 16: checked in a real browser); best effort: without it that one test skips
chromium:
	@if ! command -v chromium >/dev/null 2>&1; then \
	  echo "installing chromium (the report view's browser check)"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi; \
	  ( $$SUDO apt-get update -qq && \
	    $$SUDO apt-get install -y -qq --no-install-recommends chromium >/dev/null ) || \
	  echo "chromium could not be installed: tests/test_texture_stage.py's browser check will skip"; \
	fi

test: $(STAMP) chromium
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/bench_match.py

clean-venv:
	rm -rf $(VENV)
