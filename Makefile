# Two commands on a fresh machine: `make hopper-pr` (the main job) and `make test`.
# Each creates or updates .venv first: CUDA jax where an NVIDIA GPU answers, CPU jax elsewhere.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.arjax-installed
ARGS ?=

# A persistent XLA cache makes the second run of anything skip its compiles.
export JAX_COMPILATION_CACHE_DIR ?= $(or $(TMPDIR),/tmp)/arjax-jax-cache
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS ?= 0
# Without a size limit JAX writes cache entries unlocked, and a second process (a pytest-xdist worker, a
# second run) can read one half-written and abort; with a limit it takes a file lock around every read
# and write. 8 GiB never evicts in practice.
export JAX_COMPILATION_CACHE_MAX_SIZE ?= 8589934592
export PYTHONUNBUFFERED := 1

ENV ?= hopper

.PHONY: venv hopper-pr fair demo test bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then \
		$(PY) -m pip install -q -e '.[dev,cuda]'; \
	else \
		$(PY) -m pip install -q -e '.[dev]'; \
	fi
	touch $@

venv: $(STAMP)

# PR-MDP, alpha 0.1, N 10, parameter noise (the paper's best PR setting). `auto` picks the `fast`
# preset on a GPU and the CPU-sized one elsewhere (with a warning). Re-running resumes the same run.
# Six line-search iterations: Hopper's next states were the shipped solver's bit for bit on the states
# checked, and a GPU trains 1.29-1.33x the updates per second (docs/benchmarks-log.md).
hopper-pr: venv
	$(PY) -m arjax.train --env hopper --method pr --alpha 0.1 --ratio 10 --exploration param \
		--preset auto --ls-iterations 6 --out runs/hopper-pr --resume $(ARGS)

# The fair comparison on one domain (`make fair ENV=walker2d`): its four programs two at once on one GPU, at the
# preset and solver iterations that DDPG's schedule was searched at (elsewhere the command says so and stops).
fair: venv
	$(PY) -m experiments.fair --envs $(ENV) --preset auto --ls-iterations 6 --concurrent --eval-inline \
		--out results/fair --runs runs/fair $(ARGS)

# InvertedPendulum under PR (OU noise) on 2 CPU cores, about a minute.
demo: venv
	$(PY) -m arjax.train --preset cpu --env inverted_pendulum --method pr --alpha 0.1 --ratio 2 --exploration ou \
		--rounds-per-step 4 --num-envs 4 --batch-size 128 --learning-starts 400 \
		--steps 20000 --steps-per-epoch 100 --eval-every 2 --eval-envs 4 --out runs/demo --resume $(ARGS)

# pytest on 2 workers; a test whose worker crashed (jaxlib's CPU executable serialization has aborted one
# now and then) runs once more, a failing test never does (tests/suite.py).
test: venv
	JAX_PLATFORMS=cpu $(PY) tests/suite.py $(ARGS)

bench: venv
	$(PY) -m arjax.bench --tabular $(ARGS)

clean:
	rm -rf $(VENV) runs
