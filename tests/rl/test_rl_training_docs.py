"""The examples of docs/rl.md's "Train your own policy" section run as written, in order."""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[2] / "docs" / "rl.md"
SECTION = "## Train your own policy"


def _examples() -> list[str]:
    text = DOC.read_text(encoding="utf-8")
    start = text.index(SECTION)
    end = text.find("\n## ", start + len(SECTION))
    return re.findall(r"```python\n(.*?)```", text[start:end], flags=re.S)


def test_the_training_examples_run(tmp_path, monkeypatch):
    examples = _examples()
    assert len(examples) == 4
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for code in examples:
        exec(compile(code, str(DOC), "exec"), namespace)  # noqa: S102  (the docs' own code)
    assert (tmp_path / "my_ppo.zip").is_file() and (tmp_path / "my_lstm.zip").is_file()
    assert namespace["model"].num_timesteps >= 256
    assert set(namespace["rates"]) == {"planner", "my_ppo.zip", "my_lstm.zip"}
    assert namespace["log_std"].grad is not None  # the hand-written loop updated its policy
