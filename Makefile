# Set-up and the main jobs. `make demo` and `make test` are all a new user needs.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    := out/demo

.PHONY: install demo test test-fast bench lint fuzz clean recordings browser report-check

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m pipeline.warmup
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/pipeline inspect recordings/sim/session_00.mcap recordings/sim/session_00.bag
	$(BIN)/pipeline ingest recordings/sim/session_00.bag --map recordings/sim/topic_map.toml --out $(OUT)/ingested_bag
	$(BIN)/pipeline ingest recordings/sim/*.mcap --map recordings/sim/topic_map.toml --out $(OUT)/ingested
	$(BIN)/pipeline segment $(OUT)/ingested --out $(OUT)/demos
	$(BIN)/pipeline build $(OUT)/demos --out $(OUT)/library
	$(BIN)/pipeline synthesize $(OUT)/library --goal 3.1,1.25 --out $(OUT)/throw_3.1_1.25.mcap
	$(BIN)/pipeline simulate --grid 0.5 --out $(OUT)/designed
	$(BIN)/pipeline build $(OUT)/designed --out $(OUT)/designed_library
	$(BIN)/pipeline synthesize $(OUT)/designed_library --goal 3.1,1.25 --out $(OUT)/designed_throw_3.1_1.25.mcap
	$(BIN)/pipeline retarget $(OUT)/designed --out $(OUT)/designed_joint
	$(BIN)/pipeline build $(OUT)/designed_joint --out $(OUT)/joint_library
	@echo "# the designed throws are faster than the arm's joints: synthesize refuses them (exit 1) ..."
	-$(BIN)/pipeline synthesize $(OUT)/joint_library --goal 3.1,1.25 --out $(OUT)/joint_throw_3.1_1.25.mcap
	@echo "# ... and writes them, flagged in the metadata, with --allow-over-limits"
	$(BIN)/pipeline synthesize $(OUT)/joint_library --goal 3.1,1.25 --out $(OUT)/joint_throw_3.1_1.25.mcap --allow-over-limits --trajectory-out $(OUT)/joint_throw_3.1_1.25.yaml
	$(BIN)/pipeline inspect recordings/robot/session_00.mcap
	$(BIN)/pipeline ingest recordings/robot/*.mcap --map recordings/robot/topic_map.toml --out $(OUT)/robot_ingested
	$(BIN)/pipeline segment $(OUT)/robot_ingested --out $(OUT)/robot_demos
	$(BIN)/pipeline build $(OUT)/robot_demos --out $(OUT)/robot_library
	$(BIN)/pipeline synthesize $(OUT)/robot_library --goal 3.1,1.25 --out $(OUT)/robot_throw_3.1_1.25.mcap --allow-over-limits
	$(BIN)/pipeline simulate --robot area --out $(OUT)/robot_designed
	$(BIN)/pipeline build $(OUT)/robot_designed --out $(OUT)/robot_feasible_library
	$(BIN)/pipeline synthesize $(OUT)/robot_feasible_library --goal 0.8,0.3 --method constant --out $(OUT)/robot_feasible_throw.mcap --trajectory-out $(OUT)/robot_feasible_throw.yaml
	$(BIN)/pipeline replay recordings/sim/session_00.mcap --map recordings/sim/topic_map.toml --throws $(OUT)/demos --out $(OUT)/recording.rrd
	$(BIN)/pipeline replay $(OUT)/joint_throw_3.1_1.25.mcap --out $(OUT)/joint_throw.rrd
	$(BIN)/pipeline report $(OUT)/demos --benchmark reports/ude2007 --out $(OUT)/report
	@echo ""
	@echo "demo outputs in $(OUT)/:"
	@echo "  report/index.html        report on the shipped recordings (open in a browser; summary.md beside it)"
	@echo "  report/evaluation.mcap   every leave-one-out fold for replay (Foxglove: import report/evaluation.layout.json;"
	@echo "                           Rerun: report/evaluation.rrd); report/next_goals.csv: where to demonstrate next"
	@echo "  recording.rrd            session_00 in 3-D (rerun $(OUT)/recording.rrd)"
	@echo "  joint_throw.rrd          a synthesized joint-space throw with the arm (rerun $(OUT)/joint_throw.rrd)"
	@echo "  throw_3.1_1.25.mcap      synthesized from the recordings (opens in Foxglove)"
	@echo "  robot_throw_3.1_1.25.mcap joint-space throw built from the robot's own joint log (recordings/robot)"
	@echo "  robot_feasible_throw.mcap a throw the arm executes within its joint limits (Foxglove: /markers, /tf, the"
	@echo "                           URDF on /robot_description); robot_feasible_throw.yaml: its FollowJointTrajectory goal"
	@echo "  ingested/, demos/, library/, designed_joint/, robot_demos/ with their report.md"

test: $(STAMP) browser
	$(BIN)/python -m pytest -q -n 2

# The numerical core, the formats and the domain layer without end-to-end runs (seconds).
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" tests/core tests/io tests/domain tests/test_architecture.py tests/test_schemas.py

# The report test opens the page in a real headless Chromium (Debian's package). Installed here when
# missing and this is a Debian/Ubuntu machine run as root (CI); otherwise that one test is skipped.
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	{ if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing chromium for the report's browser test"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) || \
	    echo "could not install chromium: the browser test will be skipped"; \
	  else echo "chromium not found: the report's browser test will be skipped (apt-get install chromium)"; fi; }

# Open the demo's report in headless Chromium: every figure must render (screenshot beside it).
report-check: $(STAMP) browser
	$(BIN)/python -m pipeline.io.browser $(OUT)/report/index.html $(OUT)/report/screenshot.png

bench: $(STAMP)
	$(BIN)/pipeline benchmark speed --out reports/bench.json
	$(BIN)/pipeline benchmark ingest --out reports/bench.json
	$(BIN)/pipeline benchmark ik --out reports/bench.json
	$(BIN)/pipeline benchmark output --out reports/bench.json
	$(BIN)/pipeline benchmark start --out reports/bench.json
	$(BIN)/pipeline ingest recordings/sim/*.mcap --map recordings/sim/topic_map.toml --out out/bench/ingested --force --quiet
	$(BIN)/pipeline segment out/bench/ingested --out out/bench/demos --force
	$(BIN)/pipeline benchmark loo --demos out/bench/demos --out reports/bench.json
	$(BIN)/pipeline benchmark build --out reports/bench.json
	$(BIN)/pipeline benchmark scale --out reports/bench.json
	$(BIN)/pipeline benchmark ude2007 --out reports/ude2007 --profile reports/profile_ude2007.txt --bench reports/bench.json
	$(BIN)/pipeline benchmark flight --out reports/flight --quiet
	$(BIN)/pipeline benchmark next --out reports/next --quiet

lint: $(STAMP)
	$(BIN)/ruff check pipeline tests
	$(BIN)/ruff format --check pipeline tests
	$(BIN)/mypy
	$(BIN)/mypy --strict pipeline/core pipeline/domain

# A longer mutation campaign of the shipped recordings, then of the third-party mocap exports, through inspect
# and ingest (FILES, SEED to change).
FILES ?= 3000
SEED  ?= 424242
fuzz: $(STAMP)
	$(BIN)/python -m tests.fuzz --files $(FILES) --seed $(SEED)
	$(BIN)/python -m tests.fuzz --mocap --files $(FILES) --seed $(SEED)

recordings: $(STAMP)
	$(BIN)/pipeline simulate --grid 0.5 --as-recording --rate 250 --throws-per-file 9 --misses 1 --bag-files 1 --out recordings/sim

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache .hypothesis
	find pipeline -name __pycache__ -type d -prune -exec rm -rf {} +  # bytecode and numba's compiled kernels
	rm -f pipeline/core/_compiled*  # the ahead-of-time kernels
