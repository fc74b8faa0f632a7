"""Comma-separated numeric annotation rows with line-numbered errors.

Every annotation format read here (MOTChallenge, VisDrone, UAVDT, the shake file) is a text
file of comma-separated numbers, one box or frame per line. This module owns parsing such files
so that every reader reports a malformed line the same way: ``<file>:<line>: expected <what>``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["MAX_WHOLE", "NumericRows", "format_number", "read_numeric_rows"]

MAX_WHOLE = 2.0**53
"""Largest magnitude of a whole-number column (frame, id, class): every whole number up to it
is exact in a float64."""


@dataclass(frozen=True, eq=False)
class NumericRows:
    """Numeric rows of one text file.

    Attributes:
        path: The file the rows came from (used in error messages).
        values: (K, C) float64, row k holds the first C columns of data line k; optional columns
            a line leaves out hold ``fill_value`` (see :func:`read_numeric_rows`).
        line_numbers: (K,) int64, the 1-based line number of each row in ``path``.
        format_hint: What a line should look like, e.g. ``"frame,id,x,y,w,h,conf,class,vis"``.
    """

    path: Path
    values: np.ndarray
    line_numbers: np.ndarray
    format_hint: str

    def __len__(self) -> int:
        return int(self.values.shape[0])

    def error(self, row: int, message: str) -> ValueError:
        """A ValueError naming the file, the line of ``row`` and the expected format."""
        line = int(self.line_numbers[row])
        return ValueError(f"{self.path}:{line}: {message} (expected rows '{self.format_hint}')")

    def column(self, index: int) -> np.ndarray:
        """(K,) float64 values of column ``index`` (0-based)."""
        return self.values[:, index]

    def integer_column(self, index: int, name: str, minimum: int | None = None) -> np.ndarray:
        """(K,) int64 values of column ``index``, checked to be whole numbers ≥ ``minimum``.

        Raises:
            ValueError: naming the file and line of the first row whose value is not a whole
                number or is below ``minimum``.
        """
        column = self.values[:, index]
        not_whole = np.flatnonzero(column != np.round(column))
        if not_whole.size:
            row = int(not_whole[0])
            raise self.error(row, f"{name} must be a whole number, got {column[row]:g}")
        # Beyond 2^53 a float no longer holds every whole number (and beyond 2^63 the cast to
        # int64 is undefined): such values are refused, not wrapped.
        too_large = np.flatnonzero(np.abs(column) > MAX_WHOLE)
        if too_large.size:
            row = int(too_large[0])
            raise self.error(row, f"{name} must be within ±2^53, got {column[row]:g}")
        as_int = column.astype(np.int64)
        if minimum is not None:
            too_small = np.flatnonzero(as_int < minimum)
            if too_small.size:
                row = int(too_small[0])
                raise self.error(row, f"{name} must be ≥ {minimum}, got {as_int[row]}")
        return as_int

    def check_unique_per_frame(
        self, frame: np.ndarray, track_id: np.ndarray, rows: np.ndarray | None = None
    ) -> None:
        """Raise a line-numbered ValueError if an identity repeats within one frame.

        Args:
            frame: (K,) int64 frame of every row.
            track_id: (K,) int64 identity of every row (≥ 0).
            rows: (R,) indices of the rows to check, or None for all.
        """
        index = np.arange(frame.shape[0]) if rows is None else np.asarray(rows, dtype=np.int64)
        if index.size == 0:
            return
        # Sorted by (frame, id), file order within ties; no combined key, so no overflow.
        order = np.lexsort((index, track_id[index], frame[index]))
        f, i = frame[index][order], track_id[index][order]
        repeated = np.flatnonzero((np.diff(f) == 0) & (np.diff(i) == 0))
        if repeated.size:
            first = int(index[order[repeated[0]]])
            second = int(index[order[repeated[0] + 1]])
            raise self.error(
                second,
                f"identity {int(track_id[second])} appears twice in frame {int(frame[second])} "
                f"(also on line {int(self.line_numbers[first])}); identities must be unique "
                "per frame",
            )

    def check_nonnegative(self, index: int, name: str) -> None:
        """Raise a line-numbered ValueError if column ``index`` holds a negative value."""
        negative = np.flatnonzero(self.values[:, index] < 0)
        if negative.size:
            row = int(negative[0])
            raise self.error(row, f"{name} must be ≥ 0, got {self.values[row, index]:g}")


def read_numeric_rows(
    path: Path,
    *,
    min_columns: int,
    columns: int,
    format_hint: str,
    fill_value: float = math.nan,
    header_prefix: str | None = None,
) -> NumericRows:
    """Parse a file of comma-separated numbers.

    Blank lines are skipped, spaces around values are allowed and a single trailing comma is
    tolerated. Columns beyond ``columns`` are ignored (several formats carry unused extras).

    Args:
        path: The text file.
        min_columns: Fewest columns a data line may have.
        columns: Columns kept in :attr:`NumericRows.values`; lines with fewer than ``columns``
            (but at least ``min_columns``) get ``fill_value`` in the missing ones.
        format_hint: What a line should look like, quoted in error messages.
        fill_value: Value of optional columns a line leaves out.
        header_prefix: If given, a first non-blank line that starts with this text
            (case-insensitive) is a header and skipped.

    Returns:
        The rows, in file order.

    Raises:
        FileNotFoundError: ``path`` does not exist (or is not a file).
        ValueError: the file is not UTF-8 text, or a line has too few columns or a value that
            is not a finite number; the message names the file, the line number, the expected
            format and the bad text. A UTF-8 byte-order mark is skipped.
    """
    if not path.is_file():
        raise FileNotFoundError(f"annotation file not found: {path}")
    if not 1 <= min_columns <= columns:
        raise ValueError(f"need 1 ≤ min_columns ≤ columns, got {min_columns} and {columns}")
    values: list[list[float]] = []
    line_numbers: list[int] = []
    seen_data_or_header = False
    try:
        content = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as error:
        raise ValueError(
            f"{path}: not UTF-8 text ({error.reason} at byte {error.start}); expected rows "
            f"'{format_hint}'"
        ) from None
    # Line ends as Python's text files read them (\n, \r\n, \r), so line numbers match.
    text_lines = content.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    for line_number, raw_line in enumerate(text_lines, start=1):
        text = raw_line.strip()
        if not text:
            continue
        if (
            not seen_data_or_header
            and header_prefix is not None
            and text.lower().startswith(header_prefix.lower())
        ):
            seen_data_or_header = True
            continue
        seen_data_or_header = True
        fields = [field.strip() for field in text.split(",")]
        if fields and fields[-1] == "":
            fields = fields[:-1]
        if len(fields) < min_columns:
            raise ValueError(
                f"{path}:{line_number}: expected at least {min_columns} comma-separated "
                f"values '{format_hint}', got {len(fields)}: {text!r}"
            )
        row: list[float] = []
        for position, field in enumerate(fields[:columns]):
            try:
                value = float(field)
            except ValueError:
                value = math.nan
            if not math.isfinite(value):
                raise ValueError(
                    f"{path}:{line_number}: column {position + 1} of '{format_hint}' must be "
                    f"a finite number, got {field!r} in {text!r}"
                )
            row.append(value)
        row.extend([fill_value] * (columns - len(row)))
        values.append(row)
        line_numbers.append(line_number)
    array = np.asarray(values, dtype=np.float64).reshape(len(values), columns)
    return NumericRows(
        path=path,
        values=array,
        line_numbers=np.asarray(line_numbers, dtype=np.int64),
        format_hint=format_hint,
    )


def format_number(value: float, decimals: int) -> str:
    """``value`` rounded to ``decimals`` places without trailing zeros (10.50 -> "10.5")."""
    text = f"{float(value):.{decimals}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text
