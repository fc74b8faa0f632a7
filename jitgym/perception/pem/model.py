"""A perception-error model (PEM) of a tracker: the fitted tables, the file format and the
per-frame sampler that replays them from ground truth.

One frame of the replay, given every person's image-free ground truth (visibility ``v``, full
box with height ``h``, the overlap ``o`` of its box with the other people's) and the camera's
rotation since the last frame (shake ``s``):

1. **Detection.** A person with a visible box is detected with probability
   ``p_detect[v, h, s, seen, c]`` (``seen``: detected in the previous frame); the factors each
   table keeps were chosen by held-out likelihood when it was fitted.
2. **Box.** The reported box is the full box moved by a centre error (in box widths / heights)
   and scaled by a log-size error, each component drawn from its fitted distribution for the
   person's bins and correlated with the previous frame's error by the fitted AR(1)
   coefficient.
3. **Identity.** A person detected in the previous frame keeps its id unless the switch hazard
   ``p_switch[o, s, v, h, a, c]`` (``a``: frames since its first detection, ``c``: its box
   centre's distance from the image centre) fires; then, with
   probability ``swap_share``, the switch is an exchange of ids with the person its box
   overlaps most (who must hold an id), else it gets a fresh id. When both are detected, an
   exchange changes two ids and either person's hazard can start it, while the fit counted it
   once in each person's rows; so it goes ahead with probability ``min(1, h_j / h_i) / 2``
   (``h_i``, ``h_j``: the two hazards) and otherwise nothing changes: each pair then exchanges
   at the smaller of the rates fitted for its two members (the followed person, whose id the
   tracker keeps, is not swapped at a passer-by's rate). When the other is not detected, the
   person takes over its id (an event of one person's rows) at the full rate. A person
   returning after ``k`` unseen frames keeps its old id with probability ``p_keep[target, k]``
   (a row for passers-by, one for the followed person).
4. **Score.** Drawn from the fitted score quantiles of the visibility bin.
5. **False positives.** Spurious tracks are born at a Poisson rate (``fp_birth[s]``), live on
   with probability ``fp_survival[s]`` per frame, and take box and score from the recorded
   false positives.

Every number above lives in a JSON file (``format: jitgym-pem/1``), written by
:func:`jitgym.perception.pem.fit.fit_pem` and read by :meth:`PemModel.load`, which refuses a
corrupt or foreign file by name.
"""

from __future__ import annotations

import bisect
import functools
import json
import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from jitgym.types import iou_xywh

FORMAT = "jitgym-pem/1"
BINARY_FACTORS = ("seen", "target")
"""Factors that are flags, not binned values: ``seen`` (detected in the previous frame) and
``target`` (the person the drone follows: the env's tracker always holds it from the first
frame and keeps it centred, which makes its errors unlike a passer-by's)."""
DETECTION_FACTORS = ("visibility", "height", "shake", "seen", "centre", "target")
BOX_FACTORS = ("height", "shake", "visibility")
SWITCH_FACTORS = ("overlap", "shake", "visibility", "height", "age", "centre", "target")
FP_FACTORS = ("shake", "people")
FP_SURVIVAL_FACTORS = ("shake",)
BOX_COMPONENTS = ("dx", "dy", "dlogw", "dlogh")
PAIR_IOU = 0.4
"""A track is a person's detection when its box and the person's full box overlap by at least
this IoU (the fit's pairing); the sampler's boxes keep to it, since the fitted errors are those
of paired detections."""


