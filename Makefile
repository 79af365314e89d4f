# The two commands of the README: `make sim` and `make test`. Both start from nothing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
HOST := firmware_esp32/host

.PHONY: docs docs-check docs-faults docs-bearing docs-campaign docs-detector docs-fidelity docs-step docs-latency docs-reaction docs-sim sim test venv kernels firmware firmware-main firmware-test firmware-cross pytest lint format bench-link mavproxy-check docs-screenshot clean

# The emulated HIL session end to end: PX4 emulator on UDP (MAVSDK), encoder board on a pty clocked by
# the same physics, obstacles striking the rotors, the service detecting, reacting through offboard,
# storing, publishing on Zenoh, recording for Rerun, serving REST. Ends with the flight summary.
sim: $(STAMP) kernels
	$(VENV)/bin/tombo-gs sim --check

test: $(STAMP) firmware-test lint docs-check pytest

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# The emulator's compiled kernels (numba), compiled once per machine into their cache before anything
# starts an emulator on a deadline; ~10 s the first time, ~1 s after.
kernels: $(STAMP)
	$(PY) -m emulators.physics.warmup

firmware:
	$(MAKE) -C $(HOST) all

# firmware_esp32/main/ compiled on the host against the declared ESP-IDF v5 API (part of make test).
firmware-main:
	$(MAKE) -C $(HOST) main

firmware-test: firmware firmware-main
	$(MAKE) -C $(HOST) test

# The core for a 32-bit freestanding target like the ESP32's; installs the cross compiler if missing.
firmware-cross: $(STAMP)
	$(MAKE) -C $(HOST) cross-rv32 ZIG="$(abspath $(PY)) -m ziglang"

pytest: $(STAMP) firmware kernels
	RERUN_ANALYTICS=0 $(PY) -m pytest -q -n 2

lint: $(STAMP)
	$(VENV)/bin/ruff check groundstation emulators tests
	$(VENV)/bin/ruff format --check groundstation emulators tests
	$(VENV)/bin/lint-imports
	$(VENV)/bin/mypy

format: $(STAMP)
	$(VENV)/bin/ruff format groundstation emulators tests
	$(VENV)/bin/ruff check --fix groundstation emulators tests

# The MAVProxy flight alone (MAVProxy comes with the dev extra; `make test` runs this test too).
mavproxy-check: $(STAMP)
	$(PY) -m pytest -q tests/test_px4.py -k mavproxy

bench-link: $(STAMP)
	$(VENV)/bin/tombo-gs bench link --duration 60

clean:
	$(MAKE) -C $(HOST) clean
	rm -rf $(VENV) .pytest_cache

# docs/rerun_view.png: a sim flight's recording in the Rerun web viewer, shot by headless Chromium.
docs-screenshot: $(STAMP)
	command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium)
	$(PY) -m pip install --quiet websockets
	rm -rf /tmp/tombo-docs-sim && mkdir -p /tmp/tombo-docs-sim
	cd /tmp/tombo-docs-sim && $(CURDIR)/$(VENV)/bin/tombo-gs sim --quiet --api-port 0 --no-bus | tail -3
	$(PY) -m groundstation.lab.bench.viewer_screenshot $$(ls /tmp/tombo-docs-sim/runs/*/*/flight.rrd | tail -1) docs/rerun_view.png

# docs/latency: `tombo-gs bench latency` at 1 kHz (ours, plain and loaded, 4 vehicles) and at 50 Hz (seed),
# each output with its command line, then the docs/benchmarks.md block regenerated from them.
LATENCY_RUNS := ours_1000hz:--rate-hz=1000=--detector=ours ours_1000hz_load:--rate-hz=1000=--detector=ours=--load \
	seed_50hz:--rate-hz=50=--detector=seed ours_1000hz_4vehicles:--rate-hz=1000=--detector=ours=--vehicles=4
