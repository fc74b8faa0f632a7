"""Per-frame fidelity of a perception-error model: the recorded tracker, the PEM and the oracle
on the same held-out ground truth, scored by one pairing
(:func:`~jitgym.perception.pem.fit.pair_episodes`) and tabled by camera-shake tercile.

The PEM and the oracle are replayed open loop over the recorded people and camera rotations of
each held-out episode (``replicates`` seeds each), so all three see the same flights.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jitgym.perception.pem.fit import DEFAULT_BINS, Paired, pair_episodes
from jitgym.perception.pem.model import PemModel, PemSampler
from jitgym.perception.pem.record import TRACK_COLUMNS

ROLES = ("target", "distractor", "bystander")
TOLERANCE = {"recall_points": 5.0, "relative": 0.25}
MIN_BIN_SAMPLES = 50
TERCILES = ("low", "mid", "high", "all")
"""Rows of the tables: the frames of each camera-shake tercile, then all frames."""


def replay_pem(model: PemModel, episode: dict, seed: int, strength: float = 1.0) -> dict:
    """``episode`` with its tracks replaced by the PEM's, drawn from the recorded truth."""
    sampler = PemSampler(model, strength)
    sampler.reset(seed)
    people = episode["people"]
    rows = []
    for t, shake in episode["frames"]:
        p = people[people[:, 0] == t]
        p = p[np.all(np.isfinite(p[:, 4:8]), axis=1)]
        out = sampler.step(p[:, 1].astype(int), p[:, 4:8], p[:, 3], shake, p[:, 2] == 0)
        for tid, box, score in out:
            rows.append([t, tid, *box, score])
    return {**episode, "tracks": np.array(rows, dtype=np.float64).reshape(-1, len(TRACK_COLUMNS))}


def replay_oracle(episode: dict, seed: int) -> dict:
    """``episode`` with its tracks replaced by the oracle backend's (default settings)."""
    from jitgym.perception.oracle import OracleBackend
    from jitgym.types import CameraPose, Frame, PersonGroundTruth

    oracle = OracleBackend()
    oracle.reset(seed)
    people = episode["people"]
    pose = CameraPose(np.zeros(3), np.eye(3))
    rows = []
    for t, _ in episode["frames"]:
        p = people[people[:, 0] == t]
        truth = [
            PersonGroundTruth(
                body_id=int(r[1]),
                role=ROLES[int(r[2])],
                visible_box=None if not np.all(np.isfinite(r[8:12])) else r[8:12].copy(),
                full_box=None if not np.all(np.isfinite(r[4:8])) else r[4:8].copy(),
                box3d=None,
                visibility=float(r[3]),
                depth_m=float(r[12]),
            )
            for r in p
        ]
        for tr in oracle.update(Frame(float(t), None, pose, truth)):
            rows.append([t, tr.id, *(float(v) for v in tr.box_xywh_px), tr.score])
    return {**episode, "tracks": np.array(rows, dtype=np.float64).reshape(-1, len(TRACK_COLUMNS))}


@dataclass(frozen=True)
class FidelityRow:
    source: str
    tercile: str
    recall_by_visibility: dict[str, float | None]
    target_switches_per_episode: float
    median_centre_error_px: float
    false_positives_per_frame: float
    samples_by_visibility: dict[str, int]


def _vis_labels() -> list[str]:
    e = list(DEFAULT_BINS.visibility)
    return [f"{lo:g}-{hi:g}" for lo, hi in zip(e, [*e[1:], 1.0], strict=True)]


