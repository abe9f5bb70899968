"""Run every benchmark module (or those named on the command line) and print one table."""

from __future__ import annotations

import importlib
import pkgutil
import sys
import time

import bench


def _modules(names: list[str]) -> list[str]:
    found = sorted(m.name for m in pkgutil.iter_modules(bench.__path__) if m.name.startswith("bench_"))
    if not names:
        return found
    unknown = [n for n in names if f"bench_{n}" not in found and n not in found]
    if unknown:
        sys.exit(f"error: unknown benchmark(s) {', '.join(unknown)}; available: {', '.join(found)}")
    return [n if n.startswith("bench_") else f"bench_{n}" for n in names]


def _format(value: float) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def main(argv: list[str]) -> None:
    rows = []
    for name in _modules(argv):
        t0 = time.perf_counter()
        module = importlib.import_module(f"bench.{name}")
        for row in module.run():
            rows.append((name.removeprefix("bench_"), row))
        print(f"[{name} done in {time.perf_counter() - t0:.1f} s]", file=sys.stderr)
    headers = ("bench", "figure", "value", "unit", "compared with")
    table = [headers] + [(b, r.figure, _format(r.value), r.unit, r.compared_with) for b, r in rows]
    widths = [max(len(str(line[i])) for line in table) for i in range(len(headers))]
    for k, line in enumerate(table):
        print(" | ".join(str(c).ljust(w) for c, w in zip(line, widths)).rstrip())
        if k == 0:
            print("-|-".join("-" * w for w in widths))


if __name__ == "__main__":
    main(sys.argv[1:])
