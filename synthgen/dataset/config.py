"""The render configuration: every flag of ``synthgen render``, parsed and checked once.

:class:`RenderConfig` is a plain frozen record. Everything that decides the pixels and labels is in
:meth:`RenderConfig.fingerprint`; re-running a command with the same fingerprint into the same folder
resumes it, any other is refused. ``workers`` and the cache settings only decide how fast the same bytes
appear, so they are left out of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from synthgen.errors import UserError, warn
from synthgen.render.viewpoints import DEFAULT_ROLL, ViewSpec, parse_range

BLENDS = ("none", "feather", "poisson", "motion", "mix")
#: Effects of the renders themselves that ``--realism`` can name besides the camera's (augment.CAMERA_EFFECTS).
MATERIAL_EFFECTS = ("gloss", "dents", "textures")
IMAGE_FORMATS = ("jpg", "png")
MODES = ("paste", "scene")
PLAIN_PHOTO = ("backdrop", "texture")
PARTLY_SEEN = ("drop", "ignore")
SPLITS = ("train", "val", "test")


def parse_int_range(text: str, what: str, lo: int, hi: int) -> tuple[int, int]:
    """``"MIN:MAX"`` (or one integer) of integers in ``[lo, hi]``."""
    a, b = parse_range(text, what, lo, hi)
    if a != int(a) or b != int(b):
        raise UserError(f"{what} {text!r} must be whole numbers, e.g. 1:6")
    return int(a), int(b)


def parse_split(text: str) -> tuple[float, float, float]:
    """``"TRAIN:VAL:TEST"`` fractions (any non-negative weights, normalised -- with a warning when they do not
    sum to 1, since 0.5:0.5:0.5 is more likely a slip than three equal weights; zeros allowed)."""
    parts = str(text).split(":")
    try:
        weights = [float(p) for p in parts]
    except ValueError:
        weights = []
    if len(weights) != 3 or any(w < 0 or not math.isfinite(w) for w in weights) or sum(weights) <= 0:
        raise UserError(f"--split {text!r} must be three non-negative numbers TRAIN:VAL:TEST with a positive "
                        "sum, e.g. 0.8:0.1:0.1 or 0:0:1")
    total = sum(weights)
    fractions = tuple(w / total for w in weights)
    if abs(total - 1.0) > 1e-4:  # the 6 digits command_line writes are not a slip
        warn(f"--split {text} sums to {total:g}, not 1: using the fractions "
             f"{':'.join(f'{f:.3g}' for f in fractions)} (train:val:test)")
    return fractions


def split_counts(n: int, fractions: tuple[float, float, float]) -> tuple[int, int, int]:
    """Image counts per split summing to ``n`` (largest remainder; ties go to the earlier split)."""
    exact = [f * n for f in fractions]
    counts = [math.floor(x) for x in exact]
    order = sorted(range(3), key=lambda k: (-(exact[k] - counts[k]), k))
    for k in order[: n - sum(counts)]:
        counts[k] += 1
    return tuple(counts)


@dataclass(frozen=True)
class RenderConfig:
    """What ``synthgen render`` makes (see ``synthgen render --help`` for each flag)."""

    meshes: Path
    backgrounds: Path
    out: Path
    n: int = 300
    seed: int = 0
    camera: str = "default"
    width: int | None = None
    height: int | None = None
    fx: float | None = None
    fy: float | None = None
    elevation: str = "20:90"
    distance: str = "0.4:1.2"
    roll: str = DEFAULT_ROLL
    objects_per_image: tuple[int, int] = (1, 6)
    max_overlap: float = 0.3
    blend: str = "mix"
    augment: bool = True
    appearance: str = "random"
    image_format: str = "jpg"
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)
    min_visible: float = 0.6
    partly_seen: str = "drop"  # a face seen, but less than min_visible: "drop" it or label it flagged "ignore"
    viewpoints: int = 64
    more_train: int = 0  # only images n .. n + more_train - 1: more of the train split's (detector.fresh)
    sprite_cache: bool = True
    cache_dir: Path = field(default=Path(".cache/sprites"))
    workers: int = 1
    mode: str = "paste"
    plain_photo: str = "backdrop"
    distractors: str = "procedural"
    realism: str = "on"
    procedural_objects: float = 0.0
    procedural_backgrounds: float | None = None  # None: by the backgrounds (table_top_share)

    def __post_init__(self):
        for name in ("meshes", "backgrounds", "out", "cache_dir"):
            object.__setattr__(self, name, Path(getattr(self, name)))
        if self.procedural_backgrounds is None:
            from synthgen.dataset.backgrounds import table_top_share

            object.__setattr__(self, "procedural_backgrounds", table_top_share(self.backgrounds))
        k0, k1 = self.objects_per_image
        checks = [
            (self.n >= 1, f"-n must be at least 1 (got {self.n})"),
            (0 <= self.seed < 2**63, f"--seed must be a non-negative integer (got {self.seed})"),
            (1 <= k0 <= k1 <= 64, f"--objects-per-image {k0}:{k1} must satisfy 1 <= MIN <= MAX <= 64"),
            (0.0 <= self.max_overlap <= 1.0, f"--max-overlap {self.max_overlap} must lie in [0, 1]"),
            (self.blend in BLENDS, f"--blend {self.blend!r} must be one of {', '.join(BLENDS)}"),
            (self.appearance in ("random", "fixed"), f"--appearance {self.appearance!r} must be random or fixed"),
            (self.image_format in IMAGE_FORMATS, f"--image-format {self.image_format!r} must be jpg or png"),
            (0.0 < self.min_visible <= 1.0, f"--min-visible {self.min_visible} must lie in (0, 1]"),
            (self.partly_seen in PARTLY_SEEN, f"--partly-seen {self.partly_seen!r} must be drop or ignore"),
            (self.viewpoints >= 1, f"--viewpoints must be at least 1 (got {self.viewpoints})"),
            (self.more_train >= 0, f"--more-train must be 0 or more (got {self.more_train})"),
            (1 <= self.workers <= 256, f"--workers must lie in 1..256 (got {self.workers})"),
            (self.mode in MODES, f"--mode {self.mode!r} must be paste or scene"),
            (self.plain_photo in PLAIN_PHOTO, f"--plain-photo {self.plain_photo!r} must be backdrop or texture"),
            (0.0 <= self.procedural_objects <= 1.0, f"--procedural-objects {self.procedural_objects} must lie in "
                                                    "[0, 1]: the share of objects drawn from random cans and boxes "
                                                    "(0 = off)"),
            (0.0 <= self.procedural_backgrounds <= 1.0, f"--procedural-backgrounds {self.procedural_backgrounds} "
                                                        "must lie in [0, 1]: the share of images on a procedural "
                                                        "table top (0 = off)"),
        ]
        for ok, message in checks:
            if not ok:
                raise UserError(message)
        self.view_spec  # parses and checks --elevation, --distance and --roll
        self.camera_model  # checks the camera flags
        self.distractor_folders  # checks --distractors
        self.realism_effects  # checks --realism

    @property
    def view_spec(self) -> ViewSpec:
        return ViewSpec.parse(self.elevation, self.distance, self.roll)

    @property
    def camera_model(self):
        from synthgen.render.camera import make_camera

        return make_camera(self.camera, self.width, self.height, self.fx, self.fy)

    @property
    def _distractor_sources(self) -> list[str]:
        sources = [part.strip() for part in str(self.distractors).split(",") if part.strip()]
        if not sources or ("none" in sources and len(sources) > 1):
            raise UserError(f"--distractors {self.distractors!r} must be none, procedural, a folder of meshes, or "
                            "procedural and folders joined by commas (e.g. procedural,scans/clutter)")
        return [] if sources == ["none"] else sources

    @property
    def procedural_distractors(self) -> bool:
        """Whether images get procedural distractors (``--distractors`` names ``procedural``)."""
        return "procedural" in self._distractor_sources

    @property
    def distractor_folders(self) -> tuple[Path, ...]:
        """The folders of distractor meshes ``--distractors`` names."""
        return tuple(Path(s) for s in self._distractor_sources if s != "procedural")

    @property
    def realism_effects(self) -> frozenset[str]:
        """The effects ``--realism`` turns on: all (``on``), none (``off``) or those named, comma-separated."""
        from synthgen.dataset.augment import CAMERA_EFFECTS

        known = CAMERA_EFFECTS + MATERIAL_EFFECTS
        text = str(self.realism).strip()
        if text in ("on", "off"):
            return frozenset(known if text == "on" else ())
        names = {part.strip() for part in text.split(",")}
        unknown = sorted(names - set(known))
        if unknown:
            raise UserError(f"--realism {self.realism!r}: unknown effect {unknown[0]!r}; use on, off or a comma-separated "
                            f"list of {', '.join(known)}")
        return frozenset(names)

    @property
    def camera_effects(self) -> tuple[str, ...]:
        """The camera effects applied to each image (none with ``--no-augment``)."""
        from synthgen.dataset.augment import CAMERA_EFFECTS

        return tuple(e for e in CAMERA_EFFECTS if e in self.realism_effects) if self.augment else ()

    @property
    def split_ranges(self) -> dict[str, range]:
        """Image indices of each split: consecutive blocks (images are i.i.d., so blocks are fair)."""
        counts = split_counts(self.n, self.split)
        starts = [0, counts[0], counts[0] + counts[1]]
        return {name: range(s, s + c) for name, s, c in zip(SPLITS, starts, counts)}

    @property
    def written_ranges(self) -> dict[str, range]:
        """Image indices of each split that this configuration writes: :attr:`split_ranges`, or with
        ``more_train`` only the images numbered after them, all train. Those draw from the train split's
        banks and backgrounds as its own images do (the banks depend on ``n``'s split, not on the extra
        images), so a folder of them is more of the same training data, and val and test stay apart."""
        if not self.more_train:
            return self.split_ranges
        return {"train": range(self.n, self.n + self.more_train), "val": range(0), "test": range(0)}

    @property
    def written_count(self) -> int:
        """How many images this configuration writes."""
        return sum(len(r) for r in self.written_ranges.values())

    def split_of(self, index: int) -> str:
        if index >= self.n:
            return "train"  # one of the more_train images
        return next(name for name, r in self.split_ranges.items() if index in r)

    def file_name(self, index: int) -> str:
        """Image ``index``'s file name in ``OUT/images/{split}/``."""
        return f"{index:06d}.{self.image_format}"

    @property
    def least_visible(self) -> float:
        """The visibility a face needs to be written: ``min_visible``, or any where partly seen faces are
        written flagged ignore (:meth:`ignored`)."""
        return self.min_visible if self.partly_seen == "drop" else 0.0

    def ignored(self, label) -> bool:
        """Whether a written label is flagged ignore: seen, but less than ``min_visible``."""
        return label.visibility < self.min_visible

    def fingerprint(self) -> dict:
        """Everything that decides the output's bytes (paths resolved), as JSON-ready values."""
        camera = self.camera_model
        return {
            "meshes": str(self.meshes.resolve()), "backgrounds": str(self.backgrounds.resolve()),
            "n": self.n, "seed": self.seed,
            "camera": {"preset": self.camera, "width": camera.width, "height": camera.height,
                       "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy},
            "elevation_deg": [math.degrees(e) for e in self.view_spec.elevation],
            "distance_m": list(self.view_spec.distance), "roll_deg": [math.degrees(r) for r in self.view_spec.roll],
            "objects_per_image": list(self.objects_per_image), "max_overlap": self.max_overlap,
            "blend": self.blend, "augment": self.augment, "appearance": self.appearance,
            "image_format": self.image_format, "split": list(self.split), "min_visible": self.min_visible,
            **({"partly_seen": self.partly_seen} if self.partly_seen != "drop" else {}),
            "viewpoints": self.viewpoints, "mode": self.mode,
            **({"more_train": self.more_train} if self.more_train else {}),
            **({"plain_photo": self.plain_photo} if self.mode == "scene" else {}),
            "distractors": ["procedural"] * self.procedural_distractors + [str(f.resolve())
                                                                          for f in self.distractor_folders],
            "realism": sorted(self.camera_effects + tuple(e for e in MATERIAL_EFFECTS if e in self.realism_effects)),
            **({"procedural_objects": self.procedural_objects} if self.procedural_objects else {}),
            **({"procedural_backgrounds": self.procedural_backgrounds} if self.procedural_backgrounds else {}),
        }

    def replace(self, **changes) -> "RenderConfig":
        return replace(self, **changes)
