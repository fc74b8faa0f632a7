"""`jitgym track ablation` on a tiny synthetic set: results, docs section, checkpoint reuse."""

import json
import math

import pytest
import torch

from jitgym.cli import main
from jitgym.tracking.ablation import (
    MARK_END,
    MARK_START,
    all_rows,
    resolve_rows,
    row_slug,
    run_ablation,
    select_sequences,
)
from jitgym.tracking.data.synthetic import DatasetSpec, make_dataset


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    for split in ("train", "test"):
        make_dataset(
            DatasetSpec(out=root, split=split, sequences=1, frames=10, seed=9),
            workers=1,
            progress=False,
        )
    return root


def test_rows_are_shared_between_the_tables():
    assert all_rows() == ["baseline", "+MIDT", "+MIDT+SQR", "+MIDT+SQR+MAR", "+DTS"]
    assert resolve_rows(["+SQR", "+MAR", "baseline", "+MIDT+SQR"]) == [
        "+MIDT+SQR",
        "+MIDT+SQR+MAR",
        "baseline",
    ]
    assert row_slug("+MIDT+SQR+MAR") == "midt-sqr-mar"
    with pytest.raises(ValueError, match="unknown ablation row"):
        resolve_rows(["+XYZ"])


def test_tiny_ablation_writes_results_docs_and_reuses_checkpoints(tiny_data, tmp_path, capsys):
    torch.set_num_threads(1)
    docs = tmp_path / "tracker.md"
    docs.write_text(f"# Tracker\n\nbefore\n\n{MARK_START}\nold table\n{MARK_END}\n\nafter\n")
    out = tmp_path / "ablation"
    kwargs = dict(
        data_root=tiny_data,
        test=tiny_data / "test",
        steps=2,
        workers=1,
        threads=1,
        out=out,
        docs=docs,
        rows=["baseline", "+DTS"],
        progress=False,
    )
    summary = run_ablation(**kwargs)
    saved = json.loads((out / "results.json").read_text())
    assert saved == summary
    assert list(saved["rows"]) == ["baseline", "+DTS"]
    assert saved["sequences"] == ["jit-test-000"] and saved["frames"] == 10
    for row in saved["rows"].values():
        assert row["trained"] and math.isfinite(row["mota"])
        assert row["ids"] >= 0 and row["gt_boxes"] > 0
    assert saved["tables"]["table1"] == [["baseline", "baseline"]]
    assert saved["tables"]["table2"] == [["baseline", "baseline"], ["+DTS", "+DTS"]]

    text = docs.read_text()
    assert text.startswith("# Tracker\n\nbefore\n\n" + MARK_START)
    assert text.endswith(MARK_END + "\n\nafter\n")
    assert "old table" not in text and text.count(MARK_START) == 1
    assert "| row | HOTA | MOTA | IDF1 | IDs | IDs/1k boxes high shake | recall |" in text
    assert "| +DTS |" in text and "2 stage-2 steps" in text and "(1 sequence, 10 frames)" in text

    ckpts = {name: out / row_slug(name) / "last.pt" for name in saved["rows"]}
    mtimes = {name: p.stat().st_mtime_ns for name, p in ckpts.items()}
    # Second run through the CLI: same budget, so the checkpoints are reused, not retrained.
    code = main(
        [
            "track", "ablation", "--data-root", str(tiny_data), "--test", str(tiny_data / "test"),
            "--steps", "2", "--workers", "1", "--threads", "1", "--out", str(out),
            "--docs", str(docs), "--rows", "baseline,+DTS", "--sequences", "1",
            "--no-progress", "--json",
        ]
    )  # fmt: skip
    assert code == 0
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert not any(row["trained"] for row in again["rows"].values())
    assert {name: p.stat().st_mtime_ns for name, p in ckpts.items()} == mtimes
    for name, row in again["rows"].items():
        assert row["mota"] == pytest.approx(saved["rows"][name]["mota"])
    assert docs.read_text().count(MARK_START) == 1

    # A shared runtime: every row is scored with the thresholds stored in one checkpoint.
    from jitgym.tracking.model.checkpoint import load_checkpoint, save_checkpoint
    from jitgym.tracking.model.config import RuntimeConfig

    tuned = load_checkpoint(ckpts["baseline"])
    tuned.model.config = tuned.model.config.replace(
        runtime=RuntimeConfig(birth_score=0.001, death_score=0.0005, output_score=0.001)
    )
    save_checkpoint(tmp_path / "tuned.pt", tuned.model)
    shared = run_ablation(**{**kwargs, "runtime_from": tmp_path / "tuned.pt", "docs": None})
    assert shared["runtime"]["birth_score"] == 0.001
    assert "--runtime-from" in shared["command"]
    # An untrained model scores near its 0.01 prior: only the shared low thresholds report boxes.
    assert any(shared["rows"][n]["mota"] != pytest.approx(saved["rows"][n]["mota"]) for n in ckpts)

    # Per-row tuning: each row's birth score is the grid's best by MOTA + IDF1 on validation.
    tuned_run = run_ablation(
        **{**kwargs, "runtime_from": tmp_path / "tuned.pt", "docs": docs},
        tune_val=tiny_data / "test",
        tune_births=(0.001, 0.9),
        tune_sequences=1,
    )
    assert (
        "--tune-val" in tuned_run["command"] and "--tune-births 0.001,0.9" in tuned_run["command"]
    )
    for row in tuned_run["rows"].values():
        grid = row["tuning"]["grid"]
        assert [g["birth_score"] for g in grid] == [0.001, 0.9]
        best = max(grid, key=lambda g: g["mota"] + g["idf1"])
        assert row["birth_score"] == row["tuning"]["birth_score"] == best["birth_score"]
    assert "except the birth score, chosen per row from [0.001, 0.9]" in docs.read_text()
    assert f"the one stored in `{tmp_path / 'tuned.pt'}` for every row" in docs.read_text()
    with pytest.raises(ValueError, match="tune_births"):
        run_ablation(**kwargs, tune_val=tiny_data / "test", tune_births=(1.5,))
    with pytest.raises(FileNotFoundError, match="--tune-val"):
        run_ablation(**kwargs, tune_val=tmp_path / "missing")


def test_docs_without_markers_get_the_section_appended(tmp_path):
    from jitgym.tracking.ablation import write_docs

    docs = tmp_path / "t.md"
    docs.write_text("# Title\n\ntext\n")
    write_docs(docs, f"{MARK_START}\nX\n{MARK_END}")
    assert docs.read_text() == f"# Title\n\ntext\n\n{MARK_START}\nX\n{MARK_END}\n"


def test_sequence_selection(tiny_data):
    test = tiny_data / "test"
    assert select_sequences(test, None) == ["jit-test-000"]
    assert select_sequences(test, "1") == ["jit-test-000"]
    assert select_sequences(test, "jit-test-000") == ["jit-test-000"]
    with pytest.raises(ValueError, match="holds 1 sequences"):
        select_sequences(test, 3)
    with pytest.raises(ValueError, match="not in"):
        select_sequences(test, "nope")
