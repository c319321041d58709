# Set-up and the main jobs. `make demo` and `make test` are all a new user needs.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    := out/demo

.PHONY: install demo test bench lint clean recordings

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/pipeline inspect recordings/sim/session_00.mcap recordings/sim/session_00.bag
	$(BIN)/pipeline ingest recordings/sim/session_00.bag --map recordings/sim/topic_map.toml --out $(OUT)/ingested_bag
	$(BIN)/pipeline ingest recordings/sim/*.mcap --map recordings/sim/topic_map.toml --out $(OUT)/ingested
	$(BIN)/pipeline segment $(OUT)/ingested --out $(OUT)/demos
	$(BIN)/pipeline build $(OUT)/demos --out $(OUT)/library --kernel-neighbors 3 --timing local
	$(BIN)/pipeline synthesize $(OUT)/library --goal 3.1,1.25 --out $(OUT)/throw_3.1_1.25.mcap
	$(BIN)/pipeline simulate --grid 0.5 --out $(OUT)/designed
	$(BIN)/pipeline build $(OUT)/designed --out $(OUT)/designed_library
	$(BIN)/pipeline synthesize $(OUT)/designed_library --goal 3.1,1.25 --out $(OUT)/designed_throw_3.1_1.25.mcap
	@echo "demo outputs in $(OUT)/: ingested/report.md, demos/report.md, library/, throw_3.1_1.25.mcap (opens in Foxglove)"

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/pipeline benchmark speed --out reports/bench.json
	$(BIN)/pipeline benchmark ingest --out reports/bench.json
	$(BIN)/pipeline benchmark ik --out reports/bench.json
	$(BIN)/pipeline benchmark ude2007 --out reports/ude2007

lint: $(STAMP)
	$(BIN)/ruff check pipeline tests
	$(BIN)/ruff format --check pipeline tests
	$(BIN)/mypy

recordings: $(STAMP)
	$(BIN)/pipeline simulate --grid 0.5 --as-recording --rate 250 --throws-per-file 9 --misses 1 --bag-files 1 --out recordings/sim

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
