# The quick start: `make run` runs the paper's experiment, `make test` the test suite.
# Both install the project into .venv/ first when needed (only Python >= 3.11 and make; as
# root with apt-get, also GNU Octave, which tests/test_export.py reads the MATLAB export with).

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install octave nftables run test bench clean

install: $(STAMP) octave nftables

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "dilic needs Python >= 3.11; set PYTHON=python3.11")'
	@echo "installing dilic and its dependencies into $(VENV)/ (about 80 s the first time)"
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,arms,live,cluster,ros2]'
	@touch $(STAMP)

# GNU Octave (a Debian package, about 40 s to install with apt-get update): installed when
# missing and we are root with apt-get; otherwise a note says how, or how to run without it.
octave:
	@command -v octave-cli >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing GNU Octave for the MATLAB export's test (apt-get, about 40 s)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends octave >/dev/null; \
	  else \
	    echo "note: GNU Octave is not installed; the MATLAB export's test (tests/test_export.py) needs it:" \
	         "apt-get install --no-install-recommends octave as root, or make test DILIC_ALLOW_SKIP=Octave"; \
	  fi; }

# nftables (a Debian package): the firewall rule of docs/reliability.md against a handshake
# flood, tested in network namespaces (tests/test_netns.py); installed as octave is.
nftables:
	@command -v nft >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing nftables for the firewall rule's test (apt-get)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends nftables >/dev/null; \
	  else \
	    echo "note: nftables is not installed; the firewall rule's test (tests/test_netns.py) needs it:" \
	         "apt-get install --no-install-recommends nftables as root, or make test DILIC_ALLOW_SKIP=nftables"; \
	  fi; }

run: install
	$(BIN)/dilic simulate $(ARGS)

test: install
	DILIC_NO_SKIP=$${DILIC_NO_SKIP:-1} $(BIN)/python -m pytest $(PYTEST_ARGS)

bench: install
	$(BIN)/python benchmarks/step.py

clean:
	rm -rf $(VENV) build *.egg-info
