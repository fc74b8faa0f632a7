"""MOTChallenge sequence folders and tracker result files.

Layout of one sequence folder (``<seq>/``)::

    seqinfo.ini          [Sequence] name, imDir, frameRate, seqLength, imWidth, imHeight, imExt
    img1/000001.jpg      one image per frame, 6-digit 1-based frame number + imExt
    gt/gt.txt            frame,id,x,y,w,h,conf,class,visibility   (one row per box)
    shake.txt            optional, JitGym extension: frame,rotation_deg,displacement_px

``gt.txt`` columns: 1-based frame; identity (whole number ≥ 0, unique per frame); box top-left
x, y, width, height in pixels; ``conf`` is the "consider" flag (1 = scored, 0 = ignored);
``class`` (1 = pedestrian, the class MOTChallenge scores; 2..13 are distractors and
non-targets); ``visibility`` the visible fraction in [0, 1]. At least the first 8 columns are
required, as TrackEval requires; a missing visibility reads as 1.

``shake.txt`` has one row per frame ``1 .. seqLength``: the camera rotation between the
previous frame and this one in degrees and the resulting image displacement in pixels (frame 1
holds 0, 0). An optional first line starting with ``frame`` is a header.

Tracker result files (``<seq>.txt``) have rows ``frame,id,x,y,w,h,conf,-1,-1,-1``; at least
the first 7 columns are required when reading. Detection files (MOTChallenge ``det.txt``) use
the same layout with id -1.
"""

from __future__ import annotations

import configparser
import io
import json
import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from jitgym.outputs import is_partial, write_text_atomic
from jitgym.tracking.data.sequence import MotSequence
from jitgym.tracking.data.textrows import format_number, read_numeric_rows

__all__ = [
    "GT_FORMAT",
    "MANIFEST_NAME",
    "MOT_PEDESTRIAN_CLASS",
    "RESULT_FORMAT",
    "SHAKE_FORMAT",
    "MotRows",
    "SeqInfo",
    "check_split_complete",
    "find_motchallenge_sequences",
    "mot_image_path",
    "read_mot_file",
    "read_motchallenge_sequence",
    "read_motchallenge_split",
    "read_seqinfo",
    "read_shake_file",
    "write_mot_detections",
    "write_mot_results",
    "write_motchallenge_sequence",
    "write_seqinfo",
    "write_shake_file",
]

GT_FORMAT = "frame,id,x,y,w,h,conf,class,visibility"
RESULT_FORMAT = "frame,id,x,y,w,h,conf,-1,-1,-1"
SHAKE_FORMAT = "frame,rotation_deg,displacement_px"
MOT_PEDESTRIAN_CLASS = 1
"""The class id MOTChallenge (and TrackEval's ``MotChallenge2DBox``) scores."""

MANIFEST_NAME = "dataset.json"
"""A split folder's manifest, written by ``jitgym dataset make``: a JSON object whose
``sequence_names`` lists the sequences the split holds when complete
(:func:`check_split_complete` reads it)."""

_MAX_SEQINFO_SIZE = 10_000_000  # frames or pixels: beyond any real sequence, within memory

_SEQINFO_KEYS = ("name", "imDir", "frameRate", "seqLength", "imWidth", "imHeight", "imExt")


@dataclass(frozen=True)
class SeqInfo:
    """The ``[Sequence]`` section of ``seqinfo.ini``.

    Attributes:
        name: Sequence name.
        frame_rate: Frames per second (``frameRate``).
        length: Number of frames (``seqLength``).
        width: Image width in pixels (``imWidth``).
        height: Image height in pixels (``imHeight``).
        im_dir: Image folder relative to the sequence folder (``imDir``, usually ``img1``).
        im_ext: Image file extension with the dot (``imExt``, usually ``.jpg``).
    """

    name: str
    frame_rate: float
    length: int
    width: int
    height: int
    im_dir: str = "img1"
    im_ext: str = ".jpg"


