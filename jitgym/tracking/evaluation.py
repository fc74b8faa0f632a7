"""Tracking scores with TrackEval, and identity switches binned by camera shake.

Scoring route: the files are parsed and checked here (so a bad row is reported with its file
and line), then handed to TrackEval's ``MotChallenge2DBox`` dataset, whose preprocessing and
IoU computation are used unchanged, and to TrackEval's ``HOTA``, ``CLEAR`` and ``Identity``
metrics (``eval_sequence`` per sequence, ``combine_sequences`` for the total). TrackEval's
``Evaluator`` is not used, so nothing is written to disk or printed.

Inputs:

- ``gt_dir``: a MOTChallenge split folder, one ``<seq>/`` per sequence with ``seqinfo.ini``,
  ``gt/gt.txt`` and optionally ``shake.txt`` (see :mod:`jitgym.tracking.data.motchallenge`).
- ``pred_dir``: one result file ``<seq>.txt`` per sequence, rows
  ``frame,id,x,y,w,h,conf,-1,-1,-1``.

Decisions on bad or missing input:

- An empty (or blank) result file scores as a tracker that found nothing: every ground-truth
  box is a miss (MOTA 0, recall 0).
- A missing result file is an error (FileNotFoundError naming the path): an absent file is far
  more often a wrong folder than a deliberate "no tracks", and a tracker that found nothing
  writes an empty file (as :func:`~jitgym.tracking.data.motchallenge.write_mot_results` does).
- A requested sequence without ground truth, or a row whose frame is beyond ``seqLength``, is an
  error naming the sequence, file and line. With ``sequences=None`` every ground-truth sequence
  is scored and a result file with no ground-truth sequence is an error.

Jitter analysis: identity switches are located per frame by re-running TrackEval's CLEAR
matching (the same code path, see :func:`clear_id_switches_per_frame`) and the per-frame total
is checked against TrackEval's IDSW. Frames are binned by the magnitude of the camera shake in
``shake.txt`` into low / medium / high, either at the terciles of the evaluated frames (default)
or at fixed thresholds, and each bin reports ID switches per 1,000 ground-truth boxes.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from scipy.optimize import linear_sum_assignment

from jitgym.tracking.data.motchallenge import (
    MotRows,
    find_motchallenge_sequences,
    read_mot_file,
    read_seqinfo,
    read_shake_file,
)

with contextlib.redirect_stdout(io.StringIO()):
    # trackeval prints "Error importing BURST ..." when pycocotools is absent; BURST is unused.
    import trackeval
    from trackeval.utils import TrackEvalException

__all__ = [
    "DEFAULT_SHAKE_THRESHOLDS",
    "EvaluationConfig",
    "FrameStats",
    "JitterAnalysis",
    "JitterBin",
    "TrackingResults",
    "TrackingScores",
    "analyse_jitter",
    "clear_id_switches_per_frame",
    "evaluate",
    "format_results_table",
    "plot_jitter_figure",
]

ShakeMeasure = Literal["rotation_deg", "displacement_px"]

DEFAULT_SHAKE_THRESHOLDS: Mapping[str, tuple[float, float]] = MappingProxyType(
    {"rotation_deg": (0.5, 2.0), "displacement_px": (5.0, 20.0)}
)
"""Fixed low / medium / high bin edges, used with ``EvaluationConfig(shake_bins="fixed")``.

