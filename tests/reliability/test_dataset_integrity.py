"""`jitgym dataset make`, `track eval` and `benchmark follow` never corrupt or mix outputs.

Each test is one defect of issue 40, item 1 (data sets corrupted without a word), plus the
fault-injection acceptance: a `dataset make` killed with SIGKILL at random points and re-run
with --resume gives the bytes of an uninterrupted run.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import time
from pathlib import Path

import cv2
import pytest

from jitgym.tracking.data.synthetic import DatasetSpec, make_dataset

from .conftest import start_cli, tree

SMALL = ["--split", "test", "--sequences", "2", "--frames", "8", "--seed", "4"]


def _spec(out: Path, **changes) -> DatasetSpec:
    fields = {"out": out, "split": "test", "sequences": 2, "frames": 8, "seed": 4}
    fields.update(changes)
    return DatasetSpec(**fields)


def _wait_for(predicate, timeout: float = 60.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def test_dataset_make_into_a_non_empty_split_is_refused(tmp_path, cli):
    make_dataset(_spec(tmp_path), workers=1, progress=False)
    before = tree(tmp_path)
    code, err = cli(["dataset", "make", "--out", str(tmp_path), *SMALL[:-1], "5"])
    assert code == 2 and len(err) == 1, err
    assert "is not empty" in err[0] and "--overwrite" in err[0] and "--resume" in err[0]
    assert tree(tmp_path) == before  # nothing replaced


def test_dataset_make_overwrite_leaves_no_stale_frames_or_sequences(tmp_path, cli):
    make_dataset(_spec(tmp_path), workers=1, progress=False)
    args = ["--split", "test", "--sequences", "1", "--frames", "4", "--seed", "9"]
    code, err = cli(["dataset", "make", "--out", str(tmp_path), *args, "--overwrite"])
    assert code == 0, err
    split = tmp_path / "test"
    assert sorted(p.name for p in split.iterdir()) == ["dataset.json", "jit-test-000"]
    assert sorted(p.name for p in (split / "jit-test-000" / "img1").iterdir()) == [
        f"{t:06d}.jpg" for t in range(1, 5)
    ]
    fresh = tmp_path / "fresh"
    make_dataset(_spec(fresh, sequences=1, frames=4, seed=9), workers=1, progress=False)
    assert tree(split) == tree(fresh / "test")


def test_dataset_make_refuses_a_folder_another_run_is_writing(tmp_path, cli):
    split = tmp_path / "test"
    writer = start_cli(
        ["dataset", "make", "--out", str(tmp_path), "--split", "test", "--sequences", "1",
         "--frames", "400", "--workers", "1"]
    )  # fmt: skip
    try:
        _wait_for(lambda: split.is_dir() and any(split.iterdir()), what="the first writer")
        code, err = cli(["dataset", "make", "--out", str(tmp_path), *SMALL])
        assert writer.poll() is None, "the first writer ended too early for the test"
        assert code == 2 and len(err) == 1, err
        assert f"in use by pid {writer.pid}" in err[0] and "dataset make" in err[0]
    finally:
        writer.kill()
        writer.wait()


def test_a_stale_lock_of_a_killed_writer_is_taken_over(tmp_path):
    split = tmp_path / "test"
    split.mkdir()
    dead = start_cli(["--help"])
    dead.wait()
    (split / ".jitgym.lock").write_text(
        json.dumps({"pid": dead.pid, "host": os.uname().nodename, "command": "jitgym x"})
    )
    make_dataset(_spec(tmp_path), workers=1, progress=False)
    assert not (split / ".jitgym.lock").exists()
    assert (split / "jit-test-001" / "seqinfo.ini").is_file()


def test_a_failed_image_write_raises_naming_the_file(tmp_path, monkeypatch):
    real = cv2.imwrite

    def full_disk(path, image, params=()):
        return False if path.endswith("000003.jpg") else real(path, image, params)

    monkeypatch.setattr(cv2, "imwrite", full_disk)
    with pytest.raises(OSError, match=r"000003\.jpg"):
        make_dataset(_spec(tmp_path, sequences=1), workers=1, progress=False)
    split = tmp_path / "test"
    # No sequence folder (complete or partial) and no seqinfo.ini anywhere.
    assert [p.name for p in split.iterdir()] == ["dataset.json"]


def test_track_eval_refuses_unfinished_and_missing_sequences(tmp_path, cli):
    make_dataset(_spec(tmp_path, sequences=1), workers=1, progress=False)
    split = tmp_path / "test"
    pred = tmp_path / "pred"
    pred.mkdir()
    (pred / "jit-test-000.txt").write_text("")
    assert cli(["track", "eval", "--gt", str(split), "--pred", str(pred)])[0] == 0
    # What killed writers leave: a sequence whose images were written but not its gt.txt,
    # and (this project's writers) a partial folder; and a sequence the manifest lists.
    (split / "half" / "img1").mkdir(parents=True)
    (split / ".jit-test-001.partial" / "img1").mkdir(parents=True)
    code, err = cli(["track", "eval", "--gt", str(split), "--pred", str(pred)])
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("jitgym track eval: error: split")
    assert "half: incomplete (no seqinfo.ini or gt/gt.txt)" in err[0]
    assert "jit-test-001: unfinished" in err[0]
    code, err = cli(["track", "eval", "--gt", str(split), "--pred", str(pred),
                     "--sequences", "jit-test-000"])  # fmt: skip
    assert code == 0, err  # the complete sequence asked for by name still scores
    for folder in ("half", ".jit-test-001.partial"):
        shutil.rmtree(split / folder)
    manifest = json.loads((split / "dataset.json").read_text())
    manifest["sequence_names"].append("jit-test-002")
    (split / "dataset.json").write_text(json.dumps(manifest))
    code, err = cli(["track", "eval", "--gt", str(split), "--pred", str(pred)])
    assert code == 2 and "jit-test-002: missing (listed in dataset.json)" in err[0], err


def test_benchmark_follow_into_another_runs_out_is_refused(tmp_path, cli):
    out = tmp_path / "bench"
    out.mkdir()
    (out / "episodes.csv").write_text("policy\nplanner\n")
    (out / "video_other.mp4").write_bytes(b"x")
    run = ["benchmark", "follow", "--policies", "pursuit", "--scenarios", "straight",
           "--episodes", "1", "--max-episode-steps", "3", "--workers", "1", "--no-videos",
           "--no-progress", "--out", str(out)]  # fmt: skip
    code, err = cli(run)
    assert code == 2 and len(err) == 1 and "is not empty" in err[0] and "--overwrite" in err[0]
    assert (out / "episodes.csv").read_text() == "policy\nplanner\n"
    code, err = cli([*run, "--overwrite"])
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == [
        "episodes.csv",
        "success_rates.png",
        "summary.csv",
    ]
    assert "pursuit" in (out / "episodes.csv").read_text()


def _children(pid: int) -> set[int]:
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rpartition(")")[2].split()[1]) == pid:
                found.add(int(entry.name))
    return found


def _ended(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rpartition(")")[2].split()[0] in ("Z", "X")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stopped_dataset_make_ends_its_pool_workers(tmp_path, sig):
    # A test run started in the background of a shell without job control inherits SIGINT
    # ignored, and so would the CLI: give it the default disposition, as a terminal does.
    run = start_cli(
        ["dataset", "make", "--out", str(tmp_path), "--split", "test", "--sequences", "4",
         "--frames", "400", "--workers", "2"],
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        _wait_for(lambda: len(_children(run.pid)) >= 2, what="two pool workers")
        _wait_for(lambda: any((tmp_path / "test").rglob("*.jpg")), what="frames")
        workers = _children(run.pid)
        run.send_signal(sig)
        run.wait(timeout=30)
        _wait_for(lambda: all(_ended(w) for w in workers), timeout=5, what="the workers to end")
    finally:
        run.kill()
        run.wait()
    assert run.returncode == (143 if sig == signal.SIGTERM else 130)
    assert not (tmp_path / "test" / ".jitgym.lock").exists()


def test_a_killed_dataset_make_resumes_to_identical_bytes(tmp_path):
    """Fault injection: SIGKILL after a random number of written files (several seeds, one of
    them with two workers), then --resume: byte-identical to an uninterrupted run."""
    reference = tmp_path / "reference"
    make_dataset(_spec(reference), workers=1, progress=False)
    expected = tree(reference / "test")
    files = len(expected)
    interrupted = 0
    # A run can finish before the kill lands (the target count is near the end and the machine
    # is fast): such seeds still check the resume, and more seeds run until three were killed.
    for seed in range(12):
        if interrupted >= 3 and seed >= 4:
            break
        workers = 2 if seed % 4 == 3 else 1
        out = tmp_path / f"killed-{seed}"
        split = out / "test"
        target = random.Random(seed).randint(1, files - 1)
        run = start_cli(["dataset", "make", "--out", str(out), *SMALL, "--workers", str(workers)])

        def written(split=split, run=run, target=target) -> bool:
            done = run.poll() is not None
            return done or (split.is_dir() and sum(1 for _ in split.rglob("*.*")) >= target)

        _wait_for(written, what="files to be written")
        run.kill()
        run.wait()
        interrupted += run.returncode == -signal.SIGKILL
        resumed = make_dataset(_spec(out), workers=workers, progress=False, resume=True)
        assert [s["name"] for s in resumed] == ["jit-test-000", "jit-test-001"]
        assert tree(split) == expected, f"seed {seed}: killed after {target} files"
    assert interrupted >= 3