def read_seqinfo(path: Path) -> SeqInfo:
    """Read ``seqinfo.ini``.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: the file is not UTF-8 ini text, the ``[Sequence]`` section or one of its
            keys is missing or not a number, or a number is out of range (``seqLength``,
            ``imWidth``, ``imHeight`` in 1..10,000,000; ``frameRate`` finite and > 0).
    """
    if not path.is_file():
        raise FileNotFoundError(f"seqinfo.ini not found: {path}")
    # No interpolation: a "%" in a value is text, not a reference to another key.
    parser = configparser.ConfigParser(interpolation=None)
    try:
        parser.read(path, encoding="utf-8-sig")
    except configparser.Error as error:
        raise ValueError(f"{path}: not a valid ini file: {error}") from None
    except UnicodeDecodeError as error:
        raise ValueError(f"{path}: not UTF-8 text ({error.reason})") from None
    if "Sequence" not in parser:
        raise ValueError(f"{path}: missing [Sequence] section (keys {', '.join(_SEQINFO_KEYS)})")
    section = parser["Sequence"]
    missing = [key for key in _SEQINFO_KEYS if key not in section]
    if missing:
        raise ValueError(
            f"{path}: [Sequence] lacks {', '.join(missing)}; needs {', '.join(_SEQINFO_KEYS)}"
        )

    def number(key: str, kind: type) -> float | int:
        text = section[key].strip()
        try:
            return kind(float(text)) if kind is float else kind(text)
        except ValueError as error:
            raise ValueError(f"{path}: {key} must be a {kind.__name__}, got {text!r}") from error

    frame_rate = float(number("frameRate", float))
    if not (math.isfinite(frame_rate) and frame_rate > 0):
        raise ValueError(f"{path}: frameRate must be a finite number > 0, got {frame_rate!r}")
    sizes = {key: int(number(key, int)) for key in ("seqLength", "imWidth", "imHeight")}
    for key, value in sizes.items():
        if not 1 <= value <= _MAX_SEQINFO_SIZE:
            raise ValueError(f"{path}: {key} must be in 1..{_MAX_SEQINFO_SIZE}, got {value}")
    return SeqInfo(
        name=section["name"].strip(),
        frame_rate=frame_rate,
        length=sizes["seqLength"],
        width=sizes["imWidth"],
        height=sizes["imHeight"],
        im_dir=section["imDir"].strip(),
        im_ext=section["imExt"].strip(),
    )


def write_seqinfo(path: Path, info: SeqInfo) -> None:
    """Write ``seqinfo.ini`` with the MOTChallenge key spelling."""
    parser = configparser.ConfigParser()
    parser.optionxform = str  # type: ignore[assignment,method-assign]  # keep camelCase keys
    frame_rate = info.frame_rate
    parser["Sequence"] = {
        "name": info.name,
        "imDir": info.im_dir,
        "frameRate": str(int(frame_rate)) if float(frame_rate).is_integer() else repr(frame_rate),
        "seqLength": str(info.length),
        "imWidth": str(info.width),
        "imHeight": str(info.height),
        "imExt": info.im_ext,
    }
    buffer = io.StringIO()
    parser.write(buffer, space_around_delimiters=False)
    write_text_atomic(path, buffer.getvalue())


def mot_image_path(seq_dir: Path, frame: int, im_dir: str = "img1", im_ext: str = ".jpg") -> Path:
    """``seq_dir/img1/000001.jpg`` for ``frame`` 1 (6-digit, 1-based frame number)."""
    if frame < 1:
        raise ValueError(f"frame must be ≥ 1, got {frame}")
    return seq_dir / im_dir / f"{frame:06d}{im_ext}"


@dataclass(frozen=True, eq=False)
class MotRows:
    """The rows of one MOTChallenge ground-truth or tracker result file.

    Attributes:
        path: The file.
        frame: (K,) int64 1-based frames.
        track_id: (K,) int64 identities (≥ 0).
        box_xywh: (K, 4) float64 ``xywh`` pixels.
        confidence: (K,) float64; the consider flag (0 / 1) in ground truth, the detection or
            track score in tracker results.
        category: (K,) int64 class column (tracker results usually hold -1; a result file with
            only 7 columns reads as class 1, as TrackEval does).
        visibility: (K,) float64 visible fraction; 1 where the file has no such column.
        line_numbers: (K,) int64 1-based line of each row, for error messages.
    """

    path: Path
    frame: np.ndarray
    track_id: np.ndarray
    box_xywh: np.ndarray
    confidence: np.ndarray
    category: np.ndarray
    visibility: np.ndarray
    line_numbers: np.ndarray

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    def check_frames_within(self, length: int) -> None:
        """Raise ValueError naming the first row whose frame is beyond ``length``."""
        beyond = np.flatnonzero(self.frame > length)
        if beyond.size:
            row = int(beyond[0])
            raise ValueError(
                f"{self.path}:{int(self.line_numbers[row])}: frame {int(self.frame[row])} is "
                f"beyond the sequence length {length} (frames must be in 1..{length})"
            )


