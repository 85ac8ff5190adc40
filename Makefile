# `make test` and `make demo` do all the set-up on a fresh clone.
# torch is installed first, pinned to the CPU build that these machines hold locally: a bare
# `pip install torch` would pull a multi-GB CUDA build. Override with TORCH_SPEC=... elsewhere.
PYTHON ?= python3
VENV ?= .venv
TORCH_SPEC ?= torch==2.13.0
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test lint demo bench clean

install: $(STAMP)

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet -e '.[dev,render,viz,mmengine,docs,export]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .

# One torch thread unless OMP_NUM_THREADS says otherwise: the suite's tensors are small, and on
# the 2-core development machine one thread ran it in 14 min 20 s against 16-19 min with two.
test: lint
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} $(BIN)/pytest

demo: $(STAMP)
	$(BIN)/prgcn demo

bench: $(STAMP)
	$(BIN)/prgcn bench

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache .hypothesis
