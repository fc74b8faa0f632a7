"""Fitting a perception-error model from recorded episodes (:mod:`~jitgym.perception.pem.record`).

Pairing: in each frame, the tracker's boxes are matched one-to-one to the people's full boxes
by the Hungarian method on IoU (pairs below ``PAIR_IOU`` are not matches). A candidate person
(visible, box at least ``MIN_BOX_HEIGHT_PX`` tall) with a match is detected, under the matched
track's id; unmatched tracks are false positives.

The probability and rate tables are small GLMs over the bins (:func:`_glm_table`: main effects
and pairwise interactions, L2-penalised); the box-error cells are binned estimates shrunk toward
the pooled value (a pseudo-count of ``PSEUDO_COUNT`` samples). Each table keeps the factors
chosen by two-fold held-out likelihood
(episodes split by parity): forward selection adds the factor that raises the held-out
log-likelihood most and stops when none does. The box error's family (Gaussian or Laplace) is
chosen the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from jitgym.perception.pem.model import (
    BINARY_FACTORS,
    BOX_FACTORS,
    DETECTION_FACTORS,
    FP_FACTORS,
    FP_SURVIVAL_FACTORS,
    SWITCH_FACTORS,
    Bins,
    PemModel,
    Table,
    centre_distance,
    max_overlap,
)
from jitgym.types import iou_xywh

PAIR_IOU = 0.4
MIN_BOX_HEIGHT_PX = 4.0
PSEUDO_COUNT = 4.0
L2_PENALTY = 1.0
SCORE_QUANTILES = 21
MAX_FP_BOXES = 4000
DEFAULT_BINS = Bins(
    visibility=(0.0, 0.1, 0.25, 0.5, 0.75, 0.95),
    height=(0.0, 8.0, 16.0, 32.0, 64.0, 128.0),
    shake=(0.0, 0.5, 1.0, 2.0, 4.0, 8.0),
    overlap=(0.0, 0.05, 0.2, 0.4, 0.6),
    unseen=(2.0, 3.0, 6.0, 11.0, 31.0),
    people=(0.0, 1.0, 3.0, 6.0, 11.0, 21.0),
    age=(0.0, 5.0, 20.0, 50.0, 100.0, 200.0),
    centre=(0.0, 0.1, 0.2, 0.35, 0.5),
)


@dataclass
class Paired:
    """Per person-frame and per false-positive arrays of a set of episodes."""

    episode: np.ndarray
    frame: np.ndarray
    body: np.ndarray
    role: np.ndarray
    visibility: np.ndarray
    full: np.ndarray
    overlap: np.ndarray
    shake: np.ndarray
    candidate: np.ndarray
    detected: np.ndarray
    seen: np.ndarray
    """Detected in the previous frame."""
    gap: np.ndarray
    """Frames since the last detection (0: never detected before)."""
    track_id: np.ndarray
    """Matched id (−1 when not detected)."""
    prev_id: np.ndarray
    """Id at the last detection (−1: none)."""
    age: np.ndarray
    """Frames since the person's first detection (0: none before)."""
    partner_prev_id: np.ndarray
    """Id the most-overlapping other person had in the previous frame (−1: none)."""
    box: np.ndarray
    score: np.ndarray
    error: np.ndarray
    """(N, 4) dx, dy (box shares), dlogw, dlogh of detected rows (NaN otherwise)."""
    prev_error: np.ndarray
    """(N, 4) the error of the previous frame's detection when ``seen`` (NaN otherwise)."""
    fp_episode: np.ndarray
    fp_frame: np.ndarray
    fp_box: np.ndarray
    fp_score: np.ndarray
    fp_born: np.ndarray
    """The false positive's id was not a false positive in the previous frame."""
    frame_episode: np.ndarray
    frame_shake: np.ndarray
    frame_fp: np.ndarray
    frame_fp_births: np.ndarray
    frame_people: np.ndarray
    """Per frame: candidate people."""
    fp_alive_prev: np.ndarray
    """Per frame: false positives of the previous frame (for the survival rate)."""
    fp_survived: np.ndarray
    """Per frame: how many of them are false positives again with the same id."""


