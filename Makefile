# Two commands for a fresh machine (README): `make run` and `make test`.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SERIES := series1_boundary series2_along series3_circumvent

.PHONY: run test bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

# The main job: the paper's three test series on the seated set-up, summary + log + plot each.
run: $(STAMP)
	@status=0; for s in $(SERIES); do \
	  $(VENV)/bin/qpsafe run --config configs/seated.toml --mode paper \
	    --commands configs/commands/$$s.csv || status=1; \
	done; exit $$status

# Every test.
test: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	$(VENV)/bin/qpsafe bench --config configs/seated.toml

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
