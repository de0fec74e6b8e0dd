# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export NUMBA_CACHE_DIR ?= $(CURDIR)/.numba_cache

.PHONY: venv demo test bench lint proto clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/ambguard demo

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m bench

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# Regenerate the committed protobuf code from bus/ambguard.proto.
proto: $(STAMP)
	$(PY) -m pip install --quiet -e '.[dev]'
	$(PY) -m grpc_tools.protoc -Ibus --python_out=bus --pyi_out=bus bus/ambguard.proto

clean:
	rm -rf $(VENV) .numba_cache .pytest_cache build *.egg-info
