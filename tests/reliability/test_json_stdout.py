"""``--json`` output as a script reads it: run in a fresh process, every line of stdout that
starts with ``{`` is one whole JSON object, and the commands that print only JSON print nothing
else (no PyBullet banner, no progress bar on stdout)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

COMMANDS = {
    "bench env": (["bench", "env", "--perception", "oracle", "--runs", "1", "--steps", "5",
                   "--json"], True),
    "benchmark follow": (["benchmark", "follow", "--policies", "pursuit", "--scenarios",
                          "straight", "--episodes", "1", "--max-episode-steps", "5", "--workers",
                          "1", "--no-videos", "--json", "--out", "{tmp}/bf"], False),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_json_lines_parse_and_json_only_commands_print_nothing_else(name, tmp_path):
    args, json_only = COMMANDS[name]
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    done = subprocess.run(
        [sys.executable, "-m", "jitgym.cli", *args],
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    lines = [line for line in done.stdout.splitlines() if line.strip()]
    objects = [json.loads(line) for line in lines if line.startswith("{")]
    assert len(objects) == 1, done.stdout
    assert isinstance(objects[0], dict)
    if json_only:
        assert len(lines) == 1, done.stdout
    assert "argv[0]" not in done.stdout and "pybullet build time" not in done.stdout