Rotation: below 0.5° between frames is low (≤ 15 °/s at 30 fps), above 2° is high (> 60 °/s,
an agile manoeuvre). Displacement: below 5 px is low, above 20 px is high.
"""

_CLASS = "pedestrian"
_MOT_VALID_GT_CLASSES = tuple(range(1, 14))


@dataclass(frozen=True)
class EvaluationConfig:
    """Scoring settings.

    Attributes:
        iou_threshold: IoU needed for a true positive in CLEAR (MOTA, IDs) and Identity
            (IDF1); HOTA always averages over IoU 0.05 .. 0.95.
        preprocess: TrackEval's MOTChallenge preprocessing: score only class 1 (pedestrian)
            ground truth with consider flag 1, and drop predictions matched to distractor
            classes (2, 7, 8, 12). If False, every ground-truth row with flag ≠ 0 is scored.
        shake_measure: Which shake column bins the jitter analysis.
        shake_bins: ``"terciles"`` of the shake over the evaluated frames, or ``"fixed"`` at
            ``shake_thresholds``.
        shake_thresholds: (low_max, medium_max) bin edges for ``shake_bins="fixed"``; None
            means :data:`DEFAULT_SHAKE_THRESHOLDS` of ``shake_measure``.
        min_height_px: ground-truth people shorter than this many pixels become distractors
            (class 8) before scoring: they are not scored, and predictions matched to them are
            dropped (TrackEval's MOTChallenge rule for ignored objects); 0 (the default) scores
            every box. An analysis setting: the reported test numbers use 0. Needs
            ``preprocess``.
    """

    iou_threshold: float = 0.5
    preprocess: bool = True
    shake_measure: ShakeMeasure = "rotation_deg"
    shake_bins: Literal["terciles", "fixed"] = "terciles"
    shake_thresholds: tuple[float, float] | None = None
    min_height_px: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_height_px < 10_000:
            raise ValueError(f"min_height_px must be in [0, 10000), got {self.min_height_px}")
        if self.min_height_px > 0 and not self.preprocess:
            raise ValueError(
                "min_height_px needs preprocess=True (ignored people are TrackEval distractors)"
            )
        if not 0.0 < self.iou_threshold <= 1.0:
            raise ValueError(f"iou_threshold must be in (0, 1], got {self.iou_threshold}")
        if self.shake_measure not in DEFAULT_SHAKE_THRESHOLDS:
            raise ValueError(
                f"shake_measure must be one of {sorted(DEFAULT_SHAKE_THRESHOLDS)}, "
                f"got {self.shake_measure!r}"
            )
        if self.shake_bins not in ("terciles", "fixed"):
            raise ValueError(f"shake_bins must be 'terciles' or 'fixed', got {self.shake_bins!r}")
        if self.shake_thresholds is not None:
            if self.shake_bins != "fixed":
                raise ValueError(
                    "shake_thresholds only apply with shake_bins='fixed', got shake_bins="
                    f"{self.shake_bins!r}"
                )
            low, high = self.shake_thresholds
            if not 0.0 <= low <= high:
                raise ValueError(
                    f"shake_thresholds must satisfy 0 ≤ low_max ≤ medium_max, got "
                    f"{self.shake_thresholds}"
                )


@dataclass(frozen=True)
class TrackingScores:
    """TrackEval scores of one sequence or of all sequences combined.

    Percentages are TrackEval's fractions × 100. MOTP is the mean IoU of CLEAR matches (higher
    is better), not a distance.

    Attributes:
        hota: HOTA in percent, mean over the 19 IoU thresholds 0.05 .. 0.95.
        deta: Detection accuracy DetA in percent, mean over the thresholds.
        assa: Association accuracy AssA in percent, mean over the thresholds.
        mota: MOTA in percent (can be negative).
        motp: MOTP in percent.
        idf1: IDF1 in percent.
        idp: ID precision in percent.
        idr: ID recall in percent.
        recall: CLEAR detection recall in percent.
        precision: CLEAR detection precision in percent.
        mostly_tracked: Ground-truth tracks matched in > 80 % of their frames (MT).
        partly_tracked: Tracks matched in 20–80 % of their frames (PT).
        mostly_lost: Tracks matched in < 20 % of their frames (ML).
        false_positives: CLEAR false positives (FP).
        false_negatives: CLEAR misses (FN).
        id_switches: CLEAR identity switches (IDs / IDSW).
        fragmentations: CLEAR track fragmentations (Frag).
        gt_boxes: Scored ground-truth boxes (TP + FN).
        gt_tracks: Scored ground-truth identities.
        predicted_boxes: Predicted boxes after preprocessing (TP + FP).
    """

    hota: float
    deta: float
    assa: float
    mota: float
    motp: float
    idf1: float
    idp: float
    idr: float
    recall: float
    precision: float
    mostly_tracked: int
    partly_tracked: int
    mostly_lost: int
    false_positives: int
    false_negatives: int
    id_switches: int
    fragmentations: int
    gt_boxes: int
    gt_tracks: int
    predicted_boxes: int

    @classmethod
    def from_trackeval(
        cls, hota: Mapping[str, Any], clear: Mapping[str, Any], identity: Mapping[str, Any]
    ) -> TrackingScores:
        """Build from TrackEval's HOTA, CLEAR and Identity result dicts."""
        return cls(
            hota=100.0 * float(np.mean(hota["HOTA"])),
            deta=100.0 * float(np.mean(hota["DetA"])),
            assa=100.0 * float(np.mean(hota["AssA"])),
            mota=100.0 * float(clear["MOTA"]),
            motp=100.0 * float(clear["MOTP"]),
            idf1=100.0 * float(identity["IDF1"]),
            idp=100.0 * float(identity["IDP"]),
            idr=100.0 * float(identity["IDR"]),
            recall=100.0 * float(clear["CLR_Re"]),
            precision=100.0 * float(clear["CLR_Pr"]),
            mostly_tracked=int(clear["MT"]),
            partly_tracked=int(clear["PT"]),
            mostly_lost=int(clear["ML"]),
            false_positives=int(clear["CLR_FP"]),
            false_negatives=int(clear["CLR_FN"]),
            id_switches=int(clear["IDSW"]),
            fragmentations=int(clear["Frag"]),
            gt_boxes=int(clear["CLR_TP"]) + int(clear["CLR_FN"]),
            gt_tracks=int(clear["MT"]) + int(clear["PT"]) + int(clear["ML"]),
            predicted_boxes=int(clear["CLR_TP"]) + int(clear["CLR_FP"]),
        )


