"""Config presets, validation and serialisation."""

from __future__ import annotations

import dataclasses
import math

import pytest

from jitgym.tracking.model.config import (
    DenoisingConfig,
    LossConfig,
    ModelConfig,
    MotrRuleConfig,
    TrackerConfig,
    ablation_rows,
    denoising_rows,
    jittrack,
    motr_baseline,
    preset,
)
from jitgym.tracking.model.model import JitTrackModel


def switches(cfg: TrackerConfig) -> tuple[bool, bool, str, bool]:
    return (cfg.sqr, cfg.mar, cfg.denoising, cfg.drift_loss)


def test_presets_set_the_intended_switches() -> None:
    assert switches(motr_baseline()) == (False, False, "none", False)
    assert switches(jittrack()) == (True, True, "motion", True)
    assert preset("jittrack") == jittrack()
    assert preset("motr-baseline") == motr_baseline()
    # Paper defaults of the motion-inspired denoising.
    assert jittrack().dn.epsilon == 0.1
    assert math.isclose(jittrack().dn.roll_max_rad, math.pi / 30)


def test_ablation_rows_add_one_component_each() -> None:
    rows = ablation_rows()
    assert list(rows) == ["baseline", "+MIDT", "+MIDT+SQR", "+MIDT+SQR+MAR", "JitTrack (+drift)"]
    assert [switches(c) for c in rows.values()] == [
        (False, False, "none", False),
        (False, False, "motion", False),
        (True, False, "motion", False),
        (True, True, "motion", False),
        (True, True, "motion", True),
    ]
    assert rows["JitTrack (+drift)"] == jittrack()
    dn = denoising_rows()
    assert [c.denoising for c in dn.values()] == ["none", "gaussian", "motion"]
    # Every row shares the model sizes, so the comparison is like with like.
    assert len({c.model for c in rows.values()} | {c.model for c in dn.values()}) == 1


@pytest.mark.parametrize(
    ("factory", "match"),
    [
        (lambda: ModelConfig(d_model=100, num_heads=8), "divisible by num_heads"),
        (lambda: ModelConfig(image_width=250), "multiple of 16"),
        (lambda: ModelConfig(num_det_queries=0), "num_det_queries"),
        (lambda: TrackerConfig(denoising="random"), "not one of none, gaussian, motion"),
        (lambda: TrackerConfig(sqr_dilution=1.5), r"sqr_dilution=1.5 .*\[0.0, 1.0\]"),
        (lambda: MotrRuleConfig(birth_score=0.5, death_score=0.6), "must not exceed"),
        (lambda: MotrRuleConfig(miss_tolerance=0), "miss_tolerance"),
        (lambda: DenoisingConfig(epsilon=-0.1), "epsilon"),
        (lambda: ModelConfig(backbone_blocks=(1, 1)), r"backbone_blocks=\(1, 1\) must hold 3"),
        (lambda: ModelConfig(backbone_blocks=(1, -1, 1)), r"backbone_blocks\[1\]"),
        (lambda: LossConfig(free_det_weight=-1.0), "free_det_weight"),
    ],
)
def test_invalid_values_raise_clear_errors(factory, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        factory()


def test_config_round_trips_through_a_plain_dict() -> None:
    cfg = jittrack(ModelConfig(d_model=64, backbone_channels=(8, 16, 32)))
    plain = cfg.to_dict()
    assert plain["model"]["backbone_channels"] == [8, 16, 32]
    assert TrackerConfig.from_dict(plain) == cfg
    with pytest.raises(ValueError, match="unknown TrackerConfig keys"):
        TrackerConfig.from_dict({**plain, "warp_drive": True})
    with pytest.raises(ValueError, match="unknown model keys"):
        TrackerConfig.from_dict({**plain, "model": {**plain["model"], "layers": 9}})


def test_configs_are_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        jittrack().sqr = False  # type: ignore[misc]
    with pytest.raises(ValueError, match="unknown tracker preset"):
        preset("bytetrack")


def test_configs_stored_before_a_field_existed_load_with_the_value_they_were_trained_under() -> (
    None
):
    plain = jittrack().to_dict()
    del plain["model"]["backbone_blocks"], plain["loss"]["free_det_weight"]
    old = TrackerConfig.from_dict(plain)
    assert old.model.backbone_blocks == (1, 1, 1) and old.loss.free_det_weight == 0.0
    assert jittrack().model.backbone_blocks == (2, 3, 1)
    assert jittrack().loss.free_det_weight == 1.0
    # The residual blocks exist as configured (the stride-2 stage has none).
    for blocks in ((1, 1, 1), (2, 3, 0)):
        bb = JitTrackModel(jittrack(ModelConfig(backbone_blocks=blocks))).backbone
        assert (len(bb.stage4) - 1, len(bb.stage8) - 1, len(bb.stage16) - 1) == blocks
