"""Writing a dataset: images and per-image label records, resumable and identical for any worker count.

Image ``i`` is a pure function of the configuration and ``i`` (:meth:`ImageMaker.make`), so workers may
take indices in any order. Each finished image leaves two files, written atomically: the image, then
its record ``records/NNNNNN.json`` -- the record is the proof of completion. A killed run (``kill -9``
included) is resumed by running the same command again: indices with a record are skipped, stale
temporary files are removed, and the COCO files are assembled from the records at the end, so the
result is byte-identical to an uninterrupted run.

``OUT/.synthgen-render.json`` holds the fingerprint of the command that started the folder and hashes of
its inputs' contents (each library object's files, each background's bytes); another command, or the same
command on changed inputs (an object replaced under the same name), is refused (``--overwrite`` starts over).
"""

from __future__ import annotations

import errno
import json
import multiprocessing
import platform
import shlex
import shutil
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from synthgen import __version__, atomic
from synthgen.dataset import coco
from synthgen.dataset.config import SPLITS, RenderConfig
from synthgen.errors import UserError, output_folder, place_error, warn
from synthgen.memory import WORKER_BUDGET_BYTES
from synthgen.progress import progress

RUN_FILE = ".synthgen-render.json"
RECORDS = "records"
CHUNK = 8  # images per task handed to a worker
#: Fingerprint keys whose defaults the inputs decide (the table-top share: photos or synthgen's drawings).
DECIDED_BY_INPUTS = {"procedural_backgrounds"}


def record_path(out: Path, index: int) -> Path:
    return out / RECORDS / f"{index:06d}.json"


def command_line(config: RenderConfig) -> str:
    """The ``synthgen render`` command that makes ``config`` (used when called from Python)."""
    fp = config.fingerprint()
    args = ["synthgen", "render", "--meshes", str(config.meshes), "--backgrounds", str(config.backgrounds),
            "--out", str(config.out), "-n", str(config.n), "--seed", str(config.seed),
            "--workers", str(config.workers), "--camera", config.camera,
            "--elevation", config.elevation, "--distance", config.distance, "--roll", config.roll,
            "--objects-per-image", "{}:{}".format(*config.objects_per_image),
            "--max-overlap", str(config.max_overlap), "--blend", config.blend,
            "--appearance", config.appearance, "--image-format", config.image_format,
            "--split", ":".join(f"{f:g}" for f in fp["split"]), "--min-visible", str(config.min_visible),
            "--viewpoints", str(config.viewpoints),
            *(["--more-train", str(config.more_train)] if config.more_train else []),
            "--sprite-cache", "on" if config.sprite_cache else "off", "--mode", config.mode,
            "--distractors", config.distractors, "--realism", config.realism,
            "--procedural-backgrounds", str(config.procedural_backgrounds)]
    if config.mode == "scene":
        args += ["--plain-photo", config.plain_photo]
    if config.procedural_objects:
        args += ["--procedural-objects", str(config.procedural_objects)]
    if config.partly_seen != "drop":
        args += ["--partly-seen", config.partly_seen]
    for flag, value in (("--width", config.width), ("--height", config.height), ("--fx", config.fx),
                        ("--fy", config.fy)):
        if value is not None:
            args += [flag, str(value)]
    if not config.augment:
        args.append("--no-augment")
    return shlex.join(args)


def _prepare_out(config: RenderConfig, command: str, overwrite: bool, inputs: dict) -> Path:
    """Create or check OUT: resume the same command on the same inputs (``inputs``: their content digests),
    refuse another command or changed inputs, start over with ``overwrite``."""
    out, fingerprint = config.out, config.fingerprint()
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file: pass a folder for the dataset")
    run_file = out / RUN_FILE
    contents = list(out.iterdir()) if out.is_dir() else []
    if contents == [run_file]:  # a run that failed before its first image: start afresh, whatever the command
        run_file.unlink()
        contents = []
    if contents:
        if not run_file.is_file():
            raise UserError(f"--out {out} is not empty and holds no synthgen dataset: choose an empty or new folder")
        try:
            previous = json.loads(run_file.read_text())
            previous["fingerprint"], previous["command"]  # noqa: B018 -- presence check
        except (ValueError, KeyError, TypeError):
            previous = None
        if overwrite:
            for p in contents:
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    p.unlink()
        elif previous is None:
            raise UserError(f"--out {out}: its {RUN_FILE} is damaged, so the run cannot be resumed safely: "
                            "add --overwrite to start over")
        else:
            changed = sorted(k for k in fingerprint.keys() | previous["fingerprint"].keys()  # a key may be absent
                             if previous["fingerprint"].get(k) != fingerprint.get(k))
            inputs_changed = "inputs" in previous and previous["inputs"] != inputs
            if changed and not (inputs_changed and set(changed) <= DECIDED_BY_INPUTS):
                raise UserError(f"--out {out} was rendered by a different command (it differs in "
                                f"{', '.join(changed)}): re-run '{previous['command']}' to resume it, or add "
                                "--overwrite to start over")
            if "inputs" not in previous:
                warn(f"--out {out} was started by an older synthgen that kept no hashes of its meshes and "
                     "backgrounds: resuming without checking that they are unchanged")
            elif inputs_changed:
                raise UserError(f"--out {out} was started from other inputs: "
                                f"{_changed_inputs(previous['inputs'], inputs)} since then; restore them and re-run "
                                "to resume, or add --overwrite to start over")
    if not run_file.is_file():
        try:
            atomic.write_json(run_file, {"fingerprint": fingerprint, "inputs": inputs, "command": command})
        except OSError as exc:
            raise _write_error(exc, out) from None
    return out


