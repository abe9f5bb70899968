"""Train Ultralytics YOLOv8n-OBB from scratch for a wall-clock budget (run in the peer's virtual
environment by :mod:`bench.peer`; Ultralytics is AGPL-3.0 and never a dependency of synthgen).

``python bench/peer_train.py DATA.yaml OUT BUDGET_S IMG BATCH``: no pretrained weights (none can be
downloaded here), no plots and no font check (its ``check_font`` asks the network for Arial.ttf even
with ``plots=False``), no settings sync or logger integrations, the CPU, data workers 0 (as synthgen's
on the CPU); Ultralytics picks its own threads on the CPU (``OMP_NUM_THREADS=1``, torch at
``cpu_count - 1``), and ``OUT/threads.txt`` records the number torch used, for synthgen to train with
the same. The optimizer is SGD at ``lr0`` 0.01 and momentum 0.9: what ``optimizer=auto`` picked for
a run this long until Ultralytics 8.4 made it MuSGD, whose Newton-Schulz steps took 91 % of a CPU step
here (10 s a batch of 8, against 0.9 s with SGD; ``bench/ABLATION.md``, "The peer"). Run it with
``YOLO_OFFLINE=1`` and ``YOLO_CONFIG_DIR`` set (as :mod:`bench.peer` does), so that nothing is looked up
online and the user's own Ultralytics settings are neither read nor changed.
"""

from __future__ import annotations

import sys
from pathlib import Path


def main(data: str, out: str, budget_s: str, img: str, batch: str) -> None:
    import torch
    import ultralytics.data.utils
    from ultralytics import YOLO, settings

    settings.update({"sync": False, **{name: False for name in ("clearml", "comet", "dvc", "mlflow", "raytune",
                                                                "tensorboard", "wandb")}})
    ultralytics.data.utils.check_font = lambda *args, **kwargs: None  # only plots use the font: no download
    out_dir = Path(out).resolve()
    model = YOLO("yolov8n-obb.yaml", task="obb")  # the architecture alone: trained from scratch
    threads = []
    model.add_callback("on_train_epoch_end", lambda trainer: threads.append(torch.get_num_threads()))
    model.train(data=data, time=float(budget_s) / 3600, epochs=10_000, imgsz=int(img), batch=int(batch), workers=0,
                optimizer="SGD", lr0=0.01, momentum=0.9, device="cpu", pretrained=False, amp=False, plots=False,
                project=str(out_dir.parent), name=out_dir.name, exist_ok=True, seed=0, verbose=False)
    (out_dir / "threads.txt").write_text(f"{max(threads) if threads else torch.get_num_threads()}\n")


if __name__ == "__main__":
    main(*sys.argv[1:])
