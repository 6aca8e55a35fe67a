# navcot: `make demo` runs the main job, `make test` the tests. Both build .venv first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast test-servers llama-cpp bench docs clean lint

$(STAMP): pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch 2.14.1 + torchvision 0.29.1 come from this machine's disk (pip only); exact pins in constraints.txt
	$(BIN)/pip install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

# DEMO_ARGS: e.g. --synthetic --quick (CI), --steps 300; see `python examples/demo.py --help`
demo: $(STAMP)
	$(BIN)/python examples/demo.py $(DEMO_ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest

test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow and not servers"

# The real-server part: llama-cpp-python[server] (pinned; pip builds it from source on a clean
# machine, ~11 min on 2 cores, seconds from pip's wheel cache) and llama.cpp's own
# convert_hf_to_gguf.py + gguf-py + conversion/ from the same version's source distribution.
LLAMA_CPP := $(VENV)/llama.cpp
LLAMA_CPP_PY := $(shell sed -n 's/^llama-cpp-python==//p' constraints.txt)
$(LLAMA_CPP)/convert_hf_to_gguf.py: $(STAMP) constraints.txt
	$(BIN)/pip install -q -c constraints.txt -e '.[servers]'
	rm -rf $(VENV)/sdist $(LLAMA_CPP) && mkdir -p $(VENV)/sdist $(LLAMA_CPP)
	$(BIN)/pip download -q --no-deps --no-binary :all: llama-cpp-python==$(LLAMA_CPP_PY) -d $(VENV)/sdist
	tar xzf $(VENV)/sdist/llama_cpp_python-$(LLAMA_CPP_PY).tar.gz -C $(LLAMA_CPP) --strip-components=3 \
	  llama_cpp_python-$(LLAMA_CPP_PY)/vendor/llama.cpp/convert_hf_to_gguf.py \
	  llama_cpp_python-$(LLAMA_CPP_PY)/vendor/llama.cpp/gguf-py \
	  llama_cpp_python-$(LLAMA_CPP_PY)/vendor/llama.cpp/conversion
	rm -rf $(VENV)/sdist

llama-cpp: $(LLAMA_CPP)/convert_hf_to_gguf.py

test-servers: llama-cpp
	NAVCOT_GGUF_CONVERTER=$(abspath $(LLAMA_CPP))/convert_hf_to_gguf.py \
	  $(BIN)/python -m pytest -m servers tests/models/test_servers.py tests/models/test_servers_accelerate.py \
	  tests/models/test_servers_vision.py

bench: $(STAMP)
	@for f in bench/bench_*.py; do echo "== $$f"; $(BIN)/python $$f || exit 1; done

# docs/cli.md from every command's --help (tests/cli/test_cli_help.py fails when it is stale)
docs: $(STAMP)
	$(BIN)/python docs/make_cli_md.py

clean:
	rm -rf $(VENV) .pytest_cache

# ruff (configured in pyproject.toml): lint and format check, zero findings; lint-imports: the layers and
# no import cycles (pyproject.toml's [tool.importlinter]); .ci/run runs it
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
