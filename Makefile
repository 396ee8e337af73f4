# Two commands: `make demo` and `make test`. Each bootstraps .venv itself.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test bench lint venv clean sysdeps

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --disable-pip-version-check --upgrade pip
	@$(PY) -m pip install -q --disable-pip-version-check -e '.[dev,train]'
	@touch $(STAMP)

venv: $(STAMP)

test: $(STAMP) sysdeps
	$(PY) -m pytest -q

demo: $(STAMP)
	$(PY) -m services.demo

bench: $(STAMP)
	$(PY) -m pip install -q --disable-pip-version-check -e '.[bench]'
	$(PY) -m tests.benchmarks.run

# Debian packages the tests need (.ci/apt-packages): installed when missing, as root or via sudo.
sysdeps:
	@missing=$$(grep -v '^\s*#' .ci/apt-packages | while read -r p; do \
	  [ -z "$$p" ] || dpkg -s "$$p" >/dev/null 2>&1 || echo "$$p"; done); \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi; \
	  echo "installing Debian packages: $$missing"; \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq --no-install-recommends $$missing; \
	fi

lint: $(STAMP)
	$(VENV)/bin/ruff check common services simulators tests

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
