"""The dataset stage: backgrounds, compositing with occlusion, per-image records, COCO/DOTA/YOLO-OBB files.

``synthgen render`` (:func:`synthgen.dataset.writer.render`) turns the mesh library and a folder of
backgrounds into ``OUT/images/{split}/``, ``OUT/annotations/instances_{split}.json`` and ``OUT/dataset.json``.
"""
