"""Image ``i`` of a dataset: a pure function of the configuration and ``i``.

Each library object has a *bank* of views per split: viewpoints spread evenly over the allowed part of
the view sphere (a Fibonacci spiral, distances stratified, rolls uniform), each with its own random
lights, material jitter and resting pose, drawn from ``default_rng([seed, split, name])`` alone. The
largest split's banks hold ``--viewpoints`` views, the others as many in proportion to their images
(at least one), so a render is reused as often in every split and no val or test image reuses a train
render. A bank entry renders to one sprite, so thousands of images reuse a few hundred renders through
the :class:`~synthgen.render.sprites.SpriteCache`; ``--sprite-cache off`` renders the same entries
afresh for every pasted object (the naive pipeline: the same bytes, far slower).

Splits are disjoint in everything pasted: each split has its own backgrounds
(:meth:`~synthgen.dataset.backgrounds.BackgroundSet.split`) and its own procedural distractors
(:func:`~synthgen.meshes.distractors.procedural_distractors` seeded by the split); meshes from a
``--distractors`` folder are shared, like library objects, with renders of their own per split. Each
image record names its background file and distractor sprites, each annotation its sprite's cache key.
``--more-train N`` writes only images ``n`` to ``n + N - 1`` of the same command, all of the train split
(:attr:`~synthgen.dataset.config.RenderConfig.written_ranges`): what ``synthgen train`` tops a small dataset
up with (:mod:`detector.fresh`).

Image ``i`` draws everything else from ``np.random.default_rng([seed, i])``: background view, the
number of objects, which objects and bank entries, the distance each is placed at (scale = rendered
distance / placed distance, within 20 % of the render and inside ``--distance``), positions, blend
modes and the photometric augmentation; its distractors (none in :data:`NO_DISTRACTOR_SHARE` of the
images, else one to three) come from ``default_rng([seed, i, DISTRACTOR_STREAM])``. Distractors carry no
labels but are pasted in depth order with the objects, so a label's visibility counts what they hide.

``--procedural-objects SHARE`` mixes generated cans and boxes (:mod:`synthgen.meshes.procedural`) into the
library: each split has its own bank of them (:func:`split_procedural_objects`: ``PROCEDURAL_OBJECTS`` in
the largest split, the others in proportion, seeded by the split, so val and test never see train's), each
object ``PROCEDURAL_VIEWS`` views, so their sprites cost about as much as a few library objects' and are
reused. Each object an image holds is then one of its split's procedural objects with probability SHARE,
drawn from ``default_rng([seed, i, PROCEDURAL_STREAM])`` (:func:`pick_object`); SHARE 0 draws nothing.
They are labelled as library objects are: their primitive is the one they were generated as.

``--procedural-backgrounds SHARE`` does the same for backgrounds: each split has its own bank of procedural table
tops (:func:`split_table_tops`: ``PROCEDURAL_BACKGROUNDS`` in the largest split, the others in proportion,
seeded by the split; written once under ``--cache-dir``), and an image's background is one of them with
probability SHARE, drawn from ``default_rng([seed, i, BACKGROUND_STREAM])`` (:func:`pick_background`).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from synthgen.dataset import coco
from synthgen.dataset.augment import encode, photometric
from synthgen.dataset.backgrounds import MAX_DEMO_SIDE, BackgroundSet, background_view, listing, table_tops, warn
from synthgen.dataset.composite import BLEND_MODES, SpritePixels, composite, place, prepare
from synthgen.dataset.config import SPLITS, RenderConfig
from synthgen.errors import UserError, output_folder
from synthgen.meshes import LibraryEntry, load_library
from synthgen.meshes.distractors import load_distractors, procedural_distractors
from synthgen.meshes.procedural import KINDS, ProceduralObject, procedural_object
from synthgen.render.appearance import FIXED_APPEARANCE, sample_appearance
from synthgen.render.lighting import sample_lighting
from synthgen.memory import SPRITE_BUDGET_BYTES, BoundedCache
from synthgen.render.renderer import RenderAsset, asset_cache, load_asset, prepare_asset
from synthgen.render.sprites import (SpriteCache, render_sprite, render_unlabelled_sprite, sample_stable_pose,
                                     sprite_renderer)
from synthgen.render.viewpoints import Viewpoint, fibonacci_viewpoints
from synthgen.scene import Appearance, Lighting

MAX_RESCALE = 1.2  # a sprite is pasted at 1/1.2 .. 1.2 times its rendered size
SPLIT_STREAM = {name: k + 1 for k, name in enumerate(SPLITS)}  # the split's word in bank seeds
DISTRACTOR_STREAM = 0xD157
#: Procedural distractor meshes of the largest split (others in proportion, at least two), and views of each.
PROCEDURAL_DISTRACTORS, DISTRACTOR_VIEWS = 36, 4
#: Share of images without distractors; the others hold one to three.
NO_DISTRACTOR_SHARE = 0.4
PROCEDURAL_STREAM = 0x9C0B
#: Procedural objects of the largest split (others in proportion, at least two), and views of each: 32 x 8
#: = 256 sprites, as many as four library objects at the default 64 views.
PROCEDURAL_OBJECTS, PROCEDURAL_VIEWS = 32, 8
BACKGROUND_STREAM = 0xBA6D
#: Procedural table tops of the largest split (others in proportion, at least two), each 1.5 times the image's
#: size so that views of one are crops at several scales, as of a photo.
PROCEDURAL_BACKGROUNDS, TABLE_TOP_SCALE = 24, 1.5


@dataclass(frozen=True)
class BankEntry:
    """One view of one object: everything that decides its sprite."""

    viewpoint: Viewpoint
    lighting: Lighting
    appearance: Appearance
    stable_pose: int


@dataclass(frozen=True, eq=False)
class Distractor:
    """An unlabelled mesh pasted into images: a render asset and the hash its sprite keys use."""

    asset: RenderAsset
    digest: str


def _name_seed(name: str) -> int:
    """A stable integer for an object name (Python's hash() is salted per process)."""
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little")


def bank_size(config: RenderConfig, split: str, per_largest: int | None = None) -> int:
    """How many views a bank of ``split`` holds: ``per_largest`` (default ``--viewpoints``) for the split
    with the most images, the others in proportion to their images, at least one (0 for an empty split)."""
    counts = {name: len(r) for name, r in config.split_ranges.items()}
    if counts[split] == 0:
        return 0
    per_largest = config.viewpoints if per_largest is None else per_largest
    return max(1, math.ceil(per_largest * counts[split] / max(counts.values())))


def view_bank(config: RenderConfig, entry: LibraryEntry | ProceduralObject, split: str,
              views: int | None = None) -> list[BankEntry]:
    """The views of ``entry`` (a library or procedural object) in ``split`` (``views`` of them, default
    :func:`bank_size`'s), drawn from ``default_rng([seed, split, name])`` alone.

    Objects on a table are mostly placed, not dropped: half the views rest in the canonical pose (a can
    upright, a box on its largest face), the others in a pose drawn with the drop model's probabilities.
    """
    n = bank_size(config, split) if views is None else views
    if n == 0:
        return []
    rng = np.random.default_rng([config.seed, SPLIT_STREAM[split], _name_seed(entry.name)])
    bank = []
    for viewpoint in fibonacci_viewpoints(n, config.view_spec, rng):
        lighting = sample_lighting(rng)
        appearance = FIXED_APPEARANCE if config.appearance == "fixed" else sample_appearance(
            rng, coated="gloss" in config.realism_effects,
            dented="dents" in config.realism_effects and entry.primitive.kind == "box",
            retextured="textures" in config.realism_effects)
        pose = 0 if rng.random() < 0.5 else sample_stable_pose(entry.primitive, rng)
        bank.append(BankEntry(viewpoint, lighting, appearance, pose))
    return bank


def split_distractors(config: RenderConfig, folder_meshes: tuple[Distractor, ...]) -> dict[str, tuple[Distractor, ...]]:
    """Each split's distractors: its own procedural meshes (seeded by ``[seed, split]``; with
    ``--distractors`` procedural) and the folder meshes every split shares."""
    out = {}
    for split in SPLITS:
        n = bank_size(config, split, PROCEDURAL_DISTRACTORS)
        procedural = []
        if config.procedural_distractors and n:
            for name, mesh in procedural_distractors([config.seed, SPLIT_STREAM[split], DISTRACTOR_STREAM], max(2, n)):
                digest = hashlib.sha256(mesh.vertices.tobytes() + mesh.faces.tobytes()).hexdigest()
                procedural.append(Distractor(prepare_asset(f"{split}-{name}", mesh, "missing"), digest))
        out[split] = tuple(procedural) + (folder_meshes if n else ())
    return out


def split_procedural_objects(config: RenderConfig) -> dict[str, tuple[ProceduralObject, ...]]:
    """Each split's procedural objects (none with ``--procedural-objects 0``): cans and boxes in turn,
    object ``k`` of ``split`` drawn from ``[seed, split, PROCEDURAL_STREAM, k]``."""
    out = {}
    for split in SPLITS:
        n = bank_size(config, split, PROCEDURAL_OBJECTS) if config.procedural_objects > 0 else 0
        out[split] = tuple(
            procedural_object(f"procedural-{split}-{KINDS[k % 2]}-{k:03d}", KINDS[k % 2],
                              [config.seed, SPLIT_STREAM[split], PROCEDURAL_STREAM, k])
            for k in range(max(2, n) if n else 0))
    return out


def split_table_tops(config: RenderConfig) -> dict[str, BackgroundSet]:
    """Each split's procedural table tops (none with ``--procedural-backgrounds 0``): top ``k`` of ``split``
    drawn from ``[seed, split, BACKGROUND_STREAM, k]``, in ``--cache-dir``'s ``table-tops`` folder."""
    if config.procedural_backgrounds == 0:
        return {split: BackgroundSet(()) for split in SPLITS}
    camera = config.camera_model
    size = tuple(min(MAX_DEMO_SIDE, math.ceil(TABLE_TOP_SCALE * side)) for side in (camera.width, camera.height))
    folder = output_folder(config.cache_dir, "--cache-dir") / "table-tops" / f"{size[0]}x{size[1]}"
    out = {}
    for split in SPLITS:
        n = bank_size(config, split, PROCEDURAL_BACKGROUNDS)
        out[split] = table_tops(folder, f"procedural-{config.seed}-{split}",
                                [config.seed, SPLIT_STREAM[split], BACKGROUND_STREAM], max(2, n) if n else 0, size)
    return out


def pick_background(inputs: "Inputs", split: str, share: float, rng: np.random.Generator,
                    mix_rng: np.random.Generator) -> int:
    """The background of one image (an index into ``inputs.backgrounds``): one of its split's photos drawn
    from the image's ``rng``, replaced with probability ``share`` by one of the split's procedural table tops
    drawn from ``mix_rng``."""
    among = inputs.split_backgrounds[split]
    index = among[int(rng.integers(len(among)))]
    tops = inputs.table_tops[split]
    if share > 0 and tops and mix_rng.random() < share:
        index = tops[int(mix_rng.integers(len(tops)))]
    return index


def pick_object(names: list[str], procedural: tuple[ProceduralObject, ...], share: float,
                rng: np.random.Generator, mix_rng: np.random.Generator) -> str:
    """The object of one slot of an image: a library name drawn from the image's ``rng``, replaced with
    probability ``share`` by one of the split's ``procedural`` objects drawn from ``mix_rng``."""
    name = names[int(rng.integers(len(names)))]
    if share > 0 and procedural and mix_rng.random() < share:
        name = procedural[int(mix_rng.integers(len(procedural)))].name
    return name


def distractor_bank(config: RenderConfig, split: str, distractors: tuple[Distractor, ...]
                    ) -> list[tuple[str, BankEntry]]:
    """``DISTRACTOR_VIEWS`` views of each distractor of ``split``, each with its own lights and random
    texture, from ``default_rng([seed, split, name, DISTRACTOR_STREAM])``."""
    bank = []
    for d in distractors:
        rng = np.random.default_rng([config.seed, SPLIT_STREAM[split], _name_seed(d.asset.name), DISTRACTOR_STREAM])
        for viewpoint in fibonacci_viewpoints(DISTRACTOR_VIEWS, config.view_spec, rng):
            bank.append((d.asset.name, BankEntry(viewpoint, sample_lighting(rng), sample_appearance(rng), 0)))
    return bank


@dataclass(frozen=True)
class Inputs:
    """The checked inputs of a render: library entries, usable backgrounds (the photos, then the procedural
    table tops) and each split's share of the photos and its own tops, the distractor meshes read from
    ``--distractors`` folders and each split's procedural objects."""

    entries: tuple[LibraryEntry, ...]
    backgrounds: BackgroundSet
    split_backgrounds: dict[str, tuple[int, ...]]
    folder_distractors: tuple[Distractor, ...]
    procedural: dict[str, tuple[ProceduralObject, ...]]
    table_tops: dict[str, tuple[int, ...]]

    def split_background_names(self) -> dict[str, list[str]]:
        """Each split's background file names: its photos, then its table tops."""
        paths = self.backgrounds.paths
        return {split: [paths[i].name for i in self.split_backgrounds[split] + self.table_tops[split]]
                for split in self.split_backgrounds}

    def digests(self) -> dict:
        """Hashes of the inputs' contents -- each object's files and each background's bytes -- so a resumed
        render can tell that an object was replaced under the same name or a photo overwritten."""
        return {"objects": {e.name: e.digest() for e in self.entries}, "backgrounds": self.backgrounds.digests()}


class ImageMaker:
    """Makes images of one configuration (one per worker process: it holds sprites and backgrounds)."""

    def __init__(self, config: RenderConfig, inputs: Inputs | None = None):
        self.config = config
        self.inputs = inputs or self.check_inputs(config, quiet=True)
        self.camera = config.camera_model
        self.names = [e.name for e in self.inputs.entries]
        self.entries = {e.name: e for e in self.inputs.entries}
        self.banks = {split: {e.name: view_bank(config, e, split) for e in self.inputs.entries} for split in SPLITS}
        for split, objects in self.inputs.procedural.items():
            self.banks[split].update({o.name: view_bank(config, o, split, PROCEDURAL_VIEWS) for o in objects})
            self.entries.update({o.name: o for o in objects})
        distractors = split_distractors(config, self.inputs.folder_distractors)
        self.distractor_banks = {split: distractor_bank(config, split, distractors[split]) for split in SPLITS}
        # The cache names every sprite (its key goes into the records); it renders and stores them unless
        # --sprite-cache off, when each pasted object is rendered afresh.
        self.cache = SpriteCache(config.cache_dir, config.meshes, self.camera, memory_bytes=0)
        for objects in self.inputs.procedural.values():
            for o in objects:
                self.cache.add_labelled(o)
        self.distractors = {d.asset.name: d for split in SPLITS for d in distractors[split]}
        for d in self.distractors.values():
            self.cache.add_unlabelled(d.asset, d.digest)
        self._keys: dict[tuple[str, BankEntry], str] = {}
        # Sprites stay in memory as SpritePixels; the cache only reads and writes disk.
        self._pixels: BoundedCache[str, SpritePixels] = BoundedCache(SPRITE_BUDGET_BYTES, SpritePixels.nbytes)
        self.assets = asset_cache()

    @staticmethod
    def check_inputs(config: RenderConfig, quiet: bool = False) -> Inputs:
        """Meshes, backgrounds (enough for every split) and distractor folders exist, and every object fits
        the image at the largest distance (nearer views may be cut by the border: visibility decides their
        labels). Raises :class:`UserError`; warns (unless ``quiet``) of backgrounds renders will upscale."""
        if not config.meshes.is_dir():
            raise UserError(f"meshes folder {config.meshes} does not exist: build it with 'synthgen meshes demo' "
                            "or import scans with 'synthgen meshes add PATH'")
        entries = tuple(load_library(config.meshes))
        if not entries:
            raise UserError(f"meshes folder {config.meshes} holds no objects (no NAME/primitive.json): "
                            "run 'synthgen meshes demo' or 'synthgen meshes add PATH'")
        camera = config.camera_model
        far = config.view_spec.distance[1]
        focal, side = max(camera.fx, camera.fy), min(camera.width, camera.height)
        procedural = split_procedural_objects(config)
        generated = tuple(o for objects in procedural.values() for o in objects)
        clash = sorted({o.name for o in generated} & {e.name for e in entries})
        if clash:
            raise UserError(f"library object {clash[0]!r} in {config.meshes} has the name of a procedural object "
                            "(--procedural-objects): rename it, or pass --procedural-objects 0")
        for e in entries + generated:
            across_m = float(np.linalg.norm(e.primitive.size_m))
            if focal * across_m / far > side:
                raise UserError(f"object {e.name!r} ({across_m:.3f} m across) spans {focal * across_m / far:.0f} px "
                                f"even at the largest --distance {far:g} m, more than the {camera.width}x"
                                f"{camera.height} image: allow distances up to {focal * across_m / side:.2f} m or "
                                "more, or use a wider camera")
        backgrounds = BackgroundSet.scan(config.backgrounds)
        split_backgrounds = backgrounds.split({name: len(r) for name, r in config.split_ranges.items()}, config.seed)
        small = backgrounds.smaller_than((camera.width, camera.height))
        if small and not quiet and config.procedural_backgrounds < 1:  # at 1 no photo is used
            warn(f"{len(small)} of {len(backgrounds.paths)} backgrounds are smaller than the {camera.width}x"
                 f"{camera.height} images and are upscaled (at most 2.5x): {listing(small)}")
        folder_distractors = []
        for folder in config.distractor_folders:
            for name, mesh, texture in load_distractors(folder):
                digest = hashlib.sha256(mesh.vertices.tobytes() + mesh.faces.tobytes()).hexdigest()
                folder_distractors.append(Distractor(prepare_asset(name, mesh, texture), digest))
        table_tops = {}
        for split, tops in split_table_tops(config).items():
            table_tops[split] = tuple(range(len(backgrounds.paths), len(backgrounds.paths) + len(tops.paths)))
            backgrounds = backgrounds + tops
        return Inputs(entries, backgrounds, split_backgrounds, tuple(folder_distractors), procedural, table_tops)

    def sprite(self, name: str, entry: BankEntry) -> tuple[SpritePixels, str]:
        """The sprite of bank ``entry`` of object (or distractor) ``name`` ready to warp, and its cache key:
        kept in memory, read or rendered by the cache, or rendered now with the cache off."""
        key = self._keys.get((name, entry))
        if key is None:
            key = self._keys[(name, entry)] = self.cache.key(name, entry.viewpoint, entry.lighting, entry.appearance,
                                                             entry.stable_pose)
        if not self.config.sprite_cache:
            return self._render(name, entry), key
        return self._pixels.get(key, lambda: SpritePixels.of(
            self.cache.get(name, entry.viewpoint, entry.lighting, entry.appearance, entry.stable_pose, key))), key

    def _render(self, name: str, entry: BankEntry) -> SpritePixels:
        """Bank ``entry`` of ``name`` rendered now (``--sprite-cache off``: the naive pipeline)."""
        if name in self.distractors:
            return SpritePixels.of(render_unlabelled_sprite(self.distractors[name].asset, self.camera, entry.viewpoint,
                                                            entry.lighting, entry.appearance, sprite_renderer()))
        asset = self.assets.get(name, lambda: load_asset(self.entries[name]))
        return SpritePixels.of(render_sprite(asset, self.entries[name].primitive, self.camera, entry.viewpoint,
                                             entry.lighting, entry.appearance, entry.stable_pose, sprite_renderer()))

    def _placed_at(self, rendered_at: float, rng: np.random.Generator) -> float:
        """Where a sprite rendered at ``rendered_at`` metres is placed: within ``MAX_RESCALE`` of it, inside
        ``--distance``."""
        d0, d1 = self.config.view_spec.distance
        return float(np.clip(rendered_at * math.exp(rng.uniform(-1, 1) * math.log(MAX_RESCALE)), d0, d1))

    def make(self, index: int) -> tuple[bytes, dict]:
        """Image ``index``: its file bytes and its label record (COCO fields, ids to be given)."""
        cfg, camera = self.config, self.camera
        size = (camera.width, camera.height)
        split = cfg.split_of(index)
        rng = np.random.default_rng([cfg.seed, index])
        background_index = pick_background(self.inputs, split, cfg.procedural_backgrounds, rng,
                                           np.random.default_rng([cfg.seed, index, BACKGROUND_STREAM]))
        background = background_view(self.inputs.backgrounds.load(background_index), size, rng)
        prepared = []
        mix_rng = np.random.default_rng([cfg.seed, index, PROCEDURAL_STREAM])
        for _ in range(int(rng.integers(cfg.objects_per_image[0], cfg.objects_per_image[1] + 1))):
            name = pick_object(self.names, self.inputs.procedural[split], cfg.procedural_objects, rng, mix_rng)
            bank = self.banks[split][name]
            pixels, key = self.sprite(name, bank[int(rng.integers(len(bank)))])
            placed_at = self._placed_at(pixels.sprite.distance_m, rng)
            prepared.append(prepare(pixels, pixels.sprite.distance_m / placed_at, placed_at, rng, key))
        drng = np.random.default_rng([cfg.seed, index, DISTRACTOR_STREAM])
        bank = self.distractor_banks[split]
        n_distractors = 0 if not bank or drng.random() < NO_DISTRACTOR_SHARE else int(drng.integers(1, 4))
        for _ in range(n_distractors):
            pixels, key = self.sprite(*bank[int(drng.integers(len(bank)))])
            placed_at = self._placed_at(pixels.sprite.distance_m, drng)
            prepared.append(prepare(pixels, pixels.sprite.distance_m / placed_at, placed_at, drng, key))
        placed = place(prepared, size, cfg.max_overlap, rng)
        blends = [BLEND_MODES[int(rng.integers(len(BLEND_MODES)))] if cfg.blend == "mix" else cfg.blend
                  for _ in placed]
        image, labels = composite(background, placed, blends, cfg.least_visible, rng)
        if cfg.camera_effects:
            image = photometric(image, rng, cfg.camera_effects)
        data = encode(image, cfg.image_format, "jpeg" in cfg.camera_effects, rng)
        annotations = [a for a in (coco.annotation(label, *size, ignore=cfg.ignored(label)) for label in labels)
                       if a is not None]
        record = {"id": index + 1, "split": split, "file_name": cfg.file_name(index),
                  "width": camera.width, "height": camera.height,
                  "camera": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy},
                  "background": self.inputs.backgrounds.paths[background_index].name,
                  "distractors": [p.key for p, _ in placed if p.sprite.kind == "distractor"],
                  "annotations": annotations}
        return data, record
