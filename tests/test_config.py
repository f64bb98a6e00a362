"""Config models and loader: defaults, YAML + overrides, one clear line per problem."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from engine.config import (ConfigError, EngineConfig, SynthConfig, config_hash, dump_config,
                           load_config, parse_value)

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def problems(path: str | Path | None = None, overrides: tuple[str, ...] = ()) -> list[str]:
    """The problems of an invalid config (fails if it is valid)."""
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides)
    assert str(info.value) == "\n".join(info.value.problems)
    return info.value.problems


def write(tmp_path: Path, text: str, name: str = "x.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults() -> None:
    cfg = load_config()
    assert cfg == EngineConfig()
    s = cfg.synth
    assert (s.width, s.height, s.hfov_deg, s.fps, s.substeps) == (640, 480, 74.0, 30.0, 16)
    assert s.hand_length_range_m == (0.17, 0.21)
    assert s.write_depth and s.write_stereo and s.preview
    assert s.hfov_rad == pytest.approx(1.2915436, abs=1e-6)


def test_default_yaml_matches_model_defaults() -> None:
    assert load_config(CONFIGS / "default.yaml") == EngineConfig()


def test_test_small_preset() -> None:
    s = load_config(CONFIGS / "test_small.yaml").synth
    assert (s.width, s.height, s.preview_frames) == (160, 120, 6)
    assert s.fps == 30.0  # untouched keys keep their defaults


def test_file_and_overrides_merge(tmp_path: Path) -> None:
    path = write(tmp_path, "synth:\n  width: 320\n  height: 240\n")
    cfg = load_config(path, ["synth.height=200", "synth.write_depth=false",
                             "synth.keypoint_noise_m=1e-3", "synth.fps=15",
                             "synth.eye_height_range_m=[1.1, 1.2]", "synth.height=100"])
    s = cfg.synth
    assert s.width == 320  # from the file
    assert s.height == 100  # last override wins
    assert s.write_depth is False
    assert s.keypoint_noise_m == 0.001 and s.fps == 15.0
    assert s.eye_height_range_m == (1.1, 1.2)


def test_empty_file_is_defaults(tmp_path: Path) -> None:
    assert load_config(write(tmp_path, "# nothing\n")) == EngineConfig()


def test_unknown_key_in_file(tmp_path: Path) -> None:
    path = write(tmp_path, "synth:\n  widht: 320\n")
    [line] = problems(path)
    assert line.startswith(f"{path}: synth.widht: unknown key (known: width, height, ")


def test_unknown_key_in_override() -> None:
    [line] = problems(overrides=("synth.widht=320",))
    assert line.startswith("override: synth.widht: unknown key (known: width, height, ")
    [line] = problems(overrides=("sinth.width=320",))
    assert line.startswith("override: sinth: unknown key (known: ") and "synth" in line


def test_wrong_type() -> None:
    assert problems(overrides=("synth.width=abc",)) == [
        "override: synth.width: expected an integer, got 'abc'"]
    assert problems(overrides=("synth.fps=fast",)) == [
        "override: synth.fps: expected a number, got 'fast'"]
    assert problems(overrides=("synth.preview=1",)) == [
        "override: synth.preview: expected true or false, got 1"]


def test_wrong_type_in_file_names_file(tmp_path: Path) -> None:
    path = write(tmp_path, "synth:\n  width: 12.5\n")
    assert problems(path) == [f"{path}: synth.width: expected an integer, got 12.5"]


def test_source_is_override_only_for_overridden_keys(tmp_path: Path) -> None:
    path = write(tmp_path, "synth:\n  height: abc\n")
    lines = problems(path, ("synth.width=abc",))
    assert sorted(lines) == sorted([f"{path}: synth.height: expected an integer, got 'abc'",
                                    "override: synth.width: expected an integer, got 'abc'"])


def test_odd_width_rejected() -> None:
    assert problems(overrides=("synth.width=641",)) == ["override: synth.width: must be even, "
                                                        "got 641"]


def test_bounds() -> None:
    assert problems(overrides=("synth.width=8",)) == ["override: synth.width: must be >= 32, "
                                                      "got 8"]
    assert problems(overrides=("synth.fps=0",)) == ["override: synth.fps: must be > 0, got 0"]
    assert problems(overrides=("synth.substeps=0",)) == [
        "override: synth.substeps: must be >= 1, got 0"]


def test_range_lo_above_hi_rejected(tmp_path: Path) -> None:
    path = write(tmp_path, "synth:\n  table_height_range_m: [0.8, 0.7]\n")
    [line] = problems(path)
    assert line.startswith(f"{path}: synth.table_height_range_m: ")
    assert "lo <= hi" in line


def test_range_shape_and_items() -> None:
    [line] = problems(overrides=("synth.hand_length_range_m=[0.2]",))
    assert line.startswith("override: synth.hand_length_range_m: expected a list [lo, hi]")
    assert problems(overrides=("synth.hand_length_range_m=[x, 0.2]",)) == [
        "override: synth.hand_length_range_m[0]: expected a number, got 'x'"]


def test_several_problems_one_line_each() -> None:
    lines = problems(overrides=("synth.width=641", "synth.height=abc", "synth.nope=1"))
    assert len(lines) == 3
    assert {ln.split(":")[1].strip() for ln in lines} == {"synth.width", "synth.height",
                                                           "synth.nope"}


def test_override_without_equals() -> None:
    [line] = problems(overrides=("synth.width",))
    assert line.startswith("override: 'synth.width': expected key=value")


def test_override_bad_yaml_and_bad_key() -> None:
    [line] = problems(overrides=("synth.hand_length_range_m=[0.1",))
    assert line.startswith("override: synth.hand_length_range_m: cannot parse value")
    [line] = problems(overrides=("synth..width=3",))
    assert "empty key part" in line


def test_section_not_a_mapping(tmp_path: Path) -> None:
    assert problems(write(tmp_path, "synth: 3\n"), ()) == [
        f"{tmp_path / 'x.yaml'}: synth: expected a mapping, got 3"]
    [line] = problems(write(tmp_path, "synth: 3\n"), ("synth.width=320",))
    assert "synth is not a mapping" in line


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.yaml"
    assert problems(path) == [f"{path}: config file not found"]


def test_yaml_syntax_error(tmp_path: Path) -> None:
    path = write(tmp_path, "synth:\n  width: [320\n")
    [line] = problems(path)
    assert line.startswith(f"{path}: YAML syntax error at line ")


def test_top_level_not_mapping(tmp_path: Path) -> None:
    path = write(tmp_path, "- 1\n- 2\n")
    [line] = problems(path)
    assert line.startswith(f"{path}: top level must be a mapping")


def test_parse_value() -> None:
    assert parse_value("true") is True
    assert parse_value("1.5") == 1.5 and parse_value("1e-3") == 0.001
    assert parse_value("[0.1, 0.2]") == [0.1, 0.2]
    assert parse_value("320") == 320 and parse_value("abc") == "abc"


def test_dump_and_hash() -> None:
    cfg = load_config()
    data = dump_config(cfg)
    assert json.loads(json.dumps(data)) == data
    assert data["synth"]["hand_length_range_m"] == [0.17, 0.21]
    assert EngineConfig.model_validate(data) == cfg  # round trip
    h = config_hash(cfg.synth)
    assert len(h) == 64 and h == config_hash(SynthConfig())
    assert h != config_hash(load_config(overrides=["synth.width=320"]).synth)
    # Key order in the source does not matter, only the values.
    assert config_hash(SynthConfig(height=240, width=320)) == config_hash(
        SynthConfig(width=320, height=240))


def test_solver_presets() -> None:
    """The paper's two settings: simulation-only (= defaults) and real-robot transfer."""
    assert load_config(CONFIGS / "solve_sim.yaml") == EngineConfig()
    real = load_config(CONFIGS / "solve_real.yaml")
    assert real.solve.objective.thresholds() == pytest.approx((0.08, 2.5))
    o, dr, m = real.solve.objective, real.solve.domain_randomization, real.solve.mpc
    assert (o.contact_bonus, o.mimic_pos_weight_per_m2, o.mimic_rot_weight_per_rad2,
            o.mimic_joint_weight_per_rad2, o.smoothness_weight_per_rad2) == (2.0, 0.2, 1.0,
                                                                             0.0, 0.8)
    assert (dr.rollouts, dr.pair_margin_m, dr.workspace_xy_m, dr.mass_scale) == (
        8, (-0.005, 0.005), (-0.015, 0.015), (0.8, 1.2))
    assert (m.noise_pos_m, m.noise_rot_rad, m.noise_joint_rad) == (0.045, 1.0, 0.8)