@dataclass(frozen=True, eq=False)
class FrameStats:
    """Per-frame counts of one scored sequence (after TrackEval preprocessing).

    Attributes:
        sequence: Sequence name.
        gt_boxes: (T,) int64 scored ground-truth boxes per frame, index ``t - 1`` is frame t.
        id_switches: (T,) int64 CLEAR identity switches per frame.
        shake_deg: (T,) float64 camera rotation since the previous frame in degrees, or None
            when the sequence has no ``shake.txt``.
        shake_px: (T,) float64 image displacement since the previous frame in pixels, or None.
    """

    sequence: str
    gt_boxes: np.ndarray
    id_switches: np.ndarray
    shake_deg: np.ndarray | None = None
    shake_px: np.ndarray | None = None

    def shake(self, measure: ShakeMeasure) -> np.ndarray | None:
        """(T,) magnitude of ``measure`` per frame, or None without shake data."""
        values = self.shake_deg if measure == "rotation_deg" else self.shake_px
        return None if values is None else np.abs(values)


@dataclass(frozen=True)
class JitterBin:
    """One shake bin of the jitter analysis.

    Attributes:
        name: ``"low"``, ``"medium"`` or ``"high"``.
        lower: Exclusive lower edge of |shake| (-inf for ``low``); unit of the measure.
        upper: Inclusive upper edge of |shake| (inf for ``high``).
        frames: Frames in the bin.
        gt_boxes: Scored ground-truth boxes in those frames.
        id_switches: CLEAR identity switches in those frames.
        id_switches_per_1000_gt: ``1000 * id_switches / gt_boxes`` (NaN without boxes).
    """

    name: str
    lower: float
    upper: float
    frames: int
    gt_boxes: int
    id_switches: int
    id_switches_per_1000_gt: float


@dataclass(frozen=True)
class JitterAnalysis:
    """Identity switches per 1,000 ground-truth boxes, binned by camera shake.

    Attributes:
        measure: The shake column used (``rotation_deg`` or ``displacement_px``).
        method: ``"terciles"`` or ``"fixed"``.
        edges: (low_max, medium_max) bin edges in the measure's unit.
        bins: The low, medium and high bins.
        sequences: Sequences that entered the analysis (those with ``shake.txt``).
        sequences_without_shake: Scored sequences left out for lack of ``shake.txt``.
    """

    measure: str
    method: str
    edges: tuple[float, float]
    bins: tuple[JitterBin, ...]
    sequences: tuple[str, ...]
    sequences_without_shake: tuple[str, ...] = ()

    @property
    def id_switches(self) -> int:
        """Identity switches over all bins."""
        return sum(b.id_switches for b in self.bins)


