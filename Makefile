# The two commands of the README: `make run` and `make test`. Each sets up
# its own virtual environment from pyproject.toml on first use.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
BROAD  ?= ../shared/data/broad

.PHONY: install run offline test bench stream-hour mutate clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

install: $(VENV)/.installed

# The main job: the service on the embedded default (a zenoh peer on 127.0.0.1:7447) and the
# simulator publishing to it; the simulator prints the estimates arriving against the truth.
run: install
	@$(BIN)/posedot serve & pid=$$!; \
	trap 'kill -TERM $$pid 2>/dev/null; wait $$pid' EXIT; \
	$(BIN)/posedot simulate --bodies 3 --rate 200 --duration 10 --wait 60 --echo

# Offline: estimate the bundled real trial and compare omega with its gyroscope.
offline: install
	mkdir -p out
	$(BIN)/posedot estimate tests/data/broad_15_excerpt.csv -o out/broad_15_estimates.csv --window 0.02
	$(BIN)/posedot compare tests/data/broad_07_excerpt.csv
	$(BIN)/posedot compare tests/data/broad_15_excerpt.csv
	@if [ -d "$(BROAD)" ]; then for f in "$(BROAD)"/*.csv; do $(BIN)/posedot compare "$$f"; $(BIN)/posedot compare "$$f" --t-offset 0; done; fi

test: install
	$(BIN)/ruff check src service tests scripts
	$(BIN)/python -m pytest

bench: install
	mkdir -p out
	$(BIN)/posedot bench core --repeat 7 --json out/bench_core.json

# Streaming == batch for one hour at 1 kHz on Unix-epoch timestamps (takes minutes).
stream-hour: install
	$(BIN)/python scripts/stream_hour.py

# Mutation testing of the core and the wire decoders with cosmic-ray (mutate.toml): a seeded
# sample of MUTATE_SAMPLE mutants per module (0: all, ~1300, hours), each run against that
# module's focused tests. Report in out/mutate/report.txt. e.g. make mutate MUTATE_MODULES=timebase,batch
MUTATE_MODULES ?= regression,timebase,windows,multistream,batch,quaternion,validation,streaming,wire,fastwire,msgbits,fastpack
MUTATE_SAMPLE  ?= 12
$(VENV)/.mutate-installed: $(VENV)/.installed
	$(BIN)/python -m pip install --quiet -e '.[test,mutate]'
	touch $@

# cosmic-ray edits the module files in place: it runs in a worktree of HEAD (out/mutate-tree), never in yours
mutate: $(VENV)/.mutate-installed
	rm -rf out/mutate-tree; git worktree prune; mkdir -p out
	git worktree add --detach out/mutate-tree HEAD
	$(abspath $(BIN))/python out/mutate-tree/scripts/mutate.py run --modules $(MUTATE_MODULES) --sample $(MUTATE_SAMPLE)
	@echo "report: out/mutate-tree/out/mutate/report.txt"

clean:
	rm -rf $(VENV) out .pytest_cache
