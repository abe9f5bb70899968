"""The network of a checkpoint as ONNX, run by onnxruntime in ``detect`` and ``eval`` on the CPU.

``synthgen export-model W.pt --onnx`` writes ``W.onnx`` beside it: the network alone (decoding and
rotated NMS stay in :mod:`detector.detect`), input ``images`` (1, 3, H, W) in [0, 1] with H and W any
multiples of 32 (the trained square and video's rectangular letterbox alike), output ``raw`` as the
torch model returns it, and the SHA-256 of ``W.pt`` in its metadata. :func:`detector.load` then
runs ``W.onnx`` instead of torch on the CPU while it still matches ``W.pt``, being faster: per 416x416
``detect()`` of the cpu preset, 29-30 vs 37-41 ms of CPU time with one thread and 93-105 vs 177-388 ms
with two, in two runs of ``python -m bench onnx`` on a 2-core machine shared with other work (load
average 6-8; the two-thread figures mostly measure threads waiting); raw outputs equal to 5e-7. Both are optional:
the ``onnx`` extra (``pip install -e .[onnx]``) brings onnx and onnxscript (torch's exporter needs
them) and onnxruntime.
"""

from __future__ import annotations

import hashlib
import logging
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from synthgen.atomic import atomic_path
from synthgen.errors import UserError

DIGEST_KEY = "synthgen_checkpoint_sha256"
MAX_SIDE = 2048  # px: the largest canvas side an export takes


def checkpoint_digest(path: Path) -> str:
    """SHA-256 of a checkpoint file: which ``.pt`` an ``.onnx`` was exported from."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def export_onnx(weights: str | Path) -> Path:
    """Write the network of checkpoint ``weights`` as ONNX beside it (``.onnx``); returns the path."""
    from detector.detect import load_checkpoint
    from detector.model import ModelConfig, RotatedDetector

    try:
        import onnx
        import onnxscript  # noqa: F401 -- torch's exporter imports it; say so here rather than deep inside
    except ImportError as exc:
        raise UserError(f"export-model --onnx needs onnx and onnxscript ({exc.name} is missing): "
                        "pip install -e '.[onnx]'") from exc
    weights = Path(weights)
    ckpt = load_checkpoint(weights, "cpu")
    config = ModelConfig.from_json(ckpt["config"])
    model = RotatedDetector(config, torch.as_tensor(ckpt["anchors"]))
    model.load_state_dict(ckpt["model"])
    model.eval()
    out = weights.with_suffix(".onnx")
    x = torch.zeros(1, 3, config.img, config.img)
    exporter_log = logging.getLogger("torch.onnx")
    level = exporter_log.level
    with atomic_path(out) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's notes (torchvision absent, deprecations) are not the user's
        exporter_log.setLevel(logging.ERROR)
        try:
            rows, cols = (32 * torch.export.Dim(name, min=1, max=MAX_SIDE // 32) for name in ("rows", "cols"))
            program = torch.onnx.export(model, (x,), input_names=["images"], output_names=["raw"], dynamo=True,
                                        verbose=False, dynamic_shapes={"images": {2: rows, 3: cols}})
        finally:
            exporter_log.setLevel(level)
        proto = program.model_proto
        onnx.helper.set_model_props(proto, {DIGEST_KEY: checkpoint_digest(weights)})
        onnx.save(proto, str(tmp))
    return out


class OnnxNetwork:
    """An onnxruntime session standing in for a :class:`~detector.model.RotatedDetector` in
    :class:`~detector.detect.Detector`: same ``config``, ``anchors`` and ``raw = network(images)``."""

    def __init__(self, session, config, anchors: torch.Tensor):
        self.session, self.config, self.anchors = session, config, anchors.float()

    def to(self, device):
        return self

    def eval(self):
        return self

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        (raw,) = self.session.run(None, {"images": np.ascontiguousarray(images.cpu().numpy(), dtype=np.float32)})
        return torch.from_numpy(raw)


def cpu_session(path: Path):
    """An onnxruntime session of ``path`` on the CPU with the threads torch would use."""
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def onnx_network(weights: Path, config, anchors: torch.Tensor, any_size: bool = False) -> OnnxNetwork | None:
    """The network of ``weights`` run by onnxruntime, when ``weights`` with ``.onnx`` was exported from
    this very checkpoint and onnxruntime is installed; else None (a stale export is named in a warning).
    ``any_size``: only an export that takes any canvas size (not an older one of the square alone)."""
    path = Path(weights).with_suffix(".onnx")
    if not path.is_file():
        return None
    try:
        import onnxruntime  # noqa: F401 -- installed? (the onnx extra)
    except ImportError:
        return None
    session = cpu_session(path)
    if session.get_modelmeta().custom_metadata_map.get(DIGEST_KEY) != checkpoint_digest(weights):
        print(f"warning: {path} was exported from another {Path(weights).name}; running torch instead "
              f"(re-run `synthgen export-model {weights} --onnx`)", file=sys.stderr)
        return None
    if any_size and not all(isinstance(n, str) for n in session.get_inputs()[0].shape[2:]):
        print(f"warning: {path} takes only the {config.img}x{config.img} canvas; running torch on the rectangular "
              f"letterbox (re-run `synthgen export-model {weights} --onnx` for an export of any size)", file=sys.stderr)
        return None
    return OnnxNetwork(session, config, anchors)
