# Two commands on a fresh machine: `make dataset` and `make test`.
# Each first does the set-up (system libraries, then .venv with the project installed);
# re-running is fast because the venv is rebuilt only when pyproject.toml changes.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
export PYOPENGL_PLATFORM := osmesa
export PYTHONUNBUFFERED := 1

.PHONY: setup sysdeps dataset test bench bench-peer bench-ablation bench-modes train-data train cell-data cell-train grasp-eval clean

setup: sysdeps $(STAMP)

sysdeps:
	@bash scripts/install-sysdeps.sh

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q -e '.[test,ray,onnx]'
	$(BIN)/python -m pip check
	@touch $(STAMP)

## Build the demo mesh library and demo backgrounds (each only when its folder is empty), then render
## datasets/demo, validate it and draw datasets/demo-sheet.png. Re-running resumes (or finds it done). The demo
## backgrounds are procedural table tops already, marked as synthgen's drawings, so render mixes no more in (its
## --procedural-backgrounds default is 0 on them: mixing half lost on held-out demo images, bench/MODES.md); nor
## in train-data, nor in cell-data (capture-sim's views are the cell's own table, marked the same way).
DEMO_IMAGES ?= 300
WORKERS ?= 2
dataset: setup
	$(BIN)/synthgen meshes demo --if-empty
	$(BIN)/synthgen backgrounds demo --out backgrounds --if-empty
	$(BIN)/synthgen render --meshes meshes --backgrounds backgrounds --out datasets/demo -n $(DEMO_IMAGES) --seed 0 --workers $(WORKERS)
	$(BIN)/synthgen validate datasets/demo
	$(BIN)/synthgen show datasets/demo --n 16 --out datasets/demo-sheet.png

test: setup
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python -m bench

## Train the cpu detector on datasets/train: TRAIN_IMAGES images of the demo library on TRAIN_BACKGROUNDS demo
## backgrounds (a superset of make dataset's 24, in their own folder), each object rendered from TRAIN_VIEWPOINTS
## views, rendered (or resumed) first by train-data. In the 40-minute budget 12,000 images at 256 views on 240
## backgrounds, each read about 12 times, scored held-out mAP@0.5 0.768-0.792 against 0.665-0.709 for 3,000 at 64
## views on 24 backgrounds, each read about 53 times (bench/ABLATION.md, "make train under today's defaults, and
## fresh data again"); 95 % of the images train, 300 validate and 300 test.
## Then evaluate it beside the classical baseline on its test split (its own renders and backgrounds).
## Checkpoints: runs/train/best.pt and last.pt; re-running resumes, with the budget's
## remaining time. No tuning flags: `synthgen train`'s defaults are the best recipe measured (cpu preset at
## 256 px on the fitted rectangle, SGD at batch 16 and --lr 2e-2, --positive-iou 0.35, --anchor-fit, weight average, bf16, one
## process per core; bench/ABLATION.md) and its default budget, 40 minutes of wall-clock time to which the
## schedule, warm-up and decay are fitted.
TRAIN_IMAGES ?= 12000
TRAIN_VIEWPOINTS ?= 256
TRAIN_BACKGROUNDS ?= 240
TRAIN_SPLIT ?= 0.95:0.025:0.025
train-data: setup
	$(BIN)/synthgen meshes demo --if-empty
	$(BIN)/synthgen backgrounds demo --out backgrounds-train --n $(TRAIN_BACKGROUNDS) --if-empty
	$(BIN)/synthgen render --meshes meshes --backgrounds backgrounds-train --out datasets/train -n $(TRAIN_IMAGES) \
		--viewpoints $(TRAIN_VIEWPOINTS) --split $(TRAIN_SPLIT) --seed 0 --workers $(WORKERS)
train: train-data
	$(BIN)/synthgen train --data datasets/train --preset cpu --out runs/train --resume
	$(BIN)/synthgen eval --weights runs/train/best.pt --weights classical --data datasets/train --split test --out runs/eval

## The peer: Ultralytics YOLOv8n-OBB trained from scratch on the YOLO-OBB export of datasets/train for the same
## wall-clock budget, threads and data workers as the cpu detector, both scored by synthgen's rotated mAP on the
## held-out split of `make bench`; writes runs/bench/peer.json, the peer's weights in runs/bench/peer/. The peer
## trains in its own virtual environment (its torchvision does not import beside the project's torch; ~5.5 GB),
## never needed by `make test`, and Ultralytics' exporter (with onnx) writes it as runs/bench/peer/weights/best.onnx,
## which `synthgen eval --weights ultralytics:...best.onnx` scores in .venv. Ultralytics is AGPL-3.0: a benchmark
## tool here, not a dependency. The set-up re-runs (pip finds most of it installed) when this Makefile changes.
PEER_VENV   ?= .peer-venv
PEER_BUDGET ?= 40m
$(PEER_VENV)/.installed: Makefile
	@test -x $(PEER_VENV)/bin/python || $(PYTHON) -m venv $(PEER_VENV)
	$(PEER_VENV)/bin/python -m pip install -q torch==2.14.1 torchvision==0.29.1 ultralytics==8.4.190 onnx click tqdm
	@touch $@
