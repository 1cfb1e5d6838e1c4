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

# A Debian package a test needs, installed when its command is missing and we are root with
# apt-get; otherwise a note says how, or how to run without it:
# $(call debian,COMMAND,PACKAGE,WHAT NEEDS IT,REASON FOR DILIC_ALLOW_SKIP)
define debian
@command -v $(1) >/dev/null 2>&1 || { \
  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
    echo "installing $(2) for $(3) (apt-get)"; \
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(2) >/dev/null; \
  else \
    echo "note: $(2) is not installed; $(3) needs it:" \
         "apt-get install --no-install-recommends $(2) as root, or make test DILIC_ALLOW_SKIP=$(4)"; \
  fi; }
endef

# GNU Octave (about 40 s to install with apt-get update): the MATLAB export's test.
octave:
	$(call debian,octave-cli,octave,the MATLAB export's test (tests/test_export.py),Octave)

# nftables: the firewall rule of docs/reliability.md against a handshake flood, tested in
# network namespaces.
nftables:
	$(call debian,nft,nftables,the firewall rule's test (tests/test_netns.py),nftables)

run: install
	$(BIN)/dilic simulate $(ARGS)

test: install
	DILIC_NO_SKIP=$${DILIC_NO_SKIP:-1} $(BIN)/python -m pytest $(PYTEST_ARGS)

bench: install
	$(BIN)/python benchmarks/step.py

clean:
	rm -rf $(VENV) build *.egg-info
