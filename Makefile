# One entry point for set-up, the demo and the tests (the README's two commands call these).
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install demo test lint bench clean

$(STAMP): pyproject.toml Makefile
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# CPU wheel of torch first, pinned: a plain `torch` would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev,ray]'
	# TrackEval and the roboflow `trackers` declare opencv-python, which would sit next to the
	# headless build and fight over `cv2`: install them without dependencies, then what they
	# import, and check that exactly one OpenCV is present.
	$(PY) -m pip install -q --no-deps trackeval==1.3.0 trackers==2.6.1 supervision==0.31.3 pydeprecate==0.13.0
	$(PY) -m pip install -q requests==2.34.2 rich==15.0.0 PyYAML==6.0.4 defusedxml==0.7.1
	$(PY) -c "import cv2, pybullet, torch, gymnasium, stable_baselines3, filterpy, trackeval, trackers, ray, ray.rllib"
	! $(PY) -m pip show -q opencv-python 2>/dev/null
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/jitgym demo --out runs/demo

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check jitgym tests tools train_rl.py

bench: $(STAMP)
	$(VENV)/bin/jitgym bench sim --json

clean:
	rm -rf $(VENV) runs
