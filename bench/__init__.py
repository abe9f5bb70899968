"""Benchmarks: each ``bench/bench_*.py`` module defines ``run() -> list[Row]``; ``make bench`` prints them all."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Row:
    """One measured figure and what it is compared with in the same run."""

    figure: str
    value: float
    unit: str
    compared_with: str = ""
