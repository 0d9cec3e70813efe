# Set-up and everyday commands. Both `run` and `test` create or reuse .venv.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test venv speed metric-pooled clean-cache clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

# The main job: the viewer on the office scene (docs/viewer.md). Without a display it prints
# one line naming the headless commands (pic render, pic bench) and exits with status 2.
run: $(STAMP)
	$(BIN)/pic view --scene office --view 3

test: $(STAMP)
	$(BIN)/python -m pytest -q --durations=25

speed: $(STAMP)
	$(BIN)/pic speed

# The pooled metric set from scratch (metric/README.md): machine-observer rankings of every
# shipped view and 8 material variants, 5 subjects (about 11 minutes on two cores; cached renders are
# reused), then the pooled fit and its held-out-scene validation.
metric-pooled: $(STAMP)
	$(BIN)/pic observe --scenes office kitchen cornell-glossy cornell --variants 8 --subjects 5 \
		--spp 16 --res 64x64 --out assets/metric/observations
	$(BIN)/pic calibrate --pool assets/metric/observations --out assets/metric/pooled.toml \
		--validate --out-md metric/validation.md

# numba's cache misses changes to functions imported from other files.
clean-cache:
	$(BIN)/pic cache --clear || find . -name '*.nbi' -o -name '*.nbc' | xargs rm -f

clean: clean-cache
	rm -rf out
