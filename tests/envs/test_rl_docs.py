"""The examples of docs/rl.md's "Train your own policy" and "The env for RL" sections run as
written, in order."""

from __future__ import annotations

import re
from pathlib import Path

from jitgym.sim import scenarios

DOC = Path(__file__).resolve().parents[2] / "docs" / "rl.md"


def _examples(heading: str) -> list[str]:
    text = DOC.read_text(encoding="utf-8")
    start = text.index(heading)
    end = text.find("\n## ", start + len(heading))
    section = text[start : None if end < 0 else end]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_the_training_examples_run(tmp_path, monkeypatch):
    examples = _examples("## Train your own policy")
    assert len(examples) == 4
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for code in examples:
        exec(compile(code, str(DOC), "exec"), namespace)  # noqa: S102  (the docs' own code)
    assert (tmp_path / "my_ppo.zip").is_file() and (tmp_path / "my_lstm.zip").is_file()
    assert namespace["model"].num_timesteps >= 256
    assert set(namespace["rates"]) == {"planner", "my_ppo.zip", "my_lstm.zip"}
    assert namespace["log_std"].grad is not None  # the hand-written loop updated its policy


def test_the_env_for_rl_examples_run(tmp_path, monkeypatch):
    examples = _examples("## The env for RL")
    assert len(examples) == 5
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(scenarios, "_FACTORIES", dict(scenarios._FACTORIES))  # registered here
    namespace: dict = {}
    for code in examples:
        exec(compile(code, str(DOC), "exec"), namespace)  # noqa: S102  (the docs' own code)
    assert (tmp_path / "videos" / "follow-episode-0.mp4").is_file()
    assert namespace["summary"]["episode_steps"] >= 1
    assert namespace["infos"]["domain_randomization"]["mass_scale"].shape == (4,)