def read_mot_file(path: Path, kind: Literal["gt", "result", "det"]) -> MotRows:
    """Read a MOTChallenge ``gt.txt`` (``kind="gt"``), tracker result file (``"result"``) or
    detection file (``"det"``, identities -1 allowed and not checked for uniqueness).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: naming the file and line of a malformed row: too few columns (8 for
            ground truth, 7 otherwise), a non-numeric value, a frame < 1, an identity < 0 (not
            for ``det``) or not whole, a frame, identity or class not a whole number within
            ±2^53, a negative width or height, or (not for ``det``) an
            identity repeated within a frame.
    """
    if kind not in ("gt", "result", "det"):
        raise ValueError(f"kind must be 'gt', 'result' or 'det', got {kind!r}")
    fmt = GT_FORMAT if kind == "gt" else RESULT_FORMAT
    rows = read_numeric_rows(path, min_columns=8 if kind == "gt" else 7, columns=9, format_hint=fmt)
    frame = rows.integer_column(0, "frame", minimum=1)
    track_id = rows.integer_column(1, "id", minimum=None if kind == "det" else 0)
    rows.check_nonnegative(4, "width")
    rows.check_nonnegative(5, "height")
    category_column = rows.column(7)
    if kind == "gt":
        category = rows.integer_column(7, "class")
    else:
        missing = np.isnan(category_column)
        rows.values[missing, 7] = 1.0  # a 7-column result file reads as class 1
        category = rows.integer_column(7, "class")
    visibility = np.where(np.isnan(rows.column(8)), 1.0, rows.column(8))
    if kind != "det":
        rows.check_unique_per_frame(frame, track_id)
    return MotRows(
        path=path,
        frame=frame,
        track_id=track_id,
        box_xywh=rows.values[:, 2:6].copy(),
        confidence=rows.column(6).copy(),
        category=category,
        visibility=visibility,
        line_numbers=rows.line_numbers,
    )


