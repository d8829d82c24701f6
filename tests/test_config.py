"""Configuration: defaults, partial sections, and errors that name the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from dmadrive.config import Config, load_config
from dmadrive.errors import UserError
from dmadrive.model import Mode


def test_defaults_are_the_bench_of_model_md() -> None:
    cfg = Config()
    assert cfg.bench.link_length_m == 0.34
    assert cfg.actuator.sun.reduction == 297
    assert cfg.actuator.ring.reduction == 688
    assert cfg.target.k_h_n_per_m == 10_000
    assert cfg.backend.kind == "sim"
    assert cfg.experiment.mode is Mode.DMA


def test_partial_section_keeps_other_defaults(tmp_path: Path) -> None:
    f = tmp_path / "bench.toml"
    f.write_text("[actuator.sun]\nreduction = 300\n")
    cfg = load_config(f)
    assert cfg.actuator.sun.reduction == 300
    assert cfg.actuator.sun.inertia_kgm2 == pytest.approx(1.85e-5)


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ("[bench]\nlink_length_m = -0.3\n", "bench.link_length_m: must be > 0, got -0.3"),
        ("[experiment]\ngamma = 1.5\n", "experiment.gamma: must be <= 1, got 1.5"),
        ("[experiment]\nspeedd = 1\n", "experiment.speedd: unknown field"),
        ("[actuator.ring]\nnode_id = 1\n", "must differ"),
        ("[bench\n", "not valid TOML"),
    ],
)
def test_invalid_file_names_the_field(tmp_path: Path, toml: str, message: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(toml)
    with pytest.raises(UserError) as info:
        load_config(f)
    assert message in str(info.value)


def test_missing_file_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="not found"):
        load_config(tmp_path / "nope.toml")
