"""Property test of the MOTChallenge text readers: whatever a file holds, they return rows or
raise only the documented exceptions (FileNotFoundError, ValueError), with no warning."""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jitgym.tracking.data.motchallenge import (
    read_mot_file,
    read_motchallenge_sequence,
    read_seqinfo,
    read_shake_file,
)
from jitgym.tracking.data.textrows import read_numeric_rows

DOCUMENTED = (FileNotFoundError, ValueError)
SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])

SPECIAL = [
    "", " ", "nan", "-nan", "inf", "-inf", "1e308", "1e400", "-1e400", "0x10", "1_0", "١٢",
    "\x00", "%", "%(name)s", "\ufeff1", "9" * 30, "-9" * 20, "2e19", "-2e19", "9.5", "1.", ".5",
    "+3", "1e-400", "  7  ", "\t2",
]  # fmt: skip
token = st.one_of(
    st.integers(-(10**25), 10**25).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(SPECIAL),
    st.text(max_size=4),
)
small = st.integers(-2, 12).map(str)
# A valid row (frame, id, x, y, w, h, conf, class, visibility) with one column replaced, so
# that each value check is reached; mostly small numbers; or anything.
valid = st.tuples(
    st.integers(1, 4), st.integers(0, 3), st.integers(0, 99), st.integers(0, 99),
    st.integers(0, 9), st.integers(0, 9), st.integers(0, 1), st.integers(1, 2),
    st.sampled_from(["1", "0.5"]),
).map(lambda values: [str(v) for v in values])  # fmt: skip
cut = st.one_of(st.just(11), st.just(11), st.integers(3, 10))
perturbed = st.tuples(valid, st.integers(0, 8), token, cut).map(
    lambda t: (t[0][: t[1]] + [t[2]] + t[0][t[1] + 1 :])[: t[3]]
)
row = st.one_of(
    perturbed,
    perturbed,
    st.lists(st.one_of(small, small, small, token), min_size=6, max_size=11),
    st.lists(token, max_size=12),
).map(",".join)
text_file = st.tuples(
    st.lists(row, max_size=3), st.sampled_from(["\n", "\r\n", "\r"]), st.booleans()
).map(lambda t: t[1].join(t[0]) + (t[1] if t[2] else ""))
content = st.one_of(
    text_file.map(lambda s: s.encode("utf-8")),
    st.binary(max_size=200),
    st.sampled_from([b"", b"\xff\xfe", b"\xef\xbb\xbf", b"1,2,3,4,5,6,7,8\n\x80"]),
)


def _call(function, *args, **kwargs):
    """Run a reader; a documented exception is an answer, anything else fails the test."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            return function(*args, **kwargs)
        except DOCUMENTED:
            return None


rows_file = st.one_of(
    st.lists(perturbed.map(",".join), min_size=1, max_size=2).map(lambda r: "\n".join(r) + "\n"),
    text_file,
).map(lambda s: s.encode("utf-8"))


@settings(SETTINGS, max_examples=300)
@given(data=st.one_of(rows_file, rows_file, content))
def test_mot_file_reader_raises_only_documented_errors(data):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "rows.txt"
        path.write_bytes(data)
        for kind in ("gt", "result", "det"):
            rows = _call(read_mot_file, path, kind)
            if rows is not None:
                assert rows.box_xywh.shape == (len(rows), 4)
                assert (rows.frame >= 1).all() and np.isfinite(rows.box_xywh).all()


@SETTINGS
@given(data=content, length=st.integers(-3, 40))
def test_shake_reader_raises_only_documented_errors(data, length):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "shake.txt"
        path.write_bytes(data)
        result = _call(read_shake_file, path, length)
        if result is not None:
            assert result[0].shape == result[1].shape == (length,)


@SETTINGS
@given(data=content, min_columns=st.integers(-1, 4), columns=st.integers(-1, 6))
def test_numeric_rows_raise_only_documented_errors(data, min_columns, columns):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "rows.txt"
        path.write_bytes(data)
        _call(read_numeric_rows, path, min_columns=min_columns, columns=columns, format_hint="x")


KEYS = ["name", "imDir", "frameRate", "seqLength", "imWidth", "imHeight", "imExt"]
entry = st.tuples(st.sampled_from([*KEYS, "other", "[Sequence]", ""]), token).map(
    lambda kv: kv[0] if kv[0].startswith("[") else f"{kv[0]}={kv[1]}"
)
seqinfo = st.one_of(
    st.lists(entry, max_size=10).map(lambda lines: "\n".join(["[Sequence]", *lines]).encode()),
    content,
)


@SETTINGS
@given(info=seqinfo, gt=content, shake=st.one_of(st.none(), content))
def test_sequence_reader_raises_only_documented_errors(info, gt, shake):
    with tempfile.TemporaryDirectory() as folder:
        seq = Path(folder) / "seq"
        (seq / "gt").mkdir(parents=True)
        (seq / "seqinfo.ini").write_bytes(info)
        (seq / "gt" / "gt.txt").write_bytes(gt)
        if shake is not None:
            (seq / "shake.txt").write_bytes(shake)
        _call(read_seqinfo, seq / "seqinfo.ini")
        _call(read_motchallenge_sequence, seq, require_images=False)


def test_valid_seqinfo_with_every_key_reads():
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "seqinfo.ini"
        path.write_text(
            "[Sequence]\nname=a%b\nimDir=img1\nframeRate=10\nseqLength=5\nimWidth=8\n"
            "imHeight=4\nimExt=.jpg\n"
        )
        info = read_seqinfo(path)
        assert info.name == "a%b" and info.length == 5