def fidelity_rows(
    paired: Paired, episodes: int, source: str, edges: np.ndarray
) -> list[FidelityRow]:
    """One row per shake tercile and one of all frames (edges: the two inner tercile
    boundaries, deg)."""
    labels = _vis_labels()
    t_rows = np.digitize(paired.shake, edges)
    t_frames = np.digitize(paired.frame_shake, edges)
    names = TERCILES
    vis_bin = DEFAULT_BINS.index("visibility", paired.visibility)
    cont = paired.detected & paired.seen & (paired.prev_id >= 0)
    switch = cont & (paired.track_id != paired.prev_id) & (paired.role == 0)
    w, h = paired.full[:, 2], paired.full[:, 3]
    centre_err = np.hypot(paired.error[:, 0] * w, paired.error[:, 1] * h)
    out = []
    for k, name in enumerate(names):
        sel = t_rows == k if name != "all" else np.ones(len(t_rows), bool)
        recall, counts = {}, {}
        for b, label in enumerate(labels):
            m = sel & paired.candidate & (vis_bin == b)
            counts[label] = int(m.sum())
            recall[label] = float(paired.detected[m].mean()) if m.sum() >= MIN_BIN_SAMPLES else None
        det = sel & paired.detected
        fr = t_frames == k if name != "all" else np.ones(len(t_frames), bool)
        out.append(
            FidelityRow(
                source=source,
                tercile=name,
                recall_by_visibility=recall,
                target_switches_per_episode=float(switch[sel].sum() / max(episodes, 1)),
                median_centre_error_px=float(np.median(centre_err[det]))
                if det.any()
                else float("nan"),
                false_positives_per_frame=float(paired.frame_fp[fr].mean()) if fr.any() else 0.0,
                samples_by_visibility=counts,
            )
        )
    return out


def validate(model: PemModel, episodes: list[dict], replicates: int = 3) -> dict:
    """Fidelity rows of the tracker (the records), the PEM and the oracle, and per tercile
    whether the PEM is within the tolerances of the tracker (:data:`TOLERANCE`)."""
    size = model.image_size
    tracker = pair_episodes(episodes, size)
    edges = np.quantile(tracker.frame_shake, [1 / 3, 2 / 3])
    pem_eps = [
        replay_pem(model, ep, seed=1000 * r + k)
        for r in range(replicates)
        for k, ep in enumerate(episodes)
    ]
    oracle_eps = [replay_oracle(ep, seed=k) for k, ep in enumerate(episodes)]
    rows = {
        "tracker": fidelity_rows(tracker, len(episodes), model.tracker, edges),
        "pem": fidelity_rows(pair_episodes(pem_eps, size), len(pem_eps), "pem", edges),
        "oracle": fidelity_rows(pair_episodes(oracle_eps, size), len(episodes), "oracle", edges),
    }
    checks = []
    for ref, pem in zip(rows["tracker"], rows["pem"], strict=True):
        gaps = [
            abs(pem.recall_by_visibility[b] - ref.recall_by_visibility[b]) * 100
            for b in ref.recall_by_visibility
            if ref.recall_by_visibility[b] is not None and pem.recall_by_visibility[b] is not None
        ]
        rel = {
            "target_switches_per_episode": _relative(
                pem.target_switches_per_episode, ref.target_switches_per_episode
            ),
            "median_centre_error_px": _relative(
                pem.median_centre_error_px, ref.median_centre_error_px
            ),
            "false_positives_per_frame": _relative(
                pem.false_positives_per_frame, ref.false_positives_per_frame
            ),
        }
        checks.append(
            {
                "tercile": ref.tercile,
                "max_recall_gap_points": round(max(gaps), 2) if gaps else None,
                "recall_ok": bool(gaps) and max(gaps) <= TOLERANCE["recall_points"],
                **{f"{k}_relative_gap": None if v is None else round(v, 3) for k, v in rel.items()},
                **{f"{k}_ok": v is not None and v <= TOLERANCE["relative"] for k, v in rel.items()},
            }
        )
    return {
        "tracker": model.tracker,
        "episodes": len(episodes),
        "replicates": replicates,
        "shake_tercile_edges_deg": [round(float(e), 3) for e in edges],
        "rows": {k: [r.__dict__ for r in v] for k, v in rows.items()},
        "checks": checks,
    }


