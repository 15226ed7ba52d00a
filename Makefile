# Two commands for a fresh machine (README): `make run` and `make test`.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SERIES := series1_boundary series2_along series3_circumvent

.PHONY: run test bench clean proofs wheel-check bench-node cxx

$(STAMP): pyproject.toml CMakeLists.txt $(wildcard native/*)
	python3 -m venv $(VENV) || { echo "python3 -m venv failed: installing python3-venv"; \
	  $(SUDO) apt-get update && $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y python3-venv \
	  && rm -rf $(VENV) && python3 -m venv $(VENV); }
	@$(MAKE) --no-print-directory cxx
	$(PY) -m pip install -q --upgrade pip
	@# the native QP tick (docs/native.md) compiles against the headers of the pin, proxsuite and
	@# cmeel-eigen wheels, which this line installs: the package first without it, then with it
	QPSAFE_NATIVE_BUILD=0 $(PY) -m pip install -q -e '.[test,fuzz,bench,native]'
	$(PY) -m pip install -q --no-build-isolation --no-deps -e . \
	  && $(PY) -c "import qpsafe.native as n; print('native QP tick:', 'built' if n.available() else 'NOT built (Python tick only): ' + str(n.why_unavailable()))"
	touch $(STAMP)

# A C++ compiler and cmake for the native QP tick (docs/native.md), from Debian's packages when one
# is missing (as `proofs` installs Coq). Without them the package still installs: Python tick only.
cxx:
	@command -v c++ >/dev/null && command -v cmake >/dev/null || { echo "installing a C++ compiler and cmake: g++ cmake"; \
	  $(SUDO) apt-get update && $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y g++ cmake; }

# The main job: the paper's three test series on the seated set-up, summary + log + plot each.
run: $(STAMP)
	@status=0; for s in $(SERIES); do \
	  $(VENV)/bin/qpsafe run --config configs/seated.toml --mode paper \
	    --commands configs/commands/$$s.csv || status=1; \
	done; exit $$status

# Every test (the Coq proofs are built first: tests/test_proofs.py checks their assumptions), in
# TEST_JOBS processes at once (pytest-xdist; default one per core; `make test TEST_JOBS=0`: one
# process). Files that build into the checkout stay on one worker (tests/conftest.py, ONE_WORKER).
TEST_JOBS ?= auto
test: $(STAMP) proofs
	$(PY) -m pytest -n $(TEST_JOBS) --dist loadgroup

# The machine-checked proofs of proofs/ (docs/safety-case.md). Installs Coq 8.16 with Flocq,
# Interval, Coquelicot and Gappa from Debian's packages when coqc or a library is missing.
COQ_PKGS := coq libcoq-flocq libcoq-interval libcoq-coquelicot gappa libcoq-gappa
# root installs directly; anyone else through sudo, or is told what to install when there is none
NO_SUDO  := sh -c 'echo "not root and no sudo: run this as root: $$*" >&2; exit 1' --
SUDO     := $(if $(filter 0,$(shell id -u)),,$(if $(shell command -v sudo),sudo,$(NO_SUDO)))
proofs:
	@missing=0; command -v coqc >/dev/null && command -v coq_makefile >/dev/null \
	  && command -v gappa >/dev/null || missing=1; \
	if [ $$missing = 0 ]; then w=$$(coqc -where); \
	  for l in Flocq Interval Coquelicot Gappa; do [ -d "$$w/user-contrib/$$l" ] || missing=1; done; fi; \
	if [ $$missing = 1 ]; then echo "installing Coq and its libraries: $(COQ_PKGS)"; \
	  $(SUDO) apt-get update && $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y $(COQ_PKGS); fi
	cd proofs && coq_makefile -f _CoqProject -o Makefile.coq && $(MAKE) --no-print-directory -f Makefile.coq

# The benchmark compares with pink and mink, the bench extra (make test installs it too: tests/test_bench.py).
$(VENV)/.installed-bench: $(STAMP)
	$(PY) -m pip install -q -e '.[test,bench]'
	touch $@

bench: $(VENV)/.installed-bench
	$(VENV)/bin/qpsafe bench --config configs/seated.toml

# The wheel, installed into a clean venv outside the checkout: run + the CAN node's smoke test (CI).
wheel-check: $(STAMP)
	PY=$(PY) bash .ci/wheel-check

# The CAN node's tick lateness (docs/deploy.md): serve with the sim arm, 10 s at 50 Hz and at 1 kHz.
bench-node: $(STAMP)
	@for r in 50 1000; do $(VENV)/bin/qpsafe serve --config configs/seated.toml --rate $$r --interface virtual \
	  --channel bench-$$r --sim-arm --sim-input configs/commands/series2_along.csv --duration 10 \
	  --log-dir out/bench-node-$$r 2>/dev/null | head -2; done

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
	rm -f qpsafe/_native*.so
	if [ -f proofs/Makefile.coq ]; then $(MAKE) -C proofs -f Makefile.coq clean; fi
	rm -f proofs/Makefile.coq proofs/Makefile.coq.conf

# Mutation testing of the safety modules (tools/mutate.py, tools/mutation.toml, docs/mutation.md):
# long, not part of CI. JOBS mutants at once; MODULE=<name> for one module; REV=<commit> for another
# snapshot (default HEAD). Exits 1 below a 95 % score.
.PHONY: mutate test-random
JOBS ?= 2
$(VENV)/.installed-mutate: $(STAMP)
	$(PY) -m pip install -q -e '.[test,fuzz,mutate]'
	touch $@

mutate: $(VENV)/.installed-mutate
	$(PY) tools/mutate.py --jobs $(JOBS) --fail-under 95 $(if $(MODULE),--module $(MODULE)) $(if $(REV),--rev $(REV))

# Every test in a random order (pytest-random-order; SEED=<n> repeats an order). `make test` keeps
# the file order.
test-random: $(STAMP) proofs
	$(PY) -m pytest --random-order $(if $(SEED),--random-order-seed=$(SEED))