def read_shake_file(path: Path, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Read ``shake.txt``: one ``frame,rotation_deg,displacement_px`` row per frame.

    Args:
        path: The file.
        length: Sequence length; every frame ``1 .. length`` must appear exactly once.

    Returns:
        ``(rotation_deg, displacement_px)``, each (length,) float64, index ``t - 1`` is frame t.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a malformed line (file and line named), a frame outside ``1..length``, a
            repeated frame or a missing frame.
    """
    if length < 0:
        raise ValueError(f"length must be ≥ 0, got {length}")
    rows = read_numeric_rows(
        path, min_columns=3, columns=3, format_hint=SHAKE_FORMAT, header_prefix="frame"
    )
    frame = rows.integer_column(0, "frame", minimum=1)
    beyond = np.flatnonzero(frame > length)
    if beyond.size:
        raise rows.error(
            int(beyond[0]), f"frame {int(frame[beyond[0]])} is beyond the sequence length {length}"
        )
    rotation = np.full(length, np.nan)
    displacement = np.full(length, np.nan)
    seen = np.zeros(length, dtype=bool)
    for row, t in enumerate(frame):
        if seen[t - 1]:
            raise rows.error(row, f"frame {int(t)} appears twice")
        seen[t - 1] = True
        rotation[t - 1] = rows.values[row, 1]
        displacement[t - 1] = rows.values[row, 2]
    if not seen.all():
        missing = (np.flatnonzero(~seen) + 1)[:5].tolist()
        raise ValueError(
            f"{path}: no row for frames {missing}; '{SHAKE_FORMAT}' needs one row for every "
            f"frame 1..{length}"
        )
    return rotation, displacement


def write_shake_file(path: Path, rotation_deg: np.ndarray, displacement_px: np.ndarray) -> None:
    """Write ``shake.txt`` with a header line.

    Args:
        path: Output file.
        rotation_deg: (L,) camera rotation between frame t-1 and t in degrees (index t-1).
        displacement_px: (L,) image displacement between frame t-1 and t in pixels.
    """
    rotation = np.asarray(rotation_deg, dtype=np.float64).reshape(-1)
    displacement = np.asarray(displacement_px, dtype=np.float64).reshape(-1)
    if rotation.shape != displacement.shape:
        raise ValueError(
            f"rotation_deg and displacement_px must have the same shape, got {rotation.shape} "
            f"and {displacement.shape}"
        )
    lines = [SHAKE_FORMAT]
    lines += [
        f"{t},{format_number(r, 6)},{format_number(d, 4)}"
        for t, (r, d) in enumerate(zip(rotation, displacement, strict=True), start=1)
    ]
    write_text_atomic(path, "\n".join(lines) + "\n")


def read_motchallenge_sequence(
    seq_dir: Path,
    *,
    require_images: bool = True,
    classes: Collection[int] | None = (MOT_PEDESTRIAN_CLASS,),
    include_zero_marked: bool = False,
    require_gt: bool = True,
) -> MotSequence:
    """Read one MOTChallenge sequence folder (see the module docstring for the layout).

    Args:
        seq_dir: The sequence folder.
        require_images: If True, every frame's image must exist; if False, image paths are
            still listed when the image folder exists and left empty otherwise.
        require_gt: If False, a sequence without ``gt/gt.txt`` (plain footage) reads with no
            boxes instead of raising.
        classes: Class ids to keep, or None for all (default: pedestrians only).
        include_zero_marked: Keep rows whose consider flag (``conf``) is 0.

    Returns:
        The sequence with ``shake_deg`` / ``shake_px`` from ``shake.txt`` when present.

    Raises:
        FileNotFoundError: the folder, ``seqinfo.ini``, ``gt/gt.txt`` or (with
            ``require_images``) an image is missing; the message gives the path.
        ValueError: malformed ``seqinfo.ini``, ``gt.txt`` or ``shake.txt`` (file and line
            named), or a ground-truth frame beyond ``seqLength``.
    """
    if not seq_dir.is_dir():
        raise FileNotFoundError(f"MOTChallenge sequence folder not found: {seq_dir}")
    info = read_seqinfo(seq_dir / "seqinfo.ini")
    gt_path = seq_dir / "gt" / "gt.txt"
    if require_gt or gt_path.exists():
        rows = read_mot_file(gt_path, "gt")
    else:
        rows = _no_rows(gt_path)
    rows.check_frames_within(info.length)
    keep = np.ones(len(rows), dtype=bool)
    if not include_zero_marked:
        keep &= rows.confidence != 0
    if classes is not None:
        keep &= np.isin(rows.category, np.asarray(list(classes), dtype=np.int64))
    image_paths = _image_paths(seq_dir, info, require_images)
    shake_deg = shake_px = None
    shake_path = seq_dir / "shake.txt"
    if shake_path.is_file():
        shake_deg, shake_px = read_shake_file(shake_path, info.length)
    return MotSequence.from_flat(
        name=seq_dir.name,
        frame_rate=info.frame_rate,
        length=info.length,
        width=info.width,
        height=info.height,
        image_paths=image_paths,
        frame=rows.frame[keep],
        track_id=rows.track_id[keep],
        box_xywh=rows.box_xywh[keep],
        visibility=np.clip(rows.visibility[keep], 0.0, 1.0),
        category=rows.category[keep],
        shake_deg=shake_deg,
        shake_px=shake_px,
    )


def _no_rows(path: Path) -> MotRows:
    empty = np.zeros(0, dtype=np.int64)
    return MotRows(
        path=path,
        frame=empty,
        track_id=empty,
        box_xywh=np.zeros((0, 4)),
        confidence=np.zeros(0),
        category=empty,
        visibility=np.zeros(0),
        line_numbers=empty,
    )


def _image_paths(seq_dir: Path, info: SeqInfo, require_images: bool) -> tuple[Path, ...]:
    image_dir = seq_dir / info.im_dir
    if not image_dir.is_dir():
        if require_images:
            raise FileNotFoundError(f"image folder not found: {image_dir}")
        return ()
    paths = tuple(
        mot_image_path(seq_dir, t, info.im_dir, info.im_ext) for t in range(1, info.length + 1)
    )
    missing = [p for p in paths if not p.is_file()]
    if missing:
        if require_images:
            raise FileNotFoundError(
                f"{len(missing)} of {info.length} images missing, first: {missing[0]}"
            )
        return ()
    return paths


def find_motchallenge_sequences(root: str | Path) -> list[Path]:
    """Sequence folders directly under ``root`` (those holding ``gt/gt.txt``), sorted by name.

    Raises:
        FileNotFoundError: ``root`` is not a folder, or holds no sequence folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"MOTChallenge split folder not found: {root}")
    found = sorted(p for p in root.iterdir() if (p / "gt" / "gt.txt").is_file())
    if not found:
        raise FileNotFoundError(f"no sequence folders with gt/gt.txt under {root}")
    return found