def _relative(value: float, reference: float) -> float | None:
    if not np.isfinite(value) or not np.isfinite(reference):
        return None
    if reference == 0:
        return 0.0 if value == 0 else float("inf")
    return abs(value - reference) / abs(reference)


def format_fidelity(result: dict) -> str:
    """Markdown tables of :func:`validate`'s result."""
    labels = _vis_labels()
    lines = [
        f"Shake terciles (deg): < {result['shake_tercile_edges_deg'][0]}, "
        f"< {result['shake_tercile_edges_deg'][1]}, above; all: every frame; "
        f"{result['episodes']} held-out episodes ({result['replicates']} PEM replays each).",
        "",
        "| shake | source | "
        + " | ".join(f"recall v {b}" for b in labels)
        + " | target id switches / ep | median centre error px | FP / frame |",
        "|" + " --- |" * (len(labels) + 5),
    ]
    for k in range(len(TERCILES)):
        for source in ("tracker", "pem", "oracle"):
            r = result["rows"][source][k]
            rec = [
                "–"
                if r["recall_by_visibility"][b] is None
                else f"{100 * r['recall_by_visibility'][b]:.1f}"
                for b in labels
            ]
            lines.append(
                f"| {r['tercile']} | {source} | "
                + " | ".join(rec)
                + f" | {r['target_switches_per_episode']:.2f} | {r['median_centre_error_px']:.2f}"
                f" | {r['false_positives_per_frame']:.3f} |"
            )
    lines += [
        "",
        "| shake | max recall gap (points) | switches gap | centre error gap | FP gap |",
        "| --- | --- | --- | --- | --- |",
    ]
    for c in result["checks"]:

        def cell(key: str, c: dict = c) -> str:
            v = c[f"{key}_relative_gap"]
            return "–" if v is None else f"{100 * v:.0f} % {'ok' if c[key + '_ok'] else 'MISS'}"

        gap = c["max_recall_gap_points"]
        lines.append(
            f"| {c['tercile']} | {'–' if gap is None else gap} {'ok' if c['recall_ok'] else 'MISS'}"
            f" | {cell('target_switches_per_episode')} | {cell('median_centre_error_px')} | "
            f"{cell('false_positives_per_frame')} |"
        )
    return "\n".join(lines)


def plot_fidelity(result: dict, path) -> None:
    """Recall by visibility per shake tercile (tracker, PEM, oracle) and the three per-frame
    rates, as one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = _vis_labels()
    fig, axes = plt.subplots(1, 6, figsize=(20, 3.6))
    colours = {"tracker": "black", "pem": "tab:blue", "oracle": "tab:orange"}
    for k in range(3):
        ax = axes[k]
        for source, colour in colours.items():
            r = result["rows"][source][k]
            ys = [
                np.nan if r["recall_by_visibility"][b] is None else r["recall_by_visibility"][b]
                for b in labels
            ]
            ax.plot(range(len(labels)), ys, "o-", color=colour, label=source)
        ax.set_xticks(range(len(labels)), labels, rotation=45, fontsize=7)
        ax.set_ylim(0, 1.02)
        ax.set_title(f"recall by visibility, {result['rows']['tracker'][k]['tercile']} shake")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    for ax, key, title in zip(
        axes[3:],
        ("target_switches_per_episode", "median_centre_error_px", "false_positives_per_frame"),
        ("target id switches / episode", "median centre error (px)", "false positives / frame"),
        strict=True,
    ):
        x = np.arange(len(TERCILES))
        for j, (source, colour) in enumerate(colours.items()):
            ax.bar(
                x + (j - 1) * 0.27,
                [r[key] for r in result["rows"][source]],
                0.27,
                color=colour,
                label=source,
            )
        ax.set_xticks(x, list(TERCILES))
        ax.set_title(title)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"{result['tracker']}: tracker vs perception-error model vs oracle (held-out)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
