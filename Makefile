# Set-up is part of every target: each one creates .venv (idempotently) before it runs.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo demo-upper-body test test-slow bench notebooks clean-venv

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test,lang,rl,scale]'
	touch $(STAMP)

# The learned vision policy finishing Basket Transfer on a held-out seed: out/demo.html (Meshcat replay).
demo: $(STAMP)
	$(BIN)/haf-drake demo --json out/demo.json

demo-upper-body: $(STAMP)
	$(BIN)/haf-drake demo upper_body --record out/demo_upper_body.html --json out/demo_upper_body.json

test: $(STAMP)
	$(BIN)/python -m pytest -q

# Slow tests (headless-browser check of the replay, long simulations); needs Debian's chromium.
test-slow: $(STAMP)
	command -v chromium >/dev/null || (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium)
	$(BIN)/python -m pytest -q -m slow

# TSID_PYTHON=<python of a TSID virtual environment> adds TSID's tick (../shared/anchors/README.md).
bench: $(STAMP)
	$(BIN)/haf-drake bench wbc --json results/bench_wbc.json $(if $(TSID_PYTHON),--tsid-python $(TSID_PYTHON))
	$(BIN)/haf-drake bench qp --json results/bench_qp.json
	$(BIN)/haf-drake bench sim --json results/bench_sim.json
	$(BIN)/haf-drake bench mpc --json results/bench_mpc.json
	$(BIN)/haf-drake bench vla --json results/bench_vla.json
	$(BIN)/haf-drake bench steer --json results/bench_steer.json

clean-venv:
	rm -rf $(VENV)