def test_policy_config_loads_through_the_engine_loader(tmp_path):
    """The policy config uses the engine config's loader: a ``policy:`` section or bare fields,
    ``policy.``-prefixed or bare overrides, and one line per defect naming its source."""
    from engine.policy.train import load_policy_config

    bare = tmp_path / "bare.yaml"
    bare.write_text("hidden_dim: 64\nimage_size_px: [48, 64]\n")
    nested = tmp_path / "nested.yaml"
    nested.write_text("policy:\n  hidden_dim: 64\n  image_size_px: [48, 64]\n")
    a = load_policy_config(bare)
    assert a == load_policy_config(nested)
    assert (a.hidden_dim, tuple(a.image_size_px)) == (64, (48, 64))
    assert load_policy_config(None, ["policy.lr=1e-3", "heads=2"]).lr == 1e-3

    bad = tmp_path / "bad.yaml"
    bad.write_text("hidden_dimm: 64\nheads: many\n")
    with pytest.raises(ConfigError) as info:
        load_policy_config(bad, ["lr=fast"])
    lines = info.value.problems
    assert any(ln.startswith(f"{bad}: hidden_dimm: unknown key (known: ") for ln in lines), lines
    assert any(ln.startswith(f"{bad}: heads: expected an integer") for ln in lines), lines
    assert any(ln.startswith("override: lr: expected a number") for ln in lines), lines
    with pytest.raises(ConfigError, match="expected key=value .e.g. hidden_dim=64"):
        load_policy_config(None, ["hidden_dim"])
    listed = tmp_path / "list.yaml"
    listed.write_text("- 1\n")
    with pytest.raises(ConfigError, match="top level must be a mapping of PolicyConfig fields"):
        load_policy_config(listed)
    with pytest.raises(ConfigError, match="config file not found"):
        load_policy_config(tmp_path / "missing.yaml")
