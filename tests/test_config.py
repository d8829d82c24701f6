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


# ------------------------------------------------- issue 10 §0.4: files and numbers that crashed

from pydantic import BaseModel  # noqa: E402

from dmadrive.cli import main  # noqa: E402


def _write(tmp_path: Path, toml: str) -> Path:
    f = tmp_path / "bad.toml"
    f.write_text(toml)
    return f


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ("[prms]\ngain_n_per_count = nan\n", "prms.gain_n_per_count: must be a finite number, got nan"),
        ("[bench]\npayload_kg = inf\n", "bench.payload_kg: must be a finite number, got inf"),
        ("[sim.faults]\nfeedback_delay_s = inf\n", "sim.faults.feedback_delay_s: must be a finite number, got inf"),
        ("[bench]\ncontact_angle_rad = nan\n", "bench.contact_angle_rad: must be a finite number, got nan"),
        ("[bench]\ncontact_angle_rad = -0.7\n", "bench.contact_angle_rad: must be > bench.start_angle_rad"),
        ("[experiment]\nmin_link_angle_rad = -0.5\n", "bench.start_angle_rad: must be > experiment.min_link_angle_rad"),
        ("[sim.faults]\nbus_off_at_s = -inf\n", "sim.faults.bus_off_at_s: must be a finite number, got -inf"),
    ],
)
def test_non_finite_and_misplaced_numbers_name_their_field(tmp_path: Path, toml: str, message: str) -> None:
    with pytest.raises(UserError) as info:
        load_config(_write(tmp_path, toml))
    assert message in str(info.value)
    assert "\n" not in str(info.value)
    if "contact_angle_rad" in message:
        assert "start_angle_rad:" not in str(info.value)  # it blames the field that is wrong


def _float_fields(model: type[BaseModel], prefix: str = "") -> list[str]:
    """Every float field of the config tree, dotted (``sim.faults.bus_off_at_s``)."""
    out = []
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out += _float_fields(ann, f"{prefix}{name}.")
        elif ann is float or (float in getattr(ann, "__args__", ()) and ann is not None):
            out.append(prefix + name)
    return out


FLOAT_FIELDS = _float_fields(Config)


def test_the_config_tree_has_its_float_fields() -> None:
    assert len(FLOAT_FIELDS) > 50
    assert "actuator.sun.torque_limit_nm" in FLOAT_FIELDS and "experiment.gamma" in FLOAT_FIELDS


@pytest.mark.parametrize("field", FLOAT_FIELDS)
@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_every_float_field_refuses_nan_and_infinity(field: str, value: str) -> None:
    *sections, key = field.split(".")
    over: dict = {key: float(value)}
    for s in reversed(sections):
        over = {s: over}
    with pytest.raises(UserError) as info:
        load_config(None, over)
    assert str(info.value).startswith(f"{field}: must be a finite number")


def test_a_directory_is_not_a_config(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="is a directory"):
        load_config(tmp_path)


def test_a_binary_file_is_not_a_config(tmp_path: Path) -> None:
    f = tmp_path / "blob.toml"
    f.write_bytes(b"\xff\xfe\x00\x01binary\x80")
    with pytest.raises(UserError, match="not a text file"):
        load_config(f)


def test_a_utf8_file_with_nul_bytes_is_not_toml(tmp_path: Path) -> None:
    f = tmp_path / "blob.toml"
    f.write_bytes(b"\x00\x01\x02")
    with pytest.raises(UserError, match="not valid TOML"):
        load_config(f)


@pytest.mark.parametrize(
    "content", [b"\xff\xfe\x00binary", b"[prms]\ngain_n_per_count = nan\n", b"[bench]\npayload_kg = inf\n", None]
)
def test_the_cli_prints_one_line_and_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes | None
) -> None:
    if content is None:
        path = tmp_path  # a directory
    else:
        path = tmp_path / "c.toml"
        path.write_bytes(content)
    with pytest.raises(SystemExit) as info:
        main(["config", "show", "--config", str(path)])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