bench-peer: train-data $(PEER_VENV)/.installed
	$(BIN)/python -m bench.peer --data datasets/train --budget $(PEER_BUDGET) --peer-python $(PEER_VENV)/bin/python

## The recipe's ablation (bench/ablation.py; the table of record is bench/ABLATION.md): each row one change of
## `synthgen train`'s flags, ABLATION_BUDGET of wall-clock time each, two rows at a time on one core each, scored
## on the held-out split of `make bench`; writes runs/bench/ablation/ablation.json.
ABLATION_BUDGET ?= 20m
bench-ablation: train-data
	$(BIN)/python -m bench.ablation --data datasets/train --budget $(ABLATION_BUDGET)

## Paste mode against scene mode (bench/modes.py; the table of record is bench/MODES.md): the user path's
## inputs (the textured YCB scans and real backgrounds of ../shared, else the demo ones) rendered MODES_IMAGES
## times in each mode, `synthgen train`'s defaults for MODES_BUDGET on each, side by side on one core each, both
## scored on held-out sets of both modes (seed 404, table tops no training image used); writes
## runs/bench/modes/modes.json. Re-running resumes every step.
MODES_BUDGET ?= 40m
MODES_IMAGES ?= 3000
bench-modes: setup
	$(BIN)/python -m bench.modes --budget $(MODES_BUDGET) -n $(MODES_IMAGES)

## The cell's own detector, trained as the paper trained its own, on its own table: CELL_VIEWS views of the cell's
## empty table from its camera (`backgrounds capture-sim`, seed 5000, never a trial's or a tuning seed's scene; a
## table top, light and distractors each, as the trials draw them), then CELL_IMAGES scene-mode images of the demo
## library standing on those tables and seen from that camera, then `synthgen train` with its defaults. Against
## `make train`'s recipe (demo backgrounds, paste mode; both trained in one process for 40 minutes) it delivered 114
## of 120 single objects against 102 and 14 of 20 clutter piles against 7. 240 views, not 48: with ZED-like depth
## 120 of 120, 19 of 20 piles and 40 of 40 fed objects on seed 0 (48 views: 119, 17, 39), 119, 20 and 40 on seed 1
## (118, 20, 35), and on seed 2, run after the choice, 119, 20 and 39 (116, 19, 39); box-top F1 at the thresholds
## chosen on the tuning seeds 0.822 against 0.724 (bench/GRASP.md).
## Re-running resumes the render and the training.
CELL_VIEWS ?= 240
CELL_IMAGES ?= 3000
cell-data: setup
	$(BIN)/synthgen meshes demo --if-empty
	$(BIN)/synthgen backgrounds capture-sim --out backgrounds-cell --n $(CELL_VIEWS) --seed 5000
	$(BIN)/synthgen render --mode scene --meshes meshes --backgrounds backgrounds-cell --out datasets/cell -n $(CELL_IMAGES) --seed 9 --workers $(WORKERS) --camera zed-vga
cell-train: cell-data
	$(BIN)/synthgen train --data datasets/cell --preset cpu --out runs/cell --resume

## Grasp trials in the pybullet UR5 cell on the paper's protocol, perceiving with the cell's detector (trained first
## by cell-train when runs/cell/best.pt is missing): its score thresholds tuned on seeds 1000-1001 (never evaluated),
## then evaluated on seed 0 without and with ZED-like depth noise, without the depth refit of box tops (what the
## detector alone gives), and with ground-truth perception for comparison.
## Writes runs/grasp/report.md and trials.csv; re-running resumes. The checkpoint is exported to ONNX first:
## on the CPU the cell's detector then runs onnxruntime (raw outputs equal to 5e-7, a quarter less CPU; detector/onnx_model.py).
CELL_WEIGHTS := runs/cell/best.pt
grasp-eval: setup
	$(BIN)/synthgen meshes demo --if-empty
	@test -f $(CELL_WEIGHTS) || $(MAKE) cell-train
	$(BIN)/synthgen export-model $(CELL_WEIGHTS) --onnx
	$(BIN)/synthgen grasp tune --weights $(CELL_WEIGHTS)
	$(BIN)/synthgen grasp eval --perception detector --depth-noise none --weights $(CELL_WEIGHTS)
	$(BIN)/synthgen grasp eval --perception detector --depth-noise zed --weights $(CELL_WEIGHTS)
	$(BIN)/synthgen grasp eval --perception detector --depth-noise zed --no-refit --weights $(CELL_WEIGHTS)
	$(BIN)/synthgen grasp eval --perception oracle --depth-noise zed --weights $(CELL_WEIGHTS)

clean:
	rm -rf runs .pytest_cache
