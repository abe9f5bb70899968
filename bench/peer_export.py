"""Export an Ultralytics OBB checkpoint to ONNX with Ultralytics' own exporter (run in the peer's virtual
environment, which has Ultralytics and ``onnx``; Ultralytics is AGPL-3.0 and never a dependency of synthgen).

``python bench/peer_export.py PATH.pt`` writes ``PATH.onnx`` beside it, which ``synthgen eval --weights
ultralytics:PATH.onnx`` runs in the project's own environment (:mod:`detector.ultralytics_peer`): the
network without NMS, at the checkpoint's training size, with dynamic rows and columns, so that it takes
the minimal rectangle ``YOLO(pt).predict`` letterboxes an image to; no onnxslim pass (it would need
onnxslim and onnxruntime here). Offline (``YOLO_OFFLINE=1`` unless set). The file appears whole or not at all.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path


def export(checkpoint: str | Path) -> Path:
    """Write ``checkpoint`` with ``.onnx`` beside it; returns its path."""
    os.environ.setdefault("YOLO_OFFLINE", "1")
    from ultralytics import YOLO

    checkpoint = Path(checkpoint).resolve()
    out = checkpoint.with_suffix(".onnx")
    with tempfile.TemporaryDirectory(dir=checkpoint.parent, prefix=".export-") as tmp:
        copy = Path(tmp) / checkpoint.name  # the exporter writes beside its input
        shutil.copyfile(checkpoint, copy)
        written = YOLO(str(copy), task="obb").export(format="onnx", dynamic=True, simplify=False, device="cpu")
        os.replace(written, out)
    return out


if __name__ == "__main__":
    print(export(sys.argv[1]))