def pair_episodes(episodes: list[dict], image_size: tuple[int, int] = (256, 144)) -> Paired:
    """Pair tracks with people in every frame of ``episodes`` (see the module docstring)."""
    width, height = image_size
    cols: dict[str, list] = {k: [] for k in Paired.__dataclass_fields__}
    for e, ep in enumerate(episodes):
        people, tracks, frames = ep["people"], ep["tracks"], ep["frames"]
        shake_of = dict(zip(frames[:, 0].astype(int), frames[:, 1], strict=True))
        last: dict[int, tuple[int, int, np.ndarray]] = {}  # body → (frame, id, error)
        first: dict[int, int] = {}  # body → frame of its first detection
        ids_prev: dict[int, int] = {}  # body → id in the previous frame
        fp_prev: set[int] = set()
        for t in frames[:, 0].astype(int):
            rows = people[people[:, 0] == t]
            full = rows[:, 4:8]
            ok = np.all(np.isfinite(full), axis=1) & (full[:, 2] > 0) & (full[:, 3] > 0)
            ok &= (full[:, 0] < width) & (full[:, 1] < height)
            ok &= (full[:, 0] + full[:, 2] > 0) & (full[:, 1] + full[:, 3] > 0)
            rows, full = rows[ok], full[ok]
            tr = tracks[tracks[:, 0] == t]
            n = len(rows)
            vis = rows[:, 3]
            cand = (vis > 0) & (full[:, 3] >= MIN_BOX_HEIGHT_PX)
            match = np.full(n, -1)
            if n and len(tr):
                iou = iou_xywh(full, tr[:, 2:6])
                iou[~cand] = 0.0
                r, c = linear_sum_assignment(-iou)
                good = iou[r, c] >= PAIR_IOU
                match[r[good]] = c[good]
            overlap, partner = max_overlap(full)
            bodies = rows[:, 1].astype(int)
            ids_now: dict[int, int] = {}
            for i in range(n):
                b = int(bodies[i])
                prev = last.get(b)
                detected = match[i] >= 0
                err = np.full(4, np.nan)
                box = np.full(4, np.nan)
                tid, score = -1, np.nan
                if detected:
                    box = tr[match[i], 2:6]
                    tid, score = int(tr[match[i], 1]), float(tr[match[i], 6])
                    x, y, w, h = full[i]
                    err = np.array(
                        [
                            (box[0] + box[2] / 2 - x - w / 2) / w,
                            (box[1] + box[3] / 2 - y - h / 2) / h,
                            np.log(max(box[2], 1e-3) / w),
                            np.log(max(box[3], 1e-3) / h),
                        ]
                    )
                    ids_now[b] = tid
                seen = prev is not None and prev[0] == t - 1
                j = int(partner[i])
                cols["episode"].append(e)
                cols["frame"].append(t)
                cols["body"].append(b)
                cols["role"].append(int(rows[i, 2]))
                cols["visibility"].append(vis[i])
                cols["full"].append(full[i])
                cols["overlap"].append(overlap[i])
                cols["shake"].append(shake_of[t])
                cols["candidate"].append(bool(cand[i]))
                cols["detected"].append(detected)
                cols["seen"].append(seen)
                cols["gap"].append(0 if prev is None else t - prev[0])
                cols["track_id"].append(tid)
                cols["prev_id"].append(-1 if prev is None else prev[1])
                cols["age"].append(0 if prev is None else t - first[b])
                cols["partner_prev_id"].append(-1 if j < 0 else ids_prev.get(int(bodies[j]), -1))
                cols["box"].append(box)
                cols["score"].append(score)
                cols["error"].append(err)
                cols["prev_error"].append(prev[2] if seen else np.full(4, np.nan))
                if detected:
                    first.setdefault(b, t)
                    last[b] = (t, tid, err)
            unmatched = sorted(set(range(len(tr))) - set(match[match >= 0].tolist()))
            fp_now = set()
            births = 0
            for c in unmatched:
                fid = int(tr[c, 1])
                fp_now.add(fid)
                born = fid not in fp_prev
                births += born
                cols["fp_episode"].append(e)
                cols["fp_frame"].append(t)
                cols["fp_box"].append(tr[c, 2:6])
                cols["fp_score"].append(tr[c, 6])
                cols["fp_born"].append(born)
            cols["frame_episode"].append(e)
            cols["frame_shake"].append(shake_of[t])
            cols["frame_fp"].append(len(unmatched))
            cols["frame_fp_births"].append(births)
            cols["frame_people"].append(int(cand.sum()))
            cols["fp_alive_prev"].append(len(fp_prev))
            cols["fp_survived"].append(len(fp_prev & fp_now))
            fp_prev = fp_now
            ids_prev = ids_now
    shapes = {"full": 4, "box": 4, "error": 4, "prev_error": 4, "fp_box": 4}
    out = {}
    for k, v in cols.items():
        if k in shapes:
            out[k] = np.array(v, dtype=np.float64).reshape(-1, shapes[k])
        else:
            out[k] = np.array(v)
    return Paired(**out)