def _changed_inputs(before: dict, now: dict) -> str:
    """What differs between two :meth:`~synthgen.dataset.pipeline.Inputs.digests`, in words (the first few)."""
    changes = []
    for key, what in (("objects", "mesh library object"), ("backgrounds", "background")):
        old, new = before.get(key, {}), now[key]
        changes += [f"{what} {name!r} {'changed' if name in new and name in old else 'added' if name in new else 'removed'}"
                    for name in sorted(set(old) | set(new)) if old.get(name) != new.get(name)]
    return ", ".join(changes[:3]) + (f" and {len(changes) - 3} more" if len(changes) > 3 else "")


def _write_error(exc: OSError, out: Path) -> UserError:
    """The one-line message for a failed write into OUT (or, naming it, elsewhere: the sprite cache)."""
    if exc.filename is not None and Path(out).resolve() not in [Path(exc.filename).resolve(),
                                                                *Path(exc.filename).resolve().parents]:
        return place_error(exc)
    if exc.errno == errno.ENOSPC:
        return UserError(f"disk full while writing {out}: free some space, then re-run the same command "
                         "to resume (finished images are kept)")
    return UserError(f"cannot write to --out {out}: {exc.strerror}; choose a writable folder")


def _remove_stale_temporaries(out: Path) -> None:
    """Temporary files a killed run left behind (atomic writes are ``.NAME.*.tmp.EXT`` beside their target)."""
    for folder in [out, out / RECORDS, out / "annotations", *(out / "images" / s for s in SPLITS)]:
        if folder.is_dir():
            for p in folder.glob(".*.tmp*"):
                p.unlink(missing_ok=True)


# One ImageMaker per worker process, built by the pool initializer (it holds sprites and backgrounds).
_MAKER = None


def _init_worker(config: RenderConfig, inputs, single_core: bool) -> None:
    global _MAKER
    from synthgen.dataset.makers import image_maker

    if single_core:
        import cv2

        cv2.setNumThreads(1)  # one core per worker: the pool is the parallelism
    _MAKER = image_maker(config, inputs)


def _store(out: Path, index: int, image_bytes: bytes, record: dict) -> None:
    """Write image ``index``, then its record (the proof of completion), each atomically."""
    atomic.write_bytes(out / "images" / record["split"] / record["file_name"], image_bytes)
    atomic.write_json(record_path(out, index), record, indent=None)


def write_images(maker, indices: list[int], done=lambda k: None) -> int:
    """Make each of ``indices`` with ``maker`` (an ImageMaker) and store it -- the one image-writing step of
    every backend (this module's pool, :mod:`synthgen.dataset.ray_backend`). The writes (and their fsyncs)
    run in a second thread so the disk waits overlap making the next image; ``done(k)`` is told as images
    land. Returns the count."""
    out = maker.config.out
    with ThreadPoolExecutor(1) as io:
        pending = []
        for index in indices:
            pending.append(io.submit(_store, out, index, *maker.make(index)))
            while pending and pending[0].done():
                pending.pop(0).result()
                done(1)
        for future in pending:
            future.result()
            done(1)
    return len(indices)


def _write_chunk(indices: list[int]) -> int:
    return write_images(_MAKER, indices)


def _pending(config: RenderConfig) -> list[int]:
    """Indices without a record, or whose image has gone since (a re-run renders it again)."""
    images = config.out / "images"
    return [i for r in config.written_ranges.values() for i in r if not record_path(config.out, i).is_file()
            or not (images / config.split_of(i) / config.file_name(i)).is_file()]


