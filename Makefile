# The two set-up commands of README.md. Both create .venv and install everything first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test install clean

# setup.py compiles the C kernels at install time: reinstall when they change
$(BIN)/gaitregen: pyproject.toml setup.py $(wildcard gaitregen/*.c gaitregen/*.h)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,cluster]'
	touch $(BIN)/gaitregen

install: $(BIN)/gaitregen

# Runs the paper's experiment IV-A (COM feedback, stepping in place) and writes runs/com_feedback-*/
demo: install
	$(BIN)/gaitregen run experiments/com_feedback.toml

# The whole test suite (CI runs this), on 2 workers (pytest-xdist, the test extra); loadscope
# keeps a module on one worker, so its module-scoped closed-loop runs are simulated once.
# The fast inner loop without the closed-loop simulations: $(BIN)/python -m pytest -q -n 2 -m "not slow"
test: install
	$(BIN)/python -m pytest -q -n 2 --dist loadscope

clean:
	rm -rf $(VENV) runs .pytest_cache build gaitregen/lib*.so