@dataclass(frozen=True)
class Bins:
    """Bin edges of each feature (left-closed; the last bin is open to the right)."""

    visibility: tuple[float, ...]
    height: tuple[float, ...]
    shake: tuple[float, ...]
    overlap: tuple[float, ...]
    unseen: tuple[float, ...]
    people: tuple[float, ...]
    """Candidate people (visible, tall enough) in the frame."""
    age: tuple[float, ...]
    """Frames since a person's first detection."""
    centre: tuple[float, ...]
    """Distance of a box's centre from the image centre, in image widths / heights."""

    @functools.cached_property
    def _edges(self) -> dict[str, np.ndarray]:
        return {f.name: np.asarray(getattr(self, f.name), np.float64) for f in fields(self)}

    def index(self, name: str, values: np.ndarray) -> np.ndarray:
        """Bin (same shape as ``values``) of each value; below the first edge is bin 0."""
        return np.maximum(np.searchsorted(self._edges[name], values, side="right") - 1, 0)

    def index1(self, name: str, value: float) -> int:
        """:meth:`index` of one value (without numpy's per-call cost)."""
        return max(bisect.bisect_right(getattr(self, name), value) - 1, 0)

    def size(self, name: str) -> int:
        return 2 if name in BINARY_FACTORS else len(getattr(self, name))


@dataclass(frozen=True)
class Table:
    """A table over the bins of ``factors`` (row-major), with a value per cell."""

    factors: tuple[str, ...]
    values: np.ndarray

    def lookup(self, indices: dict[str, np.ndarray]) -> np.ndarray:
        """Values for per-sample bin indices (``indices[factor]``, (N,) int each)."""
        if not self.factors:
            n = len(next(iter(indices.values())))
            return np.broadcast_to(self.values, (n, *self.values.shape))
        return self.values[tuple(indices[f] for f in self.factors)]

    def to_json(self) -> dict:
        return {"factors": list(self.factors), "values": self.values.tolist()}

    @staticmethod
    def from_json(d: dict, what: str) -> Table:
        factors = tuple(_require(d, "factors", list, what))
        values = np.asarray(_require(d, "values", (list, float, int), what), dtype=np.float64)
        return Table(factors, values)


