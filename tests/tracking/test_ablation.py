"""`jitgym track ablation` on a tiny synthetic set: results, tables, docs section, reuse."""

import json
import math

import numpy as np
import pytest
import torch

from jitgym.cli import main
from jitgym.tracking.ablation import (
    MARK_END,
    MARK_START,
    all_rows,
    compare_with_baseline,
    format_tables,
    resolve_rows,
    row_slug,
    run_ablation,
    select_sequences,
)
from jitgym.tracking.data.motchallenge import write_motchallenge_sequence
from jitgym.tracking.data.synthetic import DatasetSpec, make_dataset
from jitgym.tracking.evaluation import evaluate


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
    tables = (out / "tables.md").read_text()
    assert summary["tables_md"] == str(out / "tables.md")
    assert tables.startswith(MARK_START) and tables.endswith(MARK_END + "\n")
    assert tables.rstrip("\n") in text  # the run folder's tables are the ones put into docs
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
    from jitgym.tracking.model.config import MotrRuleConfig

    tuned = load_checkpoint(ckpts["baseline"])
    tuned.model.config = tuned.model.config.replace(
        runtime=MotrRuleConfig(birth_score=0.001, death_score=0.0005, output_score=0.001)
    )
    save_checkpoint(tmp_path / "tuned.pt", tuned.model)
    before = docs.read_text()
    shared = run_ablation(**{**kwargs, "runtime_from": tmp_path / "tuned.pt", "docs": None})
    assert docs.read_text() == before  # without docs only the run folder is written
    assert "--runtime-from" in (out / "tables.md").read_text()
    assert shared["docs"] is None and shared["runtime"]["birth_score"] == 0.001
    assert "--runtime-from" in shared["command"]
    # An untrained model scores near its 0.01 prior: only the shared low thresholds report boxes.
    assert any(shared["rows"][n]["mota"] != pytest.approx(saved["rows"][n]["mota"]) for n in ckpts)

    # Changes on top of the shared run time: applied to every row, named in the command.
    changed = run_ablation(
        **{**kwargs, "runtime_from": tmp_path / "tuned.pt", "docs": None},
        runtime_changes={"birth_score": 0.002, "miss_tolerance": 3},
    )
    assert (
        changed["runtime"]["birth_score"] == 0.002 and changed["runtime"]["death_score"] == 0.0005
    )
    assert changed["runtime_changes"] == {"birth_score": 0.002, "miss_tolerance": 3}
    assert '--runtime \'{"birth_score": 0.002, "miss_tolerance": 3}\'' in changed["command"]
    assert all(r["birth_score"] == 0.002 for r in changed["rows"].values())
    assert "with `birth_score` = 0.002" in format_tables(changed)
    with pytest.raises(ValueError, match=r"unknown RuntimeConfig fields \['birth'\]"):
        run_ablation(**kwargs, runtime_changes={"birth": 0.5})
    with pytest.raises(ValueError, match=r"death_score=2.5 is outside"):
        run_ablation(**kwargs, runtime_changes={"death_score": 2.5})
    # A field of the other rule is refused by the rule's name.
    with pytest.raises(ValueError, match=r"unknown MotrRuleConfig fields \['match_appearance'\]"):
        run_ablation(**kwargs, runtime_changes={"match_appearance": 0.5})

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


def test_rows_against_the_baseline_carry_bootstrap_intervals(tmp_path, make_sequence):
    from test_mot_evaluation import noisy_tracker_output, write_gt_as_results

    rng = np.random.default_rng(2)
    gt = tmp_path / "gt"
    names = []
    for k in range(3):
        seq = make_sequence(f"s{k}", length=30, num_objects=3)
        write_motchallenge_sequence(seq, gt / seq.name)
        noisy_tracker_output(seq, rng, tmp_path / "baseline" / "pred" / f"{seq.name}.txt")
        write_gt_as_results(seq, tmp_path / "dts" / "pred" / f"{seq.name}.txt")
        names.append(seq.name)
    rows = {}
    for name, slug in (("baseline", "baseline"), ("+DTS", "dts")):
        pred = tmp_path / slug / "pred"
        res = evaluate(gt, pred)
        high = res.jitter.bins[2]
        rows[name] = {
            "hota": res.combined.hota, "mota": res.combined.mota, "idf1": res.combined.idf1,
            "ids": res.combined.id_switches, "recall": res.combined.recall,
            "precision": res.combined.precision, "birth_score": 0.6,
            "ids_per_1k_high_shake": high.id_switches_per_1000_gt,
            "high_shake_edge": res.jitter.edges[1], "shake_measure": res.jitter.measure,
            "pred": str(pred),
        }  # fmt: skip
    one = {k: dict(v) for k, v in rows.items()}
    compare_with_baseline(one, gt, names[:1], resamples=200)  # one sequence: nothing to draw
    assert not any("vs_baseline" in r for r in one.values())

    compare_with_baseline(rows, gt, names, resamples=200)
    assert "vs_baseline" not in rows["baseline"]
    mota = rows["+DTS"]["vs_baseline"]["mota"]
    assert mota["difference"] == pytest.approx(100.0 - rows["baseline"]["mota"])
    assert 0 < mota["low"] <= mota["difference"] <= mota["high"] and mota["better"] == 1.0
    summary = {
        "rows": rows, "init_detector": None, "sequences": names, "steps": 2,
        "data_root": "data", "test": str(gt), "frames": 90, "command": "jitgym track ablation",
    }  # fmt: skip
    text = format_tables(summary)
    assert "| MOTA − baseline (95 %) | IDF1 − baseline (95 %) |" in text
    assert f"| {mota['difference']:+.2f} ({mota['low']:+.2f} … {mota['high']:+.2f}) |" in text
    assert "| 0.60 | — | — |" in text  # the baseline row
    assert "paired bootstrap over the 3 test sequences" in text


def test_the_command_writes_into_no_docs_file_unless_asked():
    import argparse

    from jitgym.tracking.ablation import add_ablation_command

    parser = argparse.ArgumentParser()
    add_ablation_command(parser.add_subparsers())
    assert parser.parse_args(["ablation"]).docs is None
    assert parser.parse_args(["ablation", "--docs", "docs/paper.md"]).docs == "docs/paper.md"
