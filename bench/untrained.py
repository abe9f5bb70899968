"""An untrained detector for the benches that time the network without a trained checkpoint: its
confidences start at 0.01, so nothing reaches NMS and the rows time the network alone."""

from __future__ import annotations

from pathlib import Path

import torch


def untrained_model(preset: str = "cpu", size: int | None = None):
    """The preset's :class:`detector.model.RotatedDetector` at ``size`` px (default: the preset's), initialised from seed 0 (every
    run times the same weights), with one 60x40 px anchor per angle and size."""
    from detector.model import RotatedDetector, preset_config

    config = preset_config(preset, size)
    anchors = torch.tensor([[60.0, 40.0, a] for a in config.angles] * config.num_sizes)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        return RotatedDetector(config, anchors)


def untrained_checkpoint(folder: Path, preset: str = "cpu", size: int | None = None) -> Path:
    """``folder/PRESET.pt``: :func:`untrained_model` saved as ``synthgen train`` saves a checkpoint, for
    :func:`detector.load`."""
    from detector.model import CLASS_NAMES

    model = untrained_model(preset, size)
    path = Path(folder) / f"{preset}.pt"
    torch.save({"model": model.state_dict(), "config": model.config.to_json(), "anchors": model.anchors,
                "class_names": list(CLASS_NAMES)}, path)
    return path
