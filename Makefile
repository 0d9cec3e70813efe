# Set-up and everyday commands. Both `run` and `test` create or reuse .venv.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test venv speed clean-cache clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

# The main job: render the default scene (Cornell box) to out/cornell.
run: $(STAMP)
	$(BIN)/pic render --scene cornell --view main --spp 64 --out out/cornell

test: $(STAMP)
	$(BIN)/python -m pytest -q

speed: $(STAMP)
	$(BIN)/pic speed

# numba's cache misses changes to functions imported from other files.
clean-cache:
	$(BIN)/pic cache --clear || find . -name '*.nbi' -o -name '*.nbc' | xargs rm -f

clean: clean-cache
	rm -rf out