@dataclass(frozen=True)
class TrackingResults:
    """Everything :func:`evaluate` measured.

    Attributes:
        per_sequence: Sequence name -> scores, in evaluation order.
        combined: Scores over all sequences (TrackEval's ``combine_sequences``).
        frame_stats: Sequence name -> per-frame ground-truth boxes, ID switches and shake.
        jitter: The shake-binned analysis, or None when no sequence has shake data.
        config: The settings used.
        trackeval: Sequence name -> TrackEval's own per-sequence result dicts under
            ``"HOTA"``, ``"CLEAR"`` and ``"Identity"`` (what ``combine_sequences`` takes;
            :mod:`jitgym.tracking.comparison` recombines resampled sequences from them).
            Left out of :meth:`to_dict`.
    """

    per_sequence: Mapping[str, TrackingScores]
    combined: TrackingScores
    frame_stats: Mapping[str, FrameStats]
    jitter: JitterAnalysis | None
    config: EvaluationConfig = field(default_factory=EvaluationConfig)
    trackeval: Mapping[str, Mapping[str, Mapping[str, Any]]] = field(
        default_factory=lambda: MappingProxyType({})
    )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (NaN becomes None); per-frame arrays are left out."""
        out: dict[str, Any] = {
            "combined": asdict(self.combined),
            "per_sequence": {name: asdict(s) for name, s in self.per_sequence.items()},
            "jitter": None if self.jitter is None else asdict(self.jitter),
            "config": asdict(self.config),
        }
        return _json_safe(out)


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class _CheckedMotDataset(trackeval.datasets.MotChallenge2DBox):
    """TrackEval's MOTChallenge dataset reading the rows this module already parsed.

    Only ``_load_raw_file`` (the abstract loading hook of TrackEval's ``_BaseDataset``) is
    replaced; TrackEval's preprocessing and IoU computation run unchanged.
    """

    def __init__(self, config: dict[str, Any], rows: Mapping[str, tuple[MotRows, MotRows]]):
        self._rows = rows
        super().__init__(config)

    def _load_raw_file(self, tracker: str, seq: str, is_gt: bool) -> dict[str, Any]:
        gt_rows, predicted_rows = self._rows[seq]
        rows = gt_rows if is_gt else predicted_rows
        num_timesteps = self.seq_lengths[seq]
        order = np.argsort(rows.frame, kind="stable")
        bounds = np.searchsorted(rows.frame[order], np.arange(1, num_timesteps + 2))
        prefix = "gt" if is_gt else "tracker"
        raw: dict[str, Any] = {f"{prefix}_{key}": [] for key in ("ids", "classes", "dets")}
        if is_gt:
            raw["gt_crowd_ignore_regions"] = []
            raw["gt_extras"] = []
        else:
            raw["tracker_confidences"] = []
        for t in range(num_timesteps):
            index = order[bounds[t] : bounds[t + 1]]
            raw[f"{prefix}_ids"].append(rows.track_id[index].astype(int))
            raw[f"{prefix}_classes"].append(rows.category[index].astype(int))
            raw[f"{prefix}_dets"].append(rows.box_xywh[index].astype(float).reshape(-1, 4))
            if is_gt:
                raw["gt_crowd_ignore_regions"].append(np.empty((0, 4)))
                raw["gt_extras"].append({"zero_marked": rows.confidence[index].astype(int)})
            else:
                raw["tracker_confidences"].append(rows.confidence[index].astype(float))
        raw["num_timesteps"] = num_timesteps
        raw["seq"] = seq
        return raw


def evaluate(
    gt_dir: Path,
    pred_dir: Path,
    sequences: Sequence[str] | None = None,
    config: EvaluationConfig | None = None,
) -> TrackingResults:
    """Score tracker result files against MOTChallenge ground truth with TrackEval.

    Args:
        gt_dir: MOTChallenge split folder (``<seq>/seqinfo.ini``, ``<seq>/gt/gt.txt``).
        pred_dir: Folder of result files ``<seq>.txt``.
        sequences: Sequence names to score, or None for every sequence under ``gt_dir``.
        config: Scoring settings (default :class:`EvaluationConfig`).

    Returns:
        Per-sequence and combined scores, per-frame statistics and the jitter analysis.

    Raises:
        FileNotFoundError: ``gt_dir``, ``pred_dir``, a requested sequence, its ``seqinfo.ini``
            or its result file is missing; the path is named.
        ValueError: a malformed row (file and line named), a frame beyond ``seqLength``, a
            result file without a ground-truth sequence, or a class TrackEval's MOTChallenge
            preprocessing rejects.
    """
    config = EvaluationConfig() if config is None else config
    gt_dir, pred_dir = Path(gt_dir).resolve(), Path(pred_dir).resolve()
    if not gt_dir.is_dir():
        raise FileNotFoundError(f"ground-truth folder not found: {gt_dir}")
    if not pred_dir.is_dir():
        raise FileNotFoundError(f"prediction folder not found: {pred_dir}")
    names = _sequence_names(gt_dir, pred_dir, sequences)

    rows: dict[str, tuple[MotRows, MotRows]] = {}
    lengths: dict[str, int] = {}
    shakes: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}
    for name in names:
        seq_dir = gt_dir / name
        info = read_seqinfo(seq_dir / "seqinfo.ini")
        gt_rows = read_mot_file(seq_dir / "gt" / "gt.txt", "gt")
        gt_rows.check_frames_within(info.length)
        pred_path = pred_dir / f"{name}.txt"
        if not pred_path.is_file():
            raise FileNotFoundError(
                f"no result file for sequence {name}: {pred_path} (write an empty file for a "
                "tracker that found nothing)"
            )
        pred_rows = read_mot_file(pred_path, "result")
        pred_rows.check_frames_within(info.length)
        if config.preprocess:
            _check_classes(gt_rows, pred_rows)
        if config.min_height_px > 0:
            gt_rows = _ignore_short(gt_rows, config.min_height_px)
        rows[name] = (gt_rows, pred_rows)
        lengths[name] = info.length
        shake_path = seq_dir / "shake.txt"
        shakes[name] = read_shake_file(shake_path, info.length) if shake_path.is_file() else None

    dataset = _CheckedMotDataset(
        {
            "GT_FOLDER": str(gt_dir),
            "TRACKERS_FOLDER": str(pred_dir.parent),
            "TRACKERS_TO_EVAL": [pred_dir.name],
            "TRACKER_SUB_FOLDER": "",
            "OUTPUT_FOLDER": None,
            "SKIP_SPLIT_FOL": True,
            "SEQ_INFO": dict(lengths),
            "DO_PREPROC": config.preprocess,
            "PRINT_CONFIG": False,
            "CLASSES_TO_EVAL": [_CLASS],
        },
        rows,
    )
    metric_config = {"THRESHOLD": config.iou_threshold, "PRINT_CONFIG": False}
    hota_metric = trackeval.metrics.HOTA()
    clear_metric = trackeval.metrics.CLEAR(dict(metric_config))
    identity_metric = trackeval.metrics.Identity(dict(metric_config))

    hota_res: dict[str, Any] = {}
    clear_res: dict[str, Any] = {}
    identity_res: dict[str, Any] = {}
    frame_stats: dict[str, FrameStats] = {}
    for name in names:
        try:
            raw = dataset.get_raw_seq_data(pred_dir.name, name)
            data = dataset.get_preprocessed_seq_data(raw, _CLASS)
        except TrackEvalException as error:
            raise ValueError(f"TrackEval rejected sequence {name}: {error}") from error
        hota_res[name] = hota_metric.eval_sequence(data)
        clear_res[name] = clear_metric.eval_sequence(data)
        identity_res[name] = identity_metric.eval_sequence(data)
        switches = clear_id_switches_per_frame(data, config.iou_threshold)
        if int(switches.sum()) != int(clear_res[name]["IDSW"]):
            raise RuntimeError(
                f"{name}: per-frame ID switches sum to {int(switches.sum())} but TrackEval's "
                f"CLEAR counts {int(clear_res[name]['IDSW'])}; the CLEAR replica is out of date"
            )
        shake = shakes[name]
        frame_stats[name] = FrameStats(
            sequence=name,
            gt_boxes=np.array([len(ids) for ids in data["gt_ids"]], dtype=np.int64),
            id_switches=switches,
            shake_deg=None if shake is None else shake[0],
            shake_px=None if shake is None else shake[1],
        )

    per_sequence = {
        name: TrackingScores.from_trackeval(hota_res[name], clear_res[name], identity_res[name])
        for name in names
    }
    combined = TrackingScores.from_trackeval(
        hota_metric.combine_sequences(hota_res),
        clear_metric.combine_sequences(clear_res),
        identity_metric.combine_sequences(identity_res),
    )
    thresholds = None
    if config.shake_bins == "fixed":
        thresholds = config.shake_thresholds or DEFAULT_SHAKE_THRESHOLDS[config.shake_measure]
    jitter = analyse_jitter(
        frame_stats.values(), measure=config.shake_measure, thresholds=thresholds
    )
    return TrackingResults(
        per_sequence=MappingProxyType(per_sequence),
        combined=combined,
        frame_stats=MappingProxyType(frame_stats),
        jitter=jitter,
        config=config,
        trackeval=MappingProxyType(
            {
                name: MappingProxyType(
                    {
                        "HOTA": hota_res[name],
                        "CLEAR": clear_res[name],
                        "Identity": identity_res[name],
                    }
                )
                for name in names
            }
        ),
    )


def _ignore_short(gt_rows: MotRows, min_height_px: float) -> MotRows:
    """Pedestrian rows shorter than ``min_height_px`` relabelled as distractors (class 8)."""
    short = (gt_rows.box_xywh[:, 3] < min_height_px) & (gt_rows.category == 1)
    return replace(gt_rows, category=np.where(short, 8, gt_rows.category))


def _sequence_names(gt_dir: Path, pred_dir: Path, sequences: Sequence[str] | None) -> list[str]:
    if sequences is not None:
        names = list(sequences)
        if not names:
            raise ValueError("sequences is empty; pass None to score every sequence")
        for name in names:
            gt_path = gt_dir / name / "gt" / "gt.txt"
            if not gt_path.is_file():
                raise FileNotFoundError(
                    f"no ground truth for sequence {name!r}: {gt_path} does not exist"
                )
        return names
    names = [p.name for p in find_motchallenge_sequences(gt_dir)]
    extra = sorted({p.stem for p in pred_dir.glob("*.txt")} - set(names))
    if extra:
        raise ValueError(
            f"result files {extra} in {pred_dir} have no ground-truth sequence in {gt_dir} "
            f"(known: {names}); pass sequences=[...] to score a subset"
        )
    return names


def _check_classes(gt_rows: MotRows, pred_rows: MotRows) -> None:
    """Reject rows TrackEval's MOTChallenge preprocessing would reject, with file and line."""
    bad = np.flatnonzero(pred_rows.category > 1)
    if bad.size:
        row = int(bad[0])
        raise ValueError(
            f"{pred_rows.path}:{int(pred_rows.line_numbers[row])}: result class column must be "
            f"≤ 1 (write -1), got {int(pred_rows.category[row])}"
        )
    bad = np.flatnonzero(~np.isin(gt_rows.category, _MOT_VALID_GT_CLASSES))
    if bad.size:
        row = int(bad[0])
        raise ValueError(
            f"{gt_rows.path}:{int(gt_rows.line_numbers[row])}: class {int(gt_rows.category[row])}"
            " is not a MOTChallenge class 1..13; fix the file or evaluate with preprocess=False"
        )


def clear_id_switches_per_frame(data: Mapping[str, Any], iou_threshold: float) -> np.ndarray:
    """CLEAR identity switches of each frame of one preprocessed TrackEval sequence.

    TrackEval's ``CLEAR.eval_sequence`` only returns the total IDSW, so this re-runs its
    per-frame matching step by step (same score matrix: 1000 × "continues the previous
    frame's match" + IoU, zeroed below the threshold; Hungarian assignment; a switch when a
    ground-truth id is matched to a different tracker id than at its last match).
    :func:`evaluate` checks the sum against TrackEval's IDSW on every sequence.

    Args:
        data: The dict from ``MotChallenge2DBox.get_preprocessed_seq_data``.
        iou_threshold: CLEAR's ``THRESHOLD``.

    Returns:
        (num_timesteps,) int64, index ``t`` is frame ``t + 1``.
    """
    switches = np.zeros(data["num_timesteps"], dtype=np.int64)
    if data["num_tracker_dets"] == 0 or data["num_gt_dets"] == 0:
        return switches
    eps = np.finfo("float").eps
    prev_tracker_id = np.full(data["num_gt_ids"], np.nan)  # last match, any frame back
    prev_timestep_tracker_id = np.full(data["num_gt_ids"], np.nan)  # match in the last frame
    for t, (gt_ids_t, tracker_ids_t) in enumerate(
        zip(data["gt_ids"], data["tracker_ids"], strict=True)
    ):
        if len(gt_ids_t) == 0 or len(tracker_ids_t) == 0:
            continue
        similarity = data["similarity_scores"][t]
        score_mat = tracker_ids_t[np.newaxis, :] == prev_timestep_tracker_id[gt_ids_t[:, None]]
        score_mat = 1000 * score_mat + similarity
        score_mat[similarity < iou_threshold - eps] = 0
        match_rows, match_cols = linear_sum_assignment(-score_mat)
        matched = score_mat[match_rows, match_cols] > 0 + eps
        matched_gt_ids = gt_ids_t[match_rows[matched]]
        matched_tracker_ids = tracker_ids_t[match_cols[matched]]
        previous = prev_tracker_id[matched_gt_ids]
        switches[t] = int(np.sum(~np.isnan(previous) & (matched_tracker_ids != previous)))
        prev_tracker_id[matched_gt_ids] = matched_tracker_ids
        prev_timestep_tracker_id[:] = np.nan
        prev_timestep_tracker_id[matched_gt_ids] = matched_tracker_ids
    return switches


def analyse_jitter(
    frame_stats: Iterable[FrameStats],
    *,
    measure: ShakeMeasure = "rotation_deg",
    thresholds: tuple[float, float] | None = None,
) -> JitterAnalysis | None:
    """Bin frames by |shake| and count identity switches per 1,000 ground-truth boxes.

    Bins: low ``|s| ≤ e1``, medium ``e1 < |s| ≤ e2``, high ``|s| > e2``. With
    ``thresholds=None`` the edges are the 1/3 and 2/3 quantiles of |shake| over all frames of
    the sequences that have shake data (ties can make bins unequal); otherwise they are the
    given ``(e1, e2)`` in the measure's unit (degrees or pixels).

    Returns:
        The analysis, or None when no sequence has shake data.
    """
    stats = list(frame_stats)
    with_shake = [s for s in stats if s.shake(measure) is not None]
    if not with_shake:
        return None
    shake = np.concatenate([s.shake(measure) for s in with_shake])  # type: ignore[misc]
    gt_boxes = np.concatenate([s.gt_boxes for s in with_shake])
    switches = np.concatenate([s.id_switches for s in with_shake])
    if thresholds is None:
        low_max, medium_max = (float(q) for q in np.quantile(shake, [1 / 3, 2 / 3]))
        method = "terciles"
    else:
        low_max, medium_max = float(thresholds[0]), float(thresholds[1])
        if not 0.0 <= low_max <= medium_max:
            raise ValueError(f"thresholds must satisfy 0 ≤ low ≤ medium, got {thresholds}")
        method = "fixed"
    edges = [
        ("low", -math.inf, low_max),
        ("medium", low_max, medium_max),
        ("high", medium_max, math.inf),
    ]
    bins = []
    for name, lower, upper in edges:
        in_bin = (shake > lower) & (shake <= upper)
        boxes = int(gt_boxes[in_bin].sum())
        count = int(switches[in_bin].sum())
        bins.append(
            JitterBin(
                name=name,
                lower=lower,
                upper=upper,
                frames=int(in_bin.sum()),
                gt_boxes=boxes,
                id_switches=count,
                id_switches_per_1000_gt=1000.0 * count / boxes if boxes else math.nan,
            )
        )
    return JitterAnalysis(
        measure=measure,
        method=method,
        edges=(low_max, medium_max),
        bins=tuple(bins),
        sequences=tuple(s.sequence for s in with_shake),
        sequences_without_shake=tuple(s.sequence for s in stats if s.shake(measure) is None),
    )


def plot_jitter_figure(
    results: TrackingResults,
    path: Path,
    *,
    sequence: str | None = None,
    title: str | None = None,
) -> Path:
    """Write a PNG of camera shake over frames with the identity switches marked (Fig. 1a).

    Top panel: |shake| per frame (the evaluation's ``shake_measure``) with a red marker on every
    frame that has an identity switch and dashed lines at the jitter bin edges. Bottom panel:
    identity switches per frame.

    Args:
        results: From :func:`evaluate`.
        path: Output PNG (parent folders are created).
        sequence: Sequence to draw; None picks the one with shake data and the most switches.
        title: Figure title; default names the sequence and tracker scores.

    Returns:
        ``path``.

    Raises:
        ValueError: no scored sequence (or not ``sequence``) has shake data.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    measure = results.config.shake_measure
    candidates = {n: s for n, s in results.frame_stats.items() if s.shake(measure) is not None}
    if sequence is None:
        if not candidates:
            raise ValueError(
                f"no scored sequence has shake data (shake.txt); scored: "
                f"{sorted(results.frame_stats)}"
            )
        sequence = max(candidates, key=lambda n: int(candidates[n].id_switches.sum()))
    elif sequence not in candidates:
        raise ValueError(
            f"sequence {sequence!r} has no shake data or was not scored; choose from "
            f"{sorted(candidates)}"
        )
    stats = candidates[sequence]
    shake = stats.shake(measure)
    assert shake is not None  # narrowed by the candidates filter
    frames = np.arange(1, shake.shape[0] + 1)
    switch_frames = np.flatnonzero(stats.id_switches > 0) + 1
    unit = "deg" if measure == "rotation_deg" else "px"

    figure = Figure(figsize=(8.0, 4.0), dpi=120)
    FigureCanvasAgg(figure)
    top, bottom = figure.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    top.plot(frames, shake, color="tab:blue", linewidth=1.0, label=f"camera shake ({unit})")
    top.scatter(
        switch_frames,
        shake[switch_frames - 1],
        color="tab:red",
        marker="x",
        zorder=3,
        label="identity switch",
    )
    if results.jitter is not None:
        for edge in results.jitter.edges:
            top.axhline(edge, color="gray", linestyle="--", linewidth=0.8)
    top.set_ylim(0.0, 1.3 * max(float(shake.max()), 1e-6))  # headroom for the legend
    top.set_ylabel("rotation (deg)" if measure == "rotation_deg" else "displacement (px)")
    top.legend(loc="upper left", ncol=2, fontsize=8)
    bottom.bar(frames, stats.id_switches, color="tab:red", width=1.0)
    bottom.set_ylabel("ID sw.")
    bottom.set_xlabel("frame")
    scores = results.per_sequence[sequence]
    top.set_title(
        title
        or f"{sequence}: {int(stats.id_switches.sum())} ID switches, MOTA {scores.mota:.1f}, "
        f"IDF1 {scores.idf1:.1f}",
        fontsize=10,
    )
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, format="png")
    return path


def format_results_table(results: TrackingResults) -> str:
    """A fixed-width text table of the scores (and the jitter bins when present)."""
    header = (
        "sequence",
        "HOTA",
        "MOTA",
        "MOTP",
        "IDF1",
        "MT",
        "ML",
        "FP",
        "FN",
        "IDs",
        "Rcll",
        "Prcn",
        "GT",
    )
    rows = [(name, s) for name, s in results.per_sequence.items()]
    rows.append(("COMBINED", results.combined))
    width = max(len(header[0]), *(len(name) for name, _ in rows))
    lines = [f"{header[0]:<{width}} " + " ".join(f"{h:>7}" for h in header[1:])]
    for name, s in rows:
        values = (
            f"{s.hota:7.2f}",
            f"{s.mota:7.2f}",
            f"{s.motp:7.2f}",
            f"{s.idf1:7.2f}",
            f"{s.mostly_tracked:7d}",
            f"{s.mostly_lost:7d}",
            f"{s.false_positives:7d}",
            f"{s.false_negatives:7d}",
            f"{s.id_switches:7d}",
            f"{s.recall:7.2f}",
            f"{s.precision:7.2f}",
            f"{s.gt_boxes:7d}",
        )
        lines.append(f"{name:<{width}} " + " ".join(values))
    jitter = results.jitter
    if jitter is not None:
        unit = "deg" if jitter.measure == "rotation_deg" else "px"
        lines.append("")
        lines.append(
            f"ID switches by camera shake ({jitter.measure}, {jitter.method}, edges "
            f"{jitter.edges[0]:.3g} / {jitter.edges[1]:.3g} {unit})"
        )
        lines.append(f"{'bin':<8} {'frames':>7} {'GT':>8} {'IDs':>6} {'IDs/1kGT':>9}")
        for b in jitter.bins:
            lines.append(
                f"{b.name:<8} {b.frames:7d} {b.gt_boxes:8d} {b.id_switches:6d} "
                f"{b.id_switches_per_1000_gt:9.2f}"
            )
        if jitter.sequences_without_shake:
            lines.append(f"(no shake.txt: {', '.join(jitter.sequences_without_shake)})")
    return "\n".join(lines)