def render(config: RenderConfig, command: str | None = None, overwrite: bool = False, backend=None) -> dict:
    """Render the dataset of ``config`` into ``config.out`` (resuming a previous run); return dataset.json.

    ``backend``: ``None`` for this machine's process pool (``config.workers``), or a callable
    ``backend(config, todo, bar)`` that writes images ``todo`` with :func:`write_images` and advances the
    progress ``bar`` (:class:`synthgen.dataset.ray_backend.RayBackend`); the same bytes either way.
    """
    from synthgen.dataset.pipeline import ImageMaker

    inputs = ImageMaker.check_inputs(config)  # meshes, backgrounds, sizes: fail before OUT is touched
    if config.sprite_cache:
        output_folder(config.cache_dir, "--cache-dir")
    command = command or command_line(config)
    out = _prepare_out(config, command, overwrite, inputs.digests())
    _remove_stale_temporaries(out)
    todo = _pending(config)
    total = config.written_count
    try:
        if todo:
            bar = progress(total=total, desc="render", unit="img")
            bar.update(total - len(todo))
            with bar:
                if backend is not None:
                    backend(config, todo, bar)
                    _remove_stale_temporaries(out)  # of a task killed mid-write, then retried by the backend
                elif config.workers == 1:
                    _init_worker(config, inputs, single_core=False)
                    write_images(_MAKER, todo, bar.update)
                else:
                    chunks = [todo[k:k + CHUNK] for k in range(0, len(todo), CHUNK)]
                    with ProcessPoolExecutor(config.workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_init_worker, initargs=(config, inputs, True)) as pool:
                        for done in as_completed([pool.submit(_write_chunk, c) for c in chunks]):
                            bar.update(done.result())
        return _assemble(config, inputs)
    except BrokenProcessPool:
        written = total - len(_pending(config))
        raise UserError(f"a render worker died with {written} of {total} images written to {out} (killed "
                        "from outside, most often by the system for lack of memory: a worker holds up to "
                        f"{WORKER_BUDGET_BYTES / 2**30:.1f} GB); re-run the same command to resume, with fewer "
                        "--workers if memory is short") from None
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EACCES, errno.EROFS, errno.EPERM, errno.ENOTDIR):
            raise _write_error(exc, out) from None
        raise


def _assemble(config: RenderConfig, inputs) -> dict:
    """Write ``annotations/instances_{split}.json`` and ``dataset.json`` from the per-image records;
    ``inputs`` (:class:`~synthgen.dataset.pipeline.Inputs`) says which backgrounds, distractors and
    procedural objects each split was given."""
    from synthgen.dataset.pipeline import split_distractors

    out = config.out
    run = json.loads((out / RUN_FILE).read_text())
    info = {"description": "synthgen synthetic dataset", "version": __version__,
            "coordinates": "pixel centres: (0, 0) is the centre of the top-left pixel; rbox angle in degrees"}
    per_class, per_object, per_split, ignored = Counter(), Counter(), {}, 0
    # the splits whose backgrounds and distractors dataset.json lists: all, or those a --more-train run wrote
    listed = {split for split, r in config.written_ranges.items() if r or not config.more_train}
    for split, indices in config.written_ranges.items():
        records = [json.loads(record_path(out, i).read_text()) for i in indices]
        doc = coco.assemble(records, info)
        atomic.write_json(out / "annotations" / f"instances_{split}.json", doc, indent=None)
        per_split[split] = {"images": len(doc["images"]), "annotations": len(doc["annotations"])}
        kept = [a for a in doc["annotations"] if not coco.is_ignored(a)]
        ignored += len(doc["annotations"]) - len(kept)
        per_class.update(a["shape"] for a in kept)
        per_object.update(a["object"] for a in kept)
    summary = {
        "command": run["command"],
        "seed": config.seed,
        "config": config.fingerprint(),
        "versions": _versions(),
        "counts": {"images": config.written_count, "splits": per_split, "per_class": dict(sorted(per_class.items())),
                   "per_object": dict(sorted(per_object.items())),
                   **({"ignored": ignored} if config.partly_seen == "ignore" else {})},
        "backgrounds": {split: names if split in listed else []
                        for split, names in inputs.split_background_names().items()},
        "distractors": {split: [d.asset.name for d in distractors] if split in listed else []
                        for split, distractors in split_distractors(config, inputs.folder_distractors).items()},
        **({"procedural_objects": {split: [o.record() for o in objects] for split, objects in inputs.procedural.items()}}
           if config.procedural_objects else {}),
    }
    atomic.write_json(out / "dataset.json", summary)
    return summary


def _versions() -> dict:
    import cv2
    import numpy
    import pyrender

    return {"synthgen": __version__, "python": platform.python_version(), "numpy": numpy.__version__,
            "opencv": cv2.__version__, "pyrender": getattr(pyrender, "__version__", "unknown")}