@dataclass
class PemModel:
    """The fitted error model of one tracker (see the module docstring for the steps)."""

    tracker: str
    image_size: tuple[int, int]
    bins: Bins
    p_detect: Table
    box_mean: Table
    """Cells (..., 4): mean error of each box component."""
    box_scale: Table
    """Cells (..., 4): scale (σ for ``gaussian``, b for ``laplace``) of each component."""
    box_family: str
    box_ar: np.ndarray
    """(4,) AR(1) coefficient of each component between consecutive detected frames."""
    p_switch: Table
    swap_share: float
    p_keep: np.ndarray
    """(2, len(bins.unseen)) probability that a person back after k unseen frames keeps its id:
    row 0 for the other people, row 1 for the followed person (a file with one row gives both)."""
    score_quantiles: np.ndarray
    """(len(bins.visibility), Q) quantiles of a detected person's track score."""
    fp_birth: Table
    fp_survival: Table
    fp_boxes: np.ndarray
    """(K, 5) recorded false positives: centre x, centre y, width, height (image shares), score."""
    min_box_height_px: float
    quality: dict

    # ---- file --------------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {
            "format": FORMAT,
            "tracker": self.tracker,
            "image_size": list(self.image_size),
            "bins": {k: list(getattr(self.bins, k)) for k in Bins.__dataclass_fields__},
            "p_detect": self.p_detect.to_json(),
            "box_mean": self.box_mean.to_json(),
            "box_scale": self.box_scale.to_json(),
            "box_family": self.box_family,
            "box_ar": self.box_ar.tolist(),
            "p_switch": self.p_switch.to_json(),
            "swap_share": self.swap_share,
            "p_keep": self.p_keep.tolist(),
            "score_quantiles": self.score_quantiles.tolist(),
            "fp_birth": self.fp_birth.to_json(),
            "fp_survival": self.fp_survival.to_json(),
            "fp_boxes": np.round(self.fp_boxes, 5).tolist(),
            "min_box_height_px": self.min_box_height_px,
            "quality": self.quality,
        }

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=1) + "\n")
        tmp.replace(path)
        return path

    @staticmethod
    def load(path: str | Path) -> PemModel:
        """Read a PEM file; a missing, corrupt or foreign file raises ValueError naming it."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no perception-error model at {path}")
        try:
            d = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(
                f"{path} is not a perception-error model file (not JSON: {exc})"
            ) from None
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise ValueError(
                f"{path} is not a perception-error model file: format {got!r}, expected {FORMAT!r}"
            )
        try:
            return PemModel._from_json(d, str(path))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path} is a corrupt perception-error model file: {exc}") from None

    @staticmethod
    def _from_json(d: dict, what: str) -> PemModel:
        b = _require(d, "bins", dict, what)
        bins = Bins(
            **{
                k: tuple(float(x) for x in _require(b, k, list, what))
                for k in Bins.__dataclass_fields__
            }
        )
        model = PemModel(
            tracker=str(_require(d, "tracker", str, what)),
            image_size=tuple(int(x) for x in _require(d, "image_size", list, what)),
            bins=bins,
            p_detect=Table.from_json(_require(d, "p_detect", dict, what), what),
            box_mean=Table.from_json(_require(d, "box_mean", dict, what), what),
            box_scale=Table.from_json(_require(d, "box_scale", dict, what), what),
            box_family=str(_require(d, "box_family", str, what)),
            box_ar=np.asarray(_require(d, "box_ar", list, what), dtype=np.float64),
            p_switch=Table.from_json(_require(d, "p_switch", dict, what), what),
            swap_share=float(_require(d, "swap_share", (float, int), what)),
            p_keep=_keep_rows(np.asarray(_require(d, "p_keep", list, what), dtype=np.float64)),
            score_quantiles=np.asarray(_require(d, "score_quantiles", list, what), np.float64),
            fp_birth=Table.from_json(_require(d, "fp_birth", dict, what), what),
            fp_survival=Table.from_json(_require(d, "fp_survival", dict, what), what),
            fp_boxes=np.asarray(_require(d, "fp_boxes", list, what), dtype=np.float64).reshape(
                -1, 5
            ),
            min_box_height_px=float(_require(d, "min_box_height_px", (float, int), what)),
            quality=dict(_require(d, "quality", dict, what)),
        )
        model.check()
        return model

    def check(self) -> None:
        """Raise ValueError if the tables do not fit their bins or hold impossible values."""
        for name, table, factors, extra in (
            ("p_detect", self.p_detect, DETECTION_FACTORS, ()),
            ("box_mean", self.box_mean, BOX_FACTORS, (4,)),
            ("box_scale", self.box_scale, BOX_FACTORS, (4,)),
            ("p_switch", self.p_switch, SWITCH_FACTORS, ()),
            ("fp_birth", self.fp_birth, FP_FACTORS, ()),
            ("fp_survival", self.fp_survival, FP_SURVIVAL_FACTORS, ()),
        ):
            unknown = set(table.factors) - set(factors)
            if unknown:
                raise ValueError(f"{name} uses unknown factors {sorted(unknown)}")
            want = (*(self.bins.size(f) for f in table.factors), *extra)
            if table.values.shape != want:
                raise ValueError(f"{name} has shape {table.values.shape}, its bins need {want}")
            if not np.all(np.isfinite(table.values)):
                raise ValueError(f"{name} holds values that are not finite")
        for name, p in (
            ("p_detect", self.p_detect.values),
            ("p_switch", self.p_switch.values),
            ("p_keep", self.p_keep),
            ("fp_survival", self.fp_survival.values),
        ):
            if np.any(p < 0) or np.any(p > 1):
                raise ValueError(f"{name} holds probabilities outside [0, 1]")
        if self.box_family not in ("gaussian", "laplace"):
            raise ValueError(f"box_family must be gaussian or laplace, got {self.box_family!r}")
        if np.any(self.box_scale.values <= 0):
            raise ValueError("box_scale must be > 0")
        if self.box_ar.shape != (4,) or np.any(np.abs(self.box_ar) >= 1):
            raise ValueError(f"box_ar must be 4 values in (-1, 1), got {self.box_ar.tolist()}")
        if self.p_keep.shape != (2, len(self.bins.unseen)):
            raise ValueError(f"p_keep needs 2 rows of {len(self.bins.unseen)} values")
        if self.score_quantiles.ndim != 2 or len(self.score_quantiles) != len(self.bins.visibility):
            raise ValueError("score_quantiles needs one row per visibility bin")
        if not 0 <= self.swap_share <= 1:
            raise ValueError("swap_share must be in [0, 1]")
        if len(self.image_size) != 2 or min(self.image_size) < 1:
            raise ValueError(f"image_size must be (width, height) >= 1, got {self.image_size}")


def _keep_rows(p_keep: np.ndarray) -> np.ndarray:
    """``p_keep`` as (2, K): a one-row table (no target row) serves both."""
    return np.tile(p_keep, (2, 1)) if p_keep.ndim == 1 else p_keep


def _require(d: dict, key: str, kind, what: str):
    if key not in d:
        raise KeyError(f"missing {key!r}")
    value = d[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        raise TypeError(f"{key!r} has type {type(value).__name__}")
    return value


def centre_distance(boxes: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Per xywh box (N, 4): its centre's distance from the image centre, the offsets measured in
    image widths and heights."""
    width, height = image_size
    dx = (boxes[:, 0] + boxes[:, 2] / 2) / width - 0.5
    dy = (boxes[:, 1] + boxes[:, 3] / 2) / height - 0.5
    return np.hypot(dx, dy)


