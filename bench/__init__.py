"""Benchmarks: each ``bench/bench_*.py`` module defines ``run() -> list[Row]``; ``make bench`` prints them all."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


@dataclass(frozen=True)
class Row:
    """One measured figure and what it is compared with in the same run."""

    figure: str
    value: float
    unit: str
    compared_with: str = ""


def add_textured_scans(library: Path) -> list[str]:
    """Import every scan of ``../shared/data/ycb-textured`` into ``library`` as the user path does (each kind
    fitted, none given): the ten cans and boxes fit, the mug is refused and left out. The names added."""
    from synthgen.errors import UserError
    from synthgen.meshes.library import add

    added = []
    for scan in sorted((SHARED / "ycb-textured").glob("*/textured.obj")):
        try:
            added.append(add(scan, name=scan.parent.name, library=library).name)
        except UserError:
            continue  # no primitive fits it: the library refuses it, as `synthgen meshes add` does
    return added