docs-latency: $(STAMP)
	mkdir -p docs/latency
	for run in $(LATENCY_RUNS); do \
	  name=$${run%%:*}; args=$$(echo $${run#*:} | tr '=' ' '); \
	  echo "$$ tombo-gs bench latency $$args --impacts 50" > docs/latency/$$name.txt; \
	  $(VENV)/bin/tombo-gs bench latency $$args --impacts 50 --png docs/latency/$$name.png | grep -v '^histogram:' >> docs/latency/$$name.txt; \
	done
	$(PY) -m groundstation.lab.bench.readme_block --doc docs/benchmarks.md latency docs/latency/ours_1000hz.txt docs/latency/ours_1000hz_load.txt \
	  docs/latency/seed_50hz.txt docs/latency/ours_1000hz_4vehicles.txt
	$(PY) -m groundstation.lab.docs stamp docs-latency

# docs/sim: the sample output of the README, a default `tombo-gs sim` flight on today's code, then
# SIM_REPEATS more, each judged (the README states how many ended ok).
SIM_REPEATS ?= 20
docs-sim: $(STAMP)
	mkdir -p docs/sim
	rm -rf /tmp/tombo-docs-sim && mkdir -p /tmp/tombo-docs-sim
	echo '$$ make sim' > docs/sim/summary.txt
	cd /tmp/tombo-docs-sim && $(CURDIR)/$(VENV)/bin/tombo-gs sim --quiet --api-port 0 --no-bus | sed '/^$$/d' >> $(CURDIR)/docs/sim/summary.txt
	$(PY) -m groundstation.lab.bench.readme_block sim docs/sim/summary.txt
	echo '$$ make sim  # $(SIM_REPEATS) times in a row, each flight judged by sim --check' > docs/sim/repeat.txt
	cd /tmp/tombo-docs-sim && ok=0 && for i in $$(seq 1 $(SIM_REPEATS)); do \
	  last=$$($(CURDIR)/$(VENV)/bin/tombo-gs sim --quiet --check --api-port 0 --no-bus | tail -1); \
	  [ "$$last" = "result: ok" ] && ok=$$((ok + 1)); \
	  echo "flight $$i: $$last" >> $(CURDIR)/docs/sim/repeat.txt; \
	done; echo "$$ok of $(SIM_REPEATS) default flights ended with result: ok" >> $(CURDIR)/docs/sim/repeat.txt
	$(PY) -m groundstation.lab.bench.readme_block sim-repeat docs/sim/repeat.txt
	$(PY) -m groundstation.lab.docs stamp docs-sim

# docs/faults: every fault injected into the default HIL session (needs root: the disk faults mount a tmpfs).
FAULT_TRIALS ?= 5
docs-faults: $(STAMP) kernels
	mkdir -p docs/faults
	echo '$$ tombo-gs bench faults --trials $(FAULT_TRIALS)' > docs/faults/summary.txt
	cd /tmp && $(CURDIR)/$(VENV)/bin/tombo-gs bench faults --trials $(FAULT_TRIALS) | grep -v '^\[' >> $(CURDIR)/docs/faults/summary.txt
	$(PY) -m groundstation.lab.bench.readme_block --doc docs/benchmarks.md faults docs/faults/summary.txt
	$(PY) -m groundstation.lab.docs stamp docs-faults

# docs/reaction: the reaction outcome, 30 trials per flight and detector, and the docs/benchmarks.md block from it.
docs-reaction: $(STAMP)
	mkdir -p docs/reaction
	echo '$$ tombo-gs bench reaction --trials 30 --csv docs/reaction/trials.csv' > docs/reaction/summary.txt
	$(VENV)/bin/tombo-gs bench reaction --trials 30 --csv docs/reaction/trials.csv >> docs/reaction/summary.txt
	$(PY) -m groundstation.lab.bench.readme_block --doc docs/benchmarks.md reaction docs/reaction/summary.txt
	$(PY) -m groundstation.lab.docs stamp docs-reaction

# docs/bearing: obstacle bearing from the blade angle (emulated impacts per frame rate) and the pass flights
# with the hub rule and with the bearing, and the docs/benchmarks.md block from it.
docs-bearing: $(STAMP)
	mkdir -p docs/bearing
	echo '$$ tombo-gs bench bearing --impacts 300 --flights 60 --detectors ours,seed' > docs/bearing/summary.txt
	$(VENV)/bin/tombo-gs bench bearing --impacts 300 --flights 60 --detectors ours,seed >> docs/bearing/summary.txt
	$(PY) -m groundstation.lab.bench.readme_block --doc docs/benchmarks.md bearing docs/bearing/summary.txt
	$(PY) -m groundstation.lab.docs stamp docs-bearing

# docs/campaign: the chapter-5 campaign (report, summary, trials, box plots), from scratch.
docs-campaign: $(STAMP)
	rm -f docs/campaign/trials.csv  # a fresh campaign on today's code, not a resumed one
	$(VENV)/bin/tombo-gs bench collision --trials 30 --out docs/campaign
	$(PY) -m groundstation.lab.docs stamp docs-campaign

# docs/detector: the detector evaluation on unseen flights (2.4 h of flight: 300 collision-free hard flights, 60
# each of hover strikes and bar passes; realistic encoders, then the same flights with ideal ones), on the
# tuning flights, in the arena's air, and on the named vehicle variants.
DETECTOR_RUNS := unseen:--flights=60=--clean-flights=300=--first-seed=100=--quiet \
	unseen_ideal:--flights=60=--clean-flights=300=--first-seed=100=--ideal-encoders=--quiet \
	tuning:--flights=20=--quiet unseen_air:--flights=20=--first-seed=100=--arena-air=--quiet \
	variants:--variants=all=--flights=10=--clean-flights=40=--first-seed=100=--quiet
docs-detector: $(STAMP)
	mkdir -p docs/detector
	for run in $(DETECTOR_RUNS); do \
	  name=$${run%%:*}; args=$$(echo $${run#*:} | tr '=' ' '); \
	  echo "$$ tombo-gs bench detector $$args" > docs/detector/$$name.txt; \
	  $(VENV)/bin/tombo-gs bench detector $$args >> docs/detector/$$name.txt; \
	done
	$(PY) -m groundstation.lab.bench.readme_block --doc docs/benchmarks.md detector docs/detector/unseen.txt docs/detector/unseen_ideal.txt docs/detector/tuning.txt
	$(PY) -m groundstation.lab.bench.readme_block --doc docs/benchmarks.md detector-air docs/detector/unseen_air.txt
	$(PY) -m groundstation.lab.bench.readme_block --doc docs/benchmarks.md detector-variants docs/detector/variants.txt
	$(PY) -m groundstation.lab.docs stamp docs-detector

# docs/fidelity.md: the seed's figures, fitted on a calibration split and predicted on the rest (the
# summary lines also go into docs/benchmarks.md).
docs-fidelity: $(STAMP)
	echo '$$ tombo-gs bench fidelity' > docs/fidelity_summary.txt
	$(VENV)/bin/tombo-gs bench fidelity --out docs/fidelity.md | grep -v '^report:' >> docs/fidelity_summary.txt
	$(PY) -m groundstation.lab.bench.readme_block --doc docs/benchmarks.md fidelity docs/fidelity_summary.txt
	$(PY) -m groundstation.lab.docs stamp docs-fidelity

# docs/step_response.png and docs/drone: the emulated drone's speed and step responses (docs/emulator.md's block).
# SPEED_BASELINE: the last commit before the emulator's compiled kernels; the speed figures are printed
# beside its own, measured in the same run.
SPEED_BASELINE := e335c71
docs-step: $(STAMP) kernels
	mkdir -p docs/drone
	echo '$$ tombo-gs bench drone --against $(SPEED_BASELINE)' > docs/drone/speed.txt
	$(VENV)/bin/tombo-gs bench drone --against $(SPEED_BASELINE) >> docs/drone/speed.txt
	echo '$$ tombo-gs bench drone --collisions --against $(SPEED_BASELINE)' > docs/drone/speed_collisions.txt
	$(VENV)/bin/tombo-gs bench drone --collisions --against $(SPEED_BASELINE) >> docs/drone/speed_collisions.txt
	echo '$$ tombo-gs bench step --png docs/step_response.png' > docs/drone/step.txt
	$(VENV)/bin/tombo-gs bench step --png docs/step_response.png | grep -v '^plot:' >> docs/drone/step.txt
	$(PY) -m groundstation.lab.bench.readme_block --doc docs/emulator.md drone docs/drone/speed.txt \
	  docs/drone/speed_collisions.txt docs/drone/step.txt
	$(PY) -m groundstation.lab.docs stamp docs-step

# Every generated file in docs/ (tens of minutes: the benches run), then the check that they match the code.
# docs-fidelity first: it writes the fitted parameters (emulators/physics/fitted.json) the others fly with.
docs: docs-fidelity docs-sim docs-reaction docs-bearing docs-latency docs-campaign docs-detector docs-step docs-faults docs-check

# Fast, no bench runs (part of make test): fails and names the file when a generated file is older than
# the code it depends on (groundstation/lab/docs.py lists what depends on what).
docs-check: $(STAMP)
	$(PY) -m groundstation.lab.docs check