def max_overlap(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per box of (N, 4): the largest IoU with any other box and the index of that box (−1
    when there is none)."""
    n = len(boxes)
    if n < 2:
        return np.zeros(n), np.full(n, -1)
    iou = iou_xywh(np.asarray(boxes, dtype=np.float64), np.asarray(boxes, dtype=np.float64))
    np.fill_diagonal(iou, -1.0)
    j = np.argmax(iou, axis=1)
    best = iou[np.arange(n), j]
    return np.clip(best, 0.0, None), np.where(best > 0, j, -1)


@dataclass
class _Person:
    track_id: int | None = None
    first_seen: int | None = None
    """Frame of the person's first detection."""
    last_seen: int = -(10**9)
    error: np.ndarray | None = None


class PemSampler:
    """Replays a :class:`PemModel` frame by frame: per-person state (id, when last detected,
    the box error of the last detection) and the live false positives, all drawn from one
    seeded generator."""

    def __init__(self, model: PemModel, strength: float = 1.0) -> None:
        if not (isinstance(strength, (int, float)) and math.isfinite(strength) and strength >= 0):
            raise ValueError(f"strength must be a finite number >= 0, got {strength!r}")
        self.model = model
        self.strength = float(strength)
        self.reset(0)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        m = self.model
        self._needs_overlap = "overlap" in (*m.p_detect.factors, *m.p_switch.factors)
        self.people: dict[int, _Person] = {}
        self.fps: list[list[float]] = []  # [id, cx, cy, w, h, score]
        self.frame = 0
        self._next_id = 1

    def _fresh_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def step(
        self,
        bodies: np.ndarray,
        full_boxes: np.ndarray,
        visibility: np.ndarray,
        shake_deg: float,
        targets: np.ndarray | None = None,
    ) -> list[tuple[int, np.ndarray, float]]:
        """One frame. ``bodies`` (N,) ints, ``full_boxes`` (N, 4) px xywh (rows of people in
        front of the camera), ``visibility`` (N,) in [0, 1], ``targets`` (N,) bools (the
        followed person; None: nobody); returns ``(id, box xywh, score)`` per reported track."""
        m, rng, k = self.model, self.rng, self.strength
        self.frame += 1
        t = self.frame
        n = len(bodies)
        out: list[tuple[int, np.ndarray, float]] = []
        crowd = 0
        if n:
            full = np.asarray(full_boxes, dtype=np.float64).reshape(n, 4)
            vis = np.asarray(visibility, dtype=np.float64)
            states = [self.people.setdefault(int(b), _Person()) for b in bodies]
            seen = np.fromiter((s.last_seen == t - 1 for s in states), dtype=np.int64, count=n)
            overlap, partner = max_overlap(full) if self._needs_overlap else (None, None)
            idx = {
                "visibility": self.model.bins.index("visibility", vis),
                "height": self.model.bins.index("height", full[:, 3]),
                "shake": np.full(n, self.model.bins.index1("shake", shake_deg)),
                "overlap": None if overlap is None else self.model.bins.index("overlap", overlap),
                "centre": self.model.bins.index("centre", centre_distance(full, m.image_size)),
                "seen": seen,
                "target": np.zeros(n, np.int64) if targets is None else np.asarray(targets, int),
                "age": self.model.bins.index(
                    "age",
                    np.fromiter(
                        (0 if s.first_seen is None else t - s.first_seen for s in states), float, n
                    ),
                ),
            }
            p_det = m.p_detect.lookup(idx)
            if k != 1.0:  # strength scales the miss probability
                p_det = 1.0 - np.minimum(k * (1.0 - p_det), 1.0)
            candidate = (vis > 0) & (full[:, 3] >= m.min_box_height_px)
            crowd = int(candidate.sum())
            detected = np.flatnonzero(candidate & (rng.random(n) < p_det))
            draws = rng.random((n, 3))
            noise = (
                rng.normal(size=(n, 4)) if m.box_family == "gaussian" else rng.laplace(size=(n, 4))
            )
            if len(detected):
                p_sw = np.minimum(k * m.p_switch.lookup(idx), 1.0)
                is_detected = np.zeros(n, dtype=bool)
                is_detected[detected] = True
                for i in detected:
                    self._assign_id(
                        states, int(i), full, partner, draws[i], p_sw, is_detected, t, targets
                    )
                sub = {f: None if v is None else v[detected] for f, v in idx.items()}
                errors, boxes = self._box_errors(
                    [states[i] for i in detected],
                    noise[detected],
                    m.box_scale.lookup(sub) * k,
                    m.box_mean.lookup(sub),
                    full[detected],
                    t,
                )
                q = m.score_quantiles[sub["visibility"]]
                pos = draws[detected, 2] * (q.shape[1] - 1)
                lo = np.minimum(pos.astype(np.int64), q.shape[1] - 2)
                rows = np.arange(len(detected))
                scores = q[rows, lo] + (q[rows, lo + 1] - q[rows, lo]) * (pos - lo)
                for r, i in enumerate(detected):
                    st = states[i]
                    st.error = errors[r]
                    st.last_seen = t
                    out.append((st.track_id, boxes[r], float(scores[r])))
        out.extend(self._false_positives(shake_deg, crowd))
        return out

    def _assign_id(
        self,
        states: list[_Person],
        i: int,
        full: np.ndarray,
        partner: np.ndarray | None,
        draw: np.ndarray,
        p_switch: np.ndarray,
        is_detected: np.ndarray,
        t: int,
        targets: np.ndarray | None,
    ) -> None:
        """Step 3 of the module docstring for detected person ``i`` (``partner``: per person
        the one its box overlaps most, −1 when none; None: not computed yet; ``p_switch`` and
        ``is_detected``: every person's hazard and detection this frame)."""
        s, m = states[i], self.model
        if s.track_id is None:
            s.track_id = self._fresh_id()
        elif s.last_seen == t - 1:
            h = p_switch[i]
            if draw[0] < h:
                if partner is None:
                    partner = max_overlap(full)[1]
                j = int(partner[i])
                other = states[j] if j >= 0 else None
                if other is not None and other.track_id is not None and draw[1] < m.swap_share:
                    # Both detected: an exchange, in both people's rows of the fit. The other
                    # not detected: i takes over its id, an event of i's rows only.
                    go = 0.5 * min(1.0, p_switch[j] / h) if is_detected[j] else 1.0
                    if draw[1] < m.swap_share * go:
                        s.track_id, other.track_id = other.track_id, s.track_id
                else:
                    s.track_id = self._fresh_id()
        else:
            row = 0 if targets is None else int(bool(targets[i]))
            if draw[1] >= m.p_keep[row, self.model.bins.index1("unseen", t - s.last_seen)]:
                s.track_id = self._fresh_id()
        if s.first_seen is None:
            s.first_seen = t

    def _box_errors(
        self,
        people: list[_Person],
        unit: np.ndarray,
        scale: np.ndarray,
        mean: np.ndarray,
        full: np.ndarray,
        t: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Box errors (D, 4) of the detections and their boxes (D, 4) xywh: AR(1) on the
        previous frame's error where the person was detected then; a draw whose box would not
        pair with the person (IoU < :data:`PAIR_IOU`) is redrawn (up to 4 times, then the cell
        mean). ``unit``: standard draws (D, 4)."""
        m = self.model
        carry = np.fromiter(
            (p.error is not None and p.last_seen == t - 1 for p in people), bool, len(people)
        )
        ar = np.where(carry[:, None], m.box_ar, 0.0)
        prev = np.array([p.error if c else np.zeros(4) for p, c in zip(people, carry, strict=True)])
        base = mean + ar * (prev.reshape(-1, 4) - mean)
        gain = np.sqrt(1.0 - ar * ar) * scale
        errors = base + gain * unit
        boxes = _apply_errors(errors, full)
        for r in np.flatnonzero(~_pairs(boxes, full)):
            one = slice(r, r + 1)
            for _ in range(4):
                draw = (
                    self.rng.normal(size=4)
                    if m.box_family == "gaussian"
                    else self.rng.laplace(size=4)
                )
                errors[r] = base[r] + gain[r] * draw
                boxes[one] = _apply_errors(errors[one], full[one])
                if _pairs(boxes[one], full[one])[0]:
                    break
            else:
                base_box = _apply_errors(base[one], full[one])
                errors[r] = base[r] if _pairs(base_box, full[one])[0] else mean[r]
                boxes[one] = _apply_errors(errors[one], full[one])
        return errors, boxes

    def _false_positives(self, shake_deg: float, crowd: int) -> list[tuple[int, np.ndarray, float]]:
        m, rng = self.model, self.rng
        idx = {
            "shake": np.array([self.model.bins.index1("shake", shake_deg)]),
            "people": np.array([self.model.bins.index1("people", crowd)]),
        }
        if self.fps:
            survival = float(m.fp_survival.lookup(idx)[0])
            alive = rng.random(len(self.fps)) < survival
            self.fps = [fp for fp, a in zip(self.fps, alive, strict=True) if a]
        rate = float(m.fp_birth.lookup(idx)[0]) * self.strength
        if len(m.fp_boxes):
            for _ in range(int(rng.poisson(rate))):
                row = m.fp_boxes[int(rng.integers(len(m.fp_boxes)))]
                self.fps.append([self._fresh_id(), *row])
        width, height = m.image_size
        out = []
        for fid, cx, cy, w, h, score in self.fps:
            bw, bh = w * width, h * height
            box = np.array([cx * width - bw / 2, cy * height - bh / 2, bw, bh])
            out.append((int(fid), box, float(score)))
        return out


def _apply_errors(errors: np.ndarray, full: np.ndarray) -> np.ndarray:
    """Boxes (D, 4) xywh made of full boxes (D, 4) by errors (D, 4): centre moved by dx, dy box
    widths / heights, size scaled by exp(dlogw), exp(dlogh)."""
    w, h = full[:, 2], full[:, 3]
    w2, h2 = w * np.exp(errors[:, 2]), h * np.exp(errors[:, 3])
    cx = full[:, 0] + w / 2 + errors[:, 0] * w
    cy = full[:, 1] + h / 2 + errors[:, 1] * h
    return np.column_stack([cx - w2 / 2, cy - h2 / 2, w2, h2])


def _pairs(boxes: np.ndarray, full: np.ndarray) -> np.ndarray:
    """(D,) whether each box (D, 4) xywh pairs with its person's full box (D, 4)."""
    x0 = np.maximum(boxes[:, 0], full[:, 0])
    y0 = np.maximum(boxes[:, 1], full[:, 1])
    x1 = np.minimum(boxes[:, 0] + boxes[:, 2], full[:, 0] + full[:, 2])
    y1 = np.minimum(boxes[:, 1] + boxes[:, 3], full[:, 1] + full[:, 3])
    inter = np.maximum(x1 - x0, 0.0) * np.maximum(y1 - y0, 0.0)
    union = boxes[:, 2] * boxes[:, 3] + full[:, 2] * full[:, 3] - inter
    return inter >= PAIR_IOU * np.maximum(union, 1e-12)