# ---- binned estimates with held-out factor selection ----------------------------------------
def _indices(bins: Bins, factors: tuple[str, ...], columns: dict[str, np.ndarray]) -> tuple:
    return tuple(
        columns[f].astype(int) if f in BINARY_FACTORS else bins.index(f, columns[f])
        for f in factors
    )


def _shape(bins: Bins, factors: tuple[str, ...]) -> tuple[int, ...]:
    return tuple(bins.size(f) for f in factors)


def _cell_sums(values: np.ndarray, idx: tuple, shape: tuple) -> np.ndarray:
    """Sums of ``values`` (N, ...) per cell of ``shape`` (cells given by ``idx``, one (N,)
    index array per axis); shape (*shape, ...)."""
    values = np.asarray(values, dtype=np.float64)
    flat = np.ravel_multi_index(idx, shape) if shape else np.zeros(len(values), dtype=np.int64)
    cells = int(np.prod(shape)) if shape else 1
    rest = values.shape[1:]
    v = values.reshape(len(values), -1)
    sums = (
        np.stack(
            [np.bincount(flat, weights=v[:, j], minlength=cells) for j in range(v.shape[1])],
            axis=-1,
        )
        if len(v)
        else np.zeros((cells, v.shape[1]))
    )
    return sums.reshape((*shape, *rest))


def _bernoulli_table(y: np.ndarray, idx: tuple, shape: tuple, prior) -> np.ndarray:
    """Shrunk cell means: (sum + PSEUDO_COUNT · prior) / (count + PSEUDO_COUNT); ``prior``
    broadcasts against the cells."""
    k = _cell_sums(y, idx, shape)
    n = _cell_sums(np.ones(len(y)), idx, shape)
    return (k + PSEUDO_COUNT * prior) / (n + PSEUDO_COUNT)


def _glm_table(y: np.ndarray, idx: tuple, shape: tuple, family: str) -> np.ndarray:
    """Per-cell probability (``family="bernoulli"``, logit link) or rate (``"poisson"``, log
    link) of a GLM over the cells' bins: an intercept, a main effect per bin of each factor and
    an interaction per bin pair of each factor pair, with an L2 penalty of ``L2_PENALTY`` on all
    but the intercept. Fitted on per-cell sums, so its cost follows the number of cells; a sparse
    cell borrows from its row's and column's effects instead of taking its few samples' mean."""
    from scipy.optimize import minimize

    k = _cell_sums(y, idx, shape).reshape(-1)
    n = _cell_sums(np.ones(len(y)), idx, shape).reshape(-1)
    pooled = (k.sum() + 0.5) / (n.sum() + 1.0)
    link0 = np.log(pooled / (1 - pooled)) if family == "bernoulli" else np.log(pooled)
    if not shape:
        return np.asarray(1 / (1 + np.exp(-link0)) if family == "bernoulli" else np.exp(link0))
    grid = np.indices(shape).reshape(len(shape), -1)
    blocks = [np.eye(size)[grid[a]] for a, size in enumerate(shape)]
    for a in range(len(shape)):
        for b in range(a + 1, len(shape)):
            pair = grid[a] * shape[b] + grid[b]
            blocks.append(np.eye(shape[a] * shape[b])[pair])
    x = np.hstack(blocks)

    def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
        eta = link0 + w[0] + x @ w[1:]
        if family == "bernoulli":
            ll = k * eta - n * np.logaddexp(0.0, eta)
            resid = k - n / (1 + np.exp(-eta))
        else:
            rate = np.exp(eta)
            ll = k * eta - n * rate
            resid = k - n * rate
        grad = -np.concatenate([[resid.sum()], x.T @ resid])
        grad[1:] += 2 * L2_PENALTY * w[1:]
        return float(-ll.sum() + L2_PENALTY * np.dot(w[1:], w[1:])), grad

    w = minimize(loss, np.zeros(1 + x.shape[1]), jac=True, method="L-BFGS-B").x
    eta = (link0 + w[0] + x @ w[1:]).reshape(shape)
    return 1 / (1 + np.exp(-eta)) if family == "bernoulli" else np.exp(eta)