def check_split_complete(root: str | Path, sequences: Collection[str] | None = None) -> None:
    """Refuse a split folder with an unfinished or missing sequence, naming each.

    Unfinished: a partial folder (``.<seq>.partial``, a writer stopped before renaming it into
    place), or a folder that looks like a sequence (it holds ``seqinfo.ini``, ``gt/`` or
    ``img1/``) but lacks ``seqinfo.ini`` or ``gt/gt.txt``. Missing: a sequence the split's
    :data:`MANIFEST_NAME` lists that is not there. With ``sequences``, only those are checked.

    Raises:
        FileNotFoundError: ``root`` is not a folder.
        ValueError: naming every unfinished or missing sequence.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"MOTChallenge split folder not found: {root}")
    wanted = None if sequences is None else set(sequences)
    problems: dict[str, str] = {}
    for entry in sorted(root.iterdir()):
        if not entry.is_dir():
            continue
        if is_partial(entry.name):
            name = entry.name[1:].partition(".partial")[0]
            problems[name] = "unfinished (its writer was stopped; re-run it with --resume)"
            continue
        looks = any((entry / part).exists() for part in ("seqinfo.ini", "gt", "img1"))
        lacks = [part for part in ("seqinfo.ini", "gt/gt.txt") if not (entry / part).is_file()]
        if looks and lacks:
            problems[entry.name] = f"incomplete (no {' or '.join(lacks)})"
    manifest = root / MANIFEST_NAME
    if manifest.is_file():
        try:
            listed = json.loads(manifest.read_text(encoding="utf-8"))["sequence_names"]
        except (ValueError, KeyError, TypeError) as error:
            raise ValueError(f"{manifest}: not a data-set manifest ({error})") from None
        for name in listed:
            if not (root / str(name)).is_dir():
                problems.setdefault(str(name), f"missing (listed in {MANIFEST_NAME})")
    if wanted is not None:
        problems = {k: v for k, v in problems.items() if k in wanted}
    if problems:
        listing = "; ".join(f"{name}: {why}" for name, why in sorted(problems.items()))
        raise ValueError(f"split {root} is not complete: {listing}")


def read_motchallenge_split(
    root: str | Path,
    *,
    require_images: bool = True,
    classes: Collection[int] | None = (MOT_PEDESTRIAN_CLASS,),
    include_zero_marked: bool = False,
) -> list[MotSequence]:
    """Read every sequence folder under ``root`` (see :func:`read_motchallenge_sequence`)."""
    return [
        read_motchallenge_sequence(
            seq_dir,
            require_images=require_images,
            classes=classes,
            include_zero_marked=include_zero_marked,
        )
        for seq_dir in find_motchallenge_sequences(root)
    ]


def write_motchallenge_sequence(
    sequence: MotSequence, seq_dir: Path, *, im_dir: str = "img1", im_ext: str = ".jpg"
) -> None:
    """Write ``seqinfo.ini``, ``gt/gt.txt`` and (if the sequence has shake) ``shake.txt``.

    Images are not written or copied: image producers write them to
    :func:`mot_image_path` ``(seq_dir, t, im_dir, im_ext)``. Every box is written with consider
    flag 1; box values are rounded to 0.01 px and visibility to 1e-5.
    """
    write_seqinfo(
        seq_dir / "seqinfo.ini",
        SeqInfo(
            name=sequence.name,
            frame_rate=sequence.frame_rate,
            length=sequence.length,
            width=sequence.width,
            height=sequence.height,
            im_dir=im_dir,
            im_ext=im_ext,
        ),
    )
    lines = []
    for t in sequence.frames:
        order = np.argsort(sequence.ids[t], kind="stable")
        for i in order:
            box = ",".join(format_number(v, 2) for v in sequence.boxes[t][i])
            lines.append(
                f"{t},{int(sequence.ids[t][i])},{box},1,{int(sequence.classes[t][i])},"
                f"{format_number(sequence.visibility[t][i], 5)}"
            )
    write_text_atomic(seq_dir / "gt" / "gt.txt", "".join(line + "\n" for line in lines))
    if sequence.shake_deg is not None:
        displacement = (
            sequence.shake_px if sequence.shake_px is not None else np.zeros(sequence.length)
        )
        write_shake_file(seq_dir / "shake.txt", sequence.shake_deg, displacement)


def write_mot_results(
    path: Path,
    frame: Sequence[int] | np.ndarray,
    track_id: Sequence[int] | np.ndarray,
    box_xywh: np.ndarray,
    confidence: Sequence[float] | np.ndarray | None = None,
) -> None:
    """Write a tracker result file, rows ``frame,id,x,y,w,h,conf,-1,-1,-1`` sorted by frame, id.

    Args:
        path: Output file (parent folders are created); no rows give an empty file, which
            scores as "tracker found nothing".
        frame: (K,) 1-based frames.
        track_id: (K,) identities ≥ 0, unique per frame.
        box_xywh: (K, 4) ``xywh`` pixels (written to 0.01 px).
        confidence: (K,) scores, or None to write 1.
    """
    frame_array = np.asarray(frame, dtype=np.int64).reshape(-1)
    id_array = np.asarray(track_id, dtype=np.int64).reshape(-1)
    boxes = np.asarray(box_xywh, dtype=np.float64).reshape(-1, 4)
    scores = (
        np.ones(frame_array.shape[0])
        if confidence is None
        else np.asarray(confidence, dtype=np.float64).reshape(-1)
    )
    if not frame_array.shape[0] == id_array.shape[0] == boxes.shape[0] == scores.shape[0]:
        raise ValueError(
            f"frame, track_id, box_xywh and confidence need one entry per row, got "
            f"{frame_array.shape[0]}, {id_array.shape[0]}, {boxes.shape[0]}, {scores.shape[0]}"
        )
    if frame_array.size and frame_array.min() < 1:
        raise ValueError(f"frames must be ≥ 1, got {int(frame_array.min())}")
    if id_array.size and id_array.min() < 0:
        raise ValueError(f"track ids must be ≥ 0, got {int(id_array.min())}")
    order = np.lexsort((id_array, frame_array))
    lines = [
        f"{frame_array[i]},{id_array[i]},"
        + ",".join(format_number(v, 2) for v in boxes[i])
        + f",{format_number(scores[i], 4)},-1,-1,-1"
        for i in order
    ]
    write_text_atomic(path, "".join(line + "\n" for line in lines))


def write_mot_detections(
    path: Path,
    frame: Sequence[int] | np.ndarray,
    box_xywh: np.ndarray,
    confidence: Sequence[float] | np.ndarray,
) -> None:
    """Write a MOTChallenge detection file, rows ``frame,-1,x,y,w,h,conf,-1,-1,-1``.

    Args:
        path: Output file (parent folders are created).
        frame: (K,) 1-based frames; rows are written in frame order.
        box_xywh: (K, 4) ``xywh`` pixels (written to 0.01 px).
        confidence: (K,) detection scores.
    """
    frame_array = np.asarray(frame, dtype=np.int64).reshape(-1)
    boxes = np.asarray(box_xywh, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(confidence, dtype=np.float64).reshape(-1)
    if not frame_array.shape[0] == boxes.shape[0] == scores.shape[0]:
        raise ValueError(
            f"frame, box_xywh and confidence need one entry per row, got {frame_array.shape[0]},"
            f" {boxes.shape[0]}, {scores.shape[0]}"
        )
    order = np.argsort(frame_array, kind="stable")
    lines = [
        f"{frame_array[i]},-1,"
        + ",".join(format_number(v, 2) for v in boxes[i])
        + f",{format_number(scores[i], 4)},-1,-1,-1"
        for i in order
    ]
    write_text_atomic(path, "".join(line + "\n" for line in lines))
