"""Rendering on a Ray cluster: the same images, records and COCO files as the local backend.

:func:`synthgen.dataset.writer.render` stays the driver whichever backend runs: it prepares OUT, lists
the images that have no record yet and, at the end, assembles the COCO files from the per-image records.
This backend only replaces the local process pool. The missing indices are cut into tasks of at most
``chunk`` images; each task builds an :class:`~synthgen.dataset.pipeline.ImageMaker` (its sprites come from
the sprite cache, rendered into it on a miss) and writes every image with
:func:`~synthgen.dataset.writer.write_images`, as the local backend does. Image ``i``
depends only on ``(seed, i)``, so which node made which image changes no byte.

Every node must see OUT, the mesh library and the backgrounds at the same paths (a shared filesystem);
the driver makes the paths absolute before it sends the configuration. A shared sprite cache is rendered
once; otherwise each node fills its own with the same sprites.

Ray re-runs a failed task (``max_retries``, application errors and dead workers alike); the re-run skips
the images whose record an earlier attempt wrote. A task that still fails stops the render with a one-line
error once the tasks in flight have finished (no new ones start); finished images are kept, so the same
command resumes. A task killed mid-write leaves no partial file
under a final name (atomic writes), and the driver removes its temporaries when the render ends.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from synthgen.errors import UserError

if TYPE_CHECKING:
    from synthgen.dataset.config import RenderConfig

INSTALL = "pip install -e '.[ray]'"
DEFAULT_CHUNK = 200  # images per task: long enough to amortise a task's start, short enough to balance
POLL_S = 0.5  # how often the driver's progress bar reads the cluster-wide count
# Tasks in flight per CPU: enough to keep every CPU busy. After a failure no more are submitted and the
# driver waits for those in flight rather than cancelling them: in Ray 2.60 a cancel that races a task's
# completion can abort the driver (a RAY_CHECK in TaskManager::CompletePendingTask, seen here once).
IN_FLIGHT_PER_CPU = 2


def _import_ray():
    try:
        import ray
    except ImportError:
        raise UserError(f"--backend ray needs Ray, which is not installed: run {INSTALL} in the synthgen "
                        "checkout, or use --backend local") from None
    return ray


def select_backend(name: str, address: str | None = None, chunk: int = DEFAULT_CHUNK) -> "RayBackend | None":
    """The ``backend`` argument of :func:`~synthgen.dataset.writer.render` for ``--backend NAME``
    (``None``: the local process pool)."""
    if name == "ray":
        return RayBackend(address=address, chunk=chunk)
    if address is not None:
        raise UserError(f"--ray-address {address} needs --backend ray (the backend is {name})")
    return None


@dataclass
class RayBackend:
    """Writes the missing images of a render as Ray tasks; pass it as ``backend`` to ``writer.render``.

    ``address``: ``None`` starts a local Ray instance with this machine's cores when the render begins (and
    shuts it down after); ``auto`` or ``ray://HOST:PORT`` joins that cluster at once, so a wrong address
    fails before OUT is touched. A Ray instance this process has already joined is used as it is.
    ``chunk``: the most images per task. ``max_retries``: re-runs of a failed task.
    ``fail_once``: for testing retries only -- the first task attempt that finds no file at this path
    creates it and raises after writing one image.
    """

    address: str | None = None
    chunk: int = DEFAULT_CHUNK
    max_retries: int = 3
    fail_once: Path | None = None
    _owns_connection: bool = field(default=False, init=False, repr=False)

    def __post_init__(self):
        if self.chunk < 1:
            raise UserError(f"--ray-chunk must be at least 1 (got {self.chunk})")
        if self.max_retries < 0:
            raise UserError(f"max_retries must be non-negative (got {self.max_retries})")
        if self.address is not None and self.address != "auto" and not self.address.startswith("ray://"):
            raise UserError(f"--ray-address {self.address!r} must be 'auto' (on a node of the cluster) or "
                            "ray://HEAD:10001 (the head's Ray Client port), or be left out for a local instance")
        ray = _import_ray()  # fail before OUT is touched
        if self.address is not None and not ray.is_initialized():
            self._connect(ray)

    def __call__(self, config: RenderConfig, todo: list[int], bar) -> None:
        """Write images ``todo`` of ``config``, advancing ``bar`` as images finish anywhere on the cluster."""
        ray = _import_ray()
        if not ray.is_initialized():
            self._connect(ray)
        try:
            self._run(ray, config, todo, bar)
        finally:
            if self._owns_connection:
                ray.shutdown()
                self._owns_connection = False

    def _connect(self, ray) -> None:
        """Start a local Ray instance (no ``address``) or join the cluster at ``address``."""
        quiet = dict(logging_level=logging.ERROR, log_to_driver=False)
        if self.address is None:
            ray.init(address="local", num_cpus=os.cpu_count() or 1, include_dashboard=False, **quiet)
        else:
            try:
                ray.init(address=self.address, **quiet)
            except Exception as exc:  # Ray raises ConnectionError, ValueError or RuntimeError here
                message = str(exc).strip().splitlines()[0].rstrip(".") if str(exc).strip() else type(exc).__name__
                hint = (" (with token authentication, Ray's default, a ray:// client needs RAY_AUTH_MODE=token and "
                        "the cluster's ~/.ray/auth_token)" if self.address.startswith("ray://") else "")
                raise UserError(f"cannot join the Ray cluster at --ray-address {self.address}: {message}{hint}; "
                                "start one with 'ray start --head', or leave out --ray-address for a local "
                                "instance") from None
        self._owns_connection = True

    def _run(self, ray, config: RenderConfig, todo: list[int], bar) -> None:
        """Submit the tasks, then poll: collect finished ones (a failure stops the render) and move the bar."""
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        size = min(self.chunk, max(1, math.ceil(len(todo) / (2 * cpus))))  # every CPU busy on small runs
        counter = ray.remote(num_cpus=0)(ImageCounter).remote()
        task = ray.remote(_write_images).options(num_cpus=1, max_retries=self.max_retries, retry_exceptions=True)
        shared = ray.put(_absolute(config))
        fail_once = None if self.fail_once is None else Path(self.fail_once).absolute()
        chunks = [todo[k:k + size] for k in range(0, len(todo), size)]
        chunks.reverse()  # popped from the end: in index order
        pending, failure, shown = {}, None, 0
        try:
            while chunks or pending:
                while chunks and failure is None and len(pending) < IN_FLIGHT_PER_CPU * cpus:
                    indices = chunks.pop()
                    pending[task.remote(shared, indices, counter, fail_once)] = indices
                if not pending:
                    break
                ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=POLL_S)
                for ref in ready:
                    indices = pending.pop(ref)
                    try:
                        ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        failure = failure or self._failure(ray, exc, indices)
                done = min(ray.get(counter.count.remote()), len(todo))
                bar.update(done - shown)
                shown = done
        except KeyboardInterrupt:  # stop the other tasks (their atomic writes leave nothing partial)
            for ref in pending:
                ray.cancel(ref)
            raise
        if failure is not None:
            raise failure from None
        bar.update(len(todo) - shown)  # every task succeeded: all of todo is written

    def _failure(self, ray, exc, indices: list[int]) -> Exception:
        """What a task that failed ``max_retries + 1`` times raises on the driver."""
        cause = exc.cause if isinstance(exc, ray.exceptions.RayTaskError) else exc
        if isinstance(cause, (UserError, OSError)):
            return cause  # the writer reports these as the local backend does (bad input, disk full, ...)
        detail = str(cause).strip().splitlines()[0] if str(cause).strip() else "no message"
        retries = f"{self.max_retries} retr{'y' if self.max_retries == 1 else 'ies'}"
        return UserError(f"the Ray task rendering images {indices[0]}..{indices[-1]} still failed after {retries} "
                         f"({type(cause).__name__}: {detail}); fix the cause and re-run the same command to "
                         "resume (finished images are kept)")


def _absolute(config: RenderConfig) -> RenderConfig:
    """``config`` with absolute paths: a worker's working folder may differ from the driver's."""
    return config.replace(meshes=config.meshes.absolute(), backgrounds=config.backgrounds.absolute(),
                          out=config.out.absolute(), cache_dir=config.cache_dir.absolute())


class ImageCounter:
    """A Ray actor counting images written anywhere on the cluster (the driver's bar shows its rate)."""

    def __init__(self):
        self.images = 0

    def add(self, images: int) -> None:
        self.images += images

    def count(self) -> int:
        return self.images


# One ImageMaker per worker process: Ray reuses processes across tasks, and their sprites in memory with them.
_MAKER = None


def _write_images(config: RenderConfig, indices: list[int], counter, fail_once: Path | None) -> int:
    """A Ray task: write the images ``indices`` that have no record yet; return how many it wrote."""
    global _MAKER
    from synthgen.dataset.makers import image_maker
    from synthgen.dataset.writer import record_path, write_images

    if _MAKER is None or _MAKER.config != config:
        import cv2

        cv2.setNumThreads(1)  # one core per task: the tasks are the parallelism
        _MAKER = image_maker(config)

    def landed(images: int) -> None:
        counter.add.remote(images)
        if fail_once is not None and _claim(fail_once):
            raise RuntimeError(f"failure injected for testing retries (marker {fail_once})")

    todo = [i for i in indices if not record_path(config.out, i).is_file()]  # an earlier attempt's are kept
    return write_images(_MAKER, todo, landed)


def _claim(marker: Path) -> bool:
    """Create ``marker``; False when it exists already (so exactly one attempt fails)."""
    try:
        marker.open("x").close()
    except FileExistsError:
        return False
    return True