def _bernoulli_ll(y: np.ndarray, p: np.ndarray) -> float:
    p = np.clip(p, 1e-6, 1 - 1e-6)
    return float(np.sum(y * np.log(p) + (1 - y) * np.log(1 - p)))


def _poisson_ll(y: np.ndarray, rate: np.ndarray) -> float:
    rate = np.clip(rate, 1e-6, None)
    return float(np.sum(y * np.log(rate) - rate))


def _select(
    candidates: tuple[str, ...], held_out_ll, fold: np.ndarray
) -> tuple[tuple[str, ...], dict]:
    """Forward selection of factors by the summed two-fold held-out log-likelihood
    ``held_out_ll(factors, train_mask, test_mask)``."""

    def score(factors: tuple[str, ...]) -> float:
        return sum(held_out_ll(factors, fold != f, fold == f) for f in (0, 1))

    chosen: tuple[str, ...] = ()
    best = score(chosen)
    trail = {"(none)": round(best, 1)}
    while True:
        options = [(score(chosen + (f,)), f) for f in candidates if f not in chosen]
        if not options:
            break
        ll, f = max(options)
        if ll <= best:
            break
        chosen, best = chosen + (f,), ll
        trail["+".join(chosen)] = round(best, 1)
    return chosen, {"factors": list(chosen), "held_out_log_likelihood": trail}


def _fit_bernoulli(
    y: np.ndarray, columns: dict, candidates: tuple[str, ...], fold: np.ndarray, bins: Bins
) -> tuple[Table, dict]:
    y = y.astype(np.float64)

    def held_out(factors, train, test):
        idx = _indices(bins, factors, columns)
        table = _glm_table(
            y[train], tuple(i[train] for i in idx), _shape(bins, factors), "bernoulli"
        )
        return _bernoulli_ll(y[test], table[tuple(i[test] for i in idx)])

    factors, quality = _select(candidates, held_out, fold)
    prior = float(y.mean()) if len(y) else 0.5
    table = _glm_table(y, _indices(bins, factors, columns), _shape(bins, factors), "bernoulli")
    quality["samples"] = int(len(y))
    quality["rate"] = round(prior, 5)
    return Table(factors, table), quality


def _box_cells(err: np.ndarray, idx: tuple, shape: tuple, family: str):
    """Per-cell location and scale (…, 4), shrunk toward the pooled ones."""
    n = _cell_sums(np.ones(len(err)), idx, shape)
    if family == "gaussian":
        loc0 = err.mean(axis=0)
        loc = (_cell_sums(err, idx, shape) + PSEUDO_COUNT * loc0) / (n[..., None] + PSEUDO_COUNT)
        var0 = err.var(axis=0) + 1e-8
        v = _cell_sums((err - loc[idx]) ** 2, idx, shape)
        scale = np.sqrt((v + PSEUDO_COUNT * var0) / (n[..., None] + PSEUDO_COUNT))
    else:
        loc0 = np.median(err, axis=0)
        loc = np.broadcast_to(loc0, (*shape, 4)).copy()
        flat = np.ravel_multi_index(idx, shape) if shape else np.zeros(len(err), int)
        for cell in np.unique(flat):
            sel = flat == cell
            m = int(sel.sum())
            where = np.unravel_index(cell, shape) if shape else ()
            loc[where] = (m * np.median(err[sel], axis=0) + PSEUDO_COUNT * loc0) / (
                m + PSEUDO_COUNT
            )
        b0 = np.mean(np.abs(err - loc0), axis=0) + 1e-8
        a = _cell_sums(np.abs(err - loc[idx]), idx, shape)
        scale = (a + PSEUDO_COUNT * b0) / (n[..., None] + PSEUDO_COUNT)
    return loc, np.maximum(scale, 1e-6)


