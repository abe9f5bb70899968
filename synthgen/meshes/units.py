"""Source units to metres: given, or guessed from the object's size.

Mesh files carry no units. The objects this project grasps are household items between
``MIN_SIZE_M`` and ``MAX_SIZE_M`` across, so the guess is the unit (m, cm or mm) that puts the
object's largest extent inside that range, nearest (in log scale) to a typical 15 cm. A size no
unit makes plausible is an error rather than a guess.
"""

from __future__ import annotations

import math

from synthgen.errors import UserError

SCALE_TO_M = {"m": 1.0, "cm": 0.01, "mm": 0.001}
MIN_SIZE_M = 0.01
MAX_SIZE_M = 1.0
TYPICAL_SIZE_M = 0.15


def _metres(size_m: float) -> str:
    if size_m >= 1000:
        return f"{size_m / 1000:.3g} km"
    if size_m >= 1:
        return f"{size_m:.3g} m"
    return f"{size_m * 1000:.3g} mm"


def resolve_units(largest_extent: float, units: str = "auto", where: str = "mesh") -> dict:
    """The ``units`` record for a mesh whose largest extent is ``largest_extent`` in source units.

    ``units`` is ``"auto"``, ``"m"``, ``"cm"`` or ``"mm"``. Raises UserError when the resulting size
    is not that of a household object.
    """
    if units != "auto":
        if units not in SCALE_TO_M:
            raise UserError(f"unknown units {units!r}; use auto, m, cm or mm")
        size_m = largest_extent * SCALE_TO_M[units]
        if not MIN_SIZE_M <= size_m <= MAX_SIZE_M:
            raise UserError(f"{where} is {_metres(size_m)} across in {units}; household objects are "
                            f"{_metres(MIN_SIZE_M)} to {_metres(MAX_SIZE_M)}: check the file's scale or --units")
        return {"source": units, "scale_to_m": SCALE_TO_M[units], "guessed": False}
    plausible = [u for u, s in SCALE_TO_M.items() if MIN_SIZE_M <= largest_extent * s <= MAX_SIZE_M]
    if not plausible:
        sizes = ", ".join(f"{_metres(largest_extent * s)} in {u}" for u, s in SCALE_TO_M.items())
        raise UserError(f"{where} is {largest_extent:.4g} units across ({sizes}): no unit makes it a household "
                        f"object of {_metres(MIN_SIZE_M)} to {_metres(MAX_SIZE_M)}; rescale the file or pass --units")
    best = min(plausible, key=lambda u: abs(math.log(largest_extent * SCALE_TO_M[u] / TYPICAL_SIZE_M)))
    return {"source": best, "scale_to_m": SCALE_TO_M[best], "guessed": True}


def describe_units(units: dict, size_m: float) -> str:
    """A phrase stating the units used (and whether they were guessed), for the CLI's report."""
    how = f"guessed from its size, {_metres(size_m)}" if units["guessed"] else "as given"
    return f"source units {units['source']} ({how})"
