"""``synthgen backgrounds capture-sim``: views of the grasp cell's table from its own camera.

Each view i is drawn from ``default_rng([seed, i])`` alone, with the trials' own scenery
(:class:`grasp.scenery.Scenery`): a table top as the trials draw them, a light as they draw it, and the
distractors they stand on the table; the arm rests at its home posture, beside the view. Training on
these puts the detector's backgrounds in the very scenes it will grasp in, as the paper captured its
own table. Each view keeps its camera (``NAME.camera.json``: K, the pose over the table, z = 0, and the
light's direction) and depth (``NAME.depth.npz``), so ``render --mode scene`` stands its objects on this
table, lit from there, and renders them from this camera.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from grasp.camera import CellLighting
from grasp.cell import Cell
from grasp.scenery import Scenery
from grasp.trials import place_distractors
from synthgen import atomic
from synthgen.dataset.backdrops import write_sidecars
from synthgen.dataset.backgrounds import encode_jpeg
from synthgen.errors import UserError
from synthgen.progress import progress


def capture_sim(out: str | Path, n: int, seed: int = 0, scenery: Scenery | None = None) -> list[Path]:
    """Write ``n`` JPEG views of the cell's table to ``out`` (``sim-cell-NNN.jpg``); return their paths."""
    if n < 1:
        raise UserError(f"--n must be at least 1 (got {n})")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"backgrounds folder {out} is a file: pass a folder")
    scenery = Scenery.make() if scenery is None else scenery
    cell = Cell()
    written = []
    try:
        for i in progress(range(n), total=n, desc="sim backgrounds", unit="img"):
            rng = np.random.default_rng([seed, i])
            cell.table_texture_bgr = scenery.table_texture(rng)
            cell.reset()
            cell.lighting = CellLighting.sample(rng)
            if scenery.distractors:
                place_distractors(cell, scenery, rng)
            frame = cell.capture()
            path = out / f"sim-cell-{i:03d}.jpg"
            write_sidecars(path, cell.camera, frame.depth_m, table_is_world=True,
                           light_toward_world=cell.lighting.toward_light_world)
            # Last: a photo is listed only with its camera beside it.
            atomic.write_bytes(path, encode_jpeg(frame.rgb[..., ::-1], drawn=True))
            written.append(path)
    finally:
        cell.close()
    return written
