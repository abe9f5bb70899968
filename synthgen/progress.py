"""Progress bars for long work: count, rate and ETA on stderr."""

from __future__ import annotations

import os
import sys
from typing import Iterable, TypeVar

from tqdm import tqdm

T = TypeVar("T")


def progress(iterable: Iterable[T] | None = None, *, total: int | None = None, desc: str = "", unit: str = "it",
             disable: bool = False):
    """A tqdm bar showing count, rate and ETA. Disabled under ``SYNTHGEN_QUIET=1``, in the processes of a
    group but the first (``RANK`` > 0: training processes draw one bar), or by ``disable``."""
    disable = disable or os.environ.get("SYNTHGEN_QUIET") == "1" or int(os.environ.get("RANK", 0)) > 0
    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=disable, file=sys.stderr,
                dynamic_ncols=True, mininterval=0.5, smoothing=0.1)