def _box_ll(err: np.ndarray, loc: np.ndarray, scale: np.ndarray, family: str) -> float:
    z = (err - loc) / scale
    if family == "gaussian":
        return float(np.sum(-0.5 * z * z - np.log(scale) - 0.5 * np.log(2 * np.pi)))
    return float(np.sum(-np.abs(z) - np.log(2 * scale)))


def _fit_box(err: np.ndarray, columns: dict, fold: np.ndarray, bins: Bins):
    results = {}
    for family in ("gaussian", "laplace"):

        def held_out(factors, train, test, family=family):
            idx = _indices(bins, factors, columns)
            loc, scale = _box_cells(
                err[train], tuple(i[train] for i in idx), _shape(bins, factors), family
            )
            t_idx = tuple(i[test] for i in idx)
            return _box_ll(err[test], loc[t_idx], scale[t_idx], family)

        factors, quality = _select(BOX_FACTORS, held_out, fold)
        best = max(quality["held_out_log_likelihood"].values())
        results[family] = (best, factors, quality)
    family = max(results, key=lambda f: results[f][0])
    _, factors, quality = results[family]
    loc, scale = _box_cells(err, _indices(bins, factors, columns), _shape(bins, factors), family)
    quality["family"] = family
    quality["family_held_out_log_likelihood"] = {f: round(r[0], 1) for f, r in results.items()}
    quality["samples"] = int(len(err))
    return Table(factors, loc), Table(factors, scale), family, quality


