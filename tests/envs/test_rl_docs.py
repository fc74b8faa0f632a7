"""The examples of docs/rl.md's "The env for RL" section run as written, in order."""

from __future__ import annotations

import re
from pathlib import Path

from jitgym.sim import scenarios

DOC = Path(__file__).resolve().parents[2] / "docs" / "rl.md"
SECTION = "## The env for RL"


def _examples() -> list[str]:
    text = DOC.read_text(encoding="utf-8")
    start = text.index(SECTION)
    end = text.find("\n## ", start + len(SECTION))
    section = text[start : None if end < 0 else end]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_the_env_for_rl_examples_run(tmp_path, monkeypatch):
    examples = _examples()
    assert len(examples) == 5
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(scenarios, "_FACTORIES", dict(scenarios._FACTORIES))  # registered here
    namespace: dict = {}
    for code in examples:
        exec(compile(code, str(DOC), "exec"), namespace)  # noqa: S102  (the docs' own code)
    assert (tmp_path / "videos" / "follow-episode-0.mp4").is_file()
    assert namespace["summary"]["episode_steps"] >= 1
    assert namespace["infos"]["domain_randomization"]["mass_scale"].shape == (4,)
