"""The paper's one-stage rotated ellipse/rectangle detector, its training, evaluation and inference.

``detector.load(W).detect(image_bgr)`` -> ``[Detection(shape, rbox, score), ...]`` is what the grasp
trials call; ``W`` is a checkpoint from ``synthgen train`` or ``"classical"`` for the OpenCV baseline.
Modules, in the order data flows: data (COCO-rotated reading, augmentation), anchors, darknet53, ifpf,
inception, mrf, model (presets, decoding), loss, train, detect, evaluate, classical, plots, cli.
The names below load torch on first use, so that ``synthgen --help`` stays fast.
"""

__all__ = ["Detection", "Detector", "draw", "load"]


def __getattr__(name):
    if name in __all__:
        from detector import detect

        return getattr(detect, name)
    raise AttributeError(f"module 'detector' has no attribute {name!r}")