def fit_pem(
    episodes: list[dict],
    tracker: str,
    image_size: tuple[int, int] = (256, 144),
    bins: Bins = DEFAULT_BINS,
) -> PemModel:
    """Fit every table of a :class:`PemModel` to recorded ``episodes``."""
    if len(episodes) < 2:
        raise ValueError(f"fitting needs at least 2 recorded episodes, got {len(episodes)}")
    p = pair_episodes(episodes, image_size)
    fold_of = p.episode % 2
    quality: dict = {"episodes": len(episodes), "frames": int(len(p.frame_episode))}
    columns = {
        "visibility": p.visibility,
        "height": p.full[:, 3],
        "shake": p.shake,
        "overlap": p.overlap,
        "seen": p.seen.astype(int),
        "target": (p.role == 0).astype(int),
        "age": p.age,
        "centre": centre_distance(p.full, image_size),
    }

    # 1. detection
    c = p.candidate
    sub = {k: v[c] for k, v in columns.items()}
    p_detect, quality["detection"] = _fit_bernoulli(
        p.detected[c], sub, DETECTION_FACTORS, fold_of[c], bins
    )

    # 2. box error (detected rows)
    d = p.detected & np.all(np.isfinite(p.error), axis=1)
    err = np.clip(p.error[d], -3.0, 3.0)
    sub = {k: v[d] for k, v in columns.items()}
    box_mean, box_scale, family, quality["box"] = _fit_box(err, sub, fold_of[d], bins)
    both = d & p.seen & np.all(np.isfinite(p.prev_error), axis=1)
    pairs = {k: v[both] for k, v in columns.items()}
    cells = _indices(bins, box_mean.factors, pairs)
    loc_now = box_mean.values[cells] if box_mean.factors else box_mean.values
    a = np.clip(p.error[both], -3, 3) - loc_now
    b = np.clip(p.prev_error[both], -3, 3) - loc_now
    ar = np.clip(np.sum(a * b, axis=0) / np.maximum(np.sum(b * b, axis=0), 1e-12), 0.0, 0.95)
    quality["box"]["ar1"] = [round(float(x), 4) for x in ar]
    quality["box"]["ar1_pairs"] = int(both.sum())

    # 3. identities
    cont = p.detected & p.seen & (p.prev_id >= 0)
    switched = (p.track_id != p.prev_id)[cont]
    sub = {k: v[cont] for k, v in columns.items()}
    p_switch, quality["switch"] = _fit_bernoulli(switched, sub, SWITCH_FACTORS, fold_of[cont], bins)
    sw = cont & (p.track_id != p.prev_id)
    swaps = sw & (p.partner_prev_id >= 0) & (p.track_id == p.partner_prev_id)
    swap_share = float((swaps.sum() + 0.5) / (sw.sum() + 1.0))
    quality["switch"]["swap_share"] = round(swap_share, 4)
    back = p.detected & (p.gap >= 2) & (p.prev_id >= 0)
    keep = (p.track_id == p.prev_id)[back].astype(float)
    gap_idx = bins.index("unseen", p.gap[back].astype(float))
    is_target = (p.role[back] == 0).astype(np.int64)
    prior = float(keep.mean()) if len(keep) else 0.5
    # Each row shrinks toward its own pooled rate, that toward the overall one.
    group = _bernoulli_table(keep, (is_target,), (2,), prior)
    p_keep = _bernoulli_table(keep, (is_target, gap_idx), (2, len(bins.unseen)), group[:, None])
    quality["returns"] = {
        "samples": int(back.sum()),
        "target_samples": int(is_target.sum()),
        "keep_rate": round(prior, 4),
        "keep_rate_by_role": [round(float(x), 4) for x in group],
    }

    # 4. scores by visibility bin
    qs = np.linspace(0, 1, SCORE_QUANTILES)
    sc = p.score[d]
    pooled = np.quantile(sc, qs) if len(sc) else np.linspace(0.5, 1.0, SCORE_QUANTILES)
    vis_idx = bins.index("visibility", p.visibility[d])
    score_q = np.array(
        [
            np.quantile(sc[vis_idx == i], qs) if (vis_idx == i).sum() >= 20 else pooled
            for i in range(len(bins.visibility))
        ]
    )

    # 5. false positives: births (Poisson by frame), survival, boxes
    fcols = {"shake": p.frame_shake, "people": p.frame_people}
    ffold = p.frame_episode % 2
    births = p.frame_fp_births.astype(float)

    def fp_held_out(factors, train, test):
        idx = _indices(bins, factors, fcols)
        table = _glm_table(
            births[train], tuple(i[train] for i in idx), _shape(bins, factors), "poisson"
        )
        return _poisson_ll(births[test], table[tuple(i[test] for i in idx)])

    fp_factors, quality["fp_birth"] = _select(FP_FACTORS, fp_held_out, ffold)
    fp_birth = Table(
        fp_factors,
        _glm_table(births, _indices(bins, fp_factors, fcols), _shape(bins, fp_factors), "poisson"),
    )
    # survival: one Bernoulli row per false positive of the previous frame
    alive = p.fp_alive_prev.astype(int)
    rows = np.repeat(np.arange(len(alive)), alive)
    lived = np.concatenate([np.arange(a) < s for a, s in zip(alive, p.fp_survived, strict=True)])
    scols = {"shake": p.frame_shake[rows], "people": p.frame_people[rows]}
    survival_table, quality["fp_survival"] = _fit_bernoulli(
        lived.astype(float), scols, FP_SURVIVAL_FACTORS, (p.frame_episode % 2)[rows], bins
    )
    survival_table = Table(survival_table.factors, np.minimum(survival_table.values, 0.99))
    quality["fp_birth"]["fp_per_frame"] = round(float(p.frame_fp.mean()), 4)
    quality["fp_birth"]["survival"] = quality["fp_survival"]["rate"]
    width, height = image_size
    born = p.fp_born.astype(bool)
    fb = p.fp_box[born]
    fp_boxes = (
        np.column_stack(
            [
                (fb[:, 0] + fb[:, 2] / 2) / width,
                (fb[:, 1] + fb[:, 3] / 2) / height,
                fb[:, 2] / width,
                fb[:, 3] / height,
                p.fp_score[born],
            ]
        )
        if len(fb)
        else np.zeros((0, 5))
    )
    if len(fp_boxes) > MAX_FP_BOXES:
        keep_rows = np.random.default_rng(0).choice(len(fp_boxes), MAX_FP_BOXES, replace=False)
        fp_boxes = fp_boxes[np.sort(keep_rows)]

    model = PemModel(
        tracker=tracker,
        image_size=(int(width), int(height)),
        bins=bins,
        p_detect=p_detect,
        box_mean=box_mean,
        box_scale=box_scale,
        box_family=family,
        box_ar=ar,
        p_switch=p_switch,
        swap_share=swap_share,
        p_keep=p_keep,
        score_quantiles=score_q,
        fp_birth=fp_birth,
        fp_survival=survival_table,
        fp_boxes=fp_boxes,
        min_box_height_px=MIN_BOX_HEIGHT_PX,
        quality=quality,
    )
    model.check()
    return model
