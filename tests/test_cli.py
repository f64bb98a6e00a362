"""The ``egoengine`` command line: fail-fast argument checks (exit 2, one stderr line, nothing
written), validate, config show, --version, the synth wiring (with a stub generator), and the
command groups that plug in through entry points (convert)."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import types
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest
import yaml

import engine.episode
from engine.cli import Progress, main
from engine.config import EngineConfig, SynthConfig

REPO = Path(__file__).resolve().parents[1]


def run_cli(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    """``python -m engine.cli ARGS`` in a subprocess."""
    return subprocess.run([sys.executable, "-m", "engine.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=60)


def one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


@pytest.fixture
def stub_synth(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, Any]]:
    """Replace ``engine.synth.generate`` by a stub that records its calls."""
    calls: list[dict[str, Any]] = []

    def synthesize(**kwargs: Any) -> dict[str, Any]:
        calls.append(kwargs)
        for i in range(5):
            kwargs["progress"](i, 4, "render")
        return {"task": kwargs["task"], "out_dir": kwargs["out_dir"], "num_frames": 4}

    module = types.ModuleType("engine.synth.generate")
    module.synthesize = synthesize  # type: ignore[attr-defined]
    module.SynthError = type("SynthError", (ValueError,), {})  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "engine.synth.generate", module)
    return calls


# ------------------------------------------------------------------- synth: fail fast
def test_unknown_task(tmp_path: Path) -> None:
    out = tmp_path / "o"
    r = run_cli("synth", "--task", "banana", "--seed", "0", "--out", str(out))
    assert r.returncode == 2
    line = one_line(r.stderr)
    assert "unknown task 'banana'" in line and "mustard, drawer, hammer, flower" in line
    assert not out.exists() and r.stdout == ""


@pytest.mark.parametrize("seconds", ["-1", "0", "nan"])
def test_bad_seconds(tmp_path: Path, seconds: str) -> None:
    out = tmp_path / "o"
    r = run_cli("synth", "--task", "mustard", "--seed", "0", "--out", str(out),
                "--seconds", seconds)
    assert r.returncode == 2
    assert "--seconds must be a positive number" in one_line(r.stderr)
    assert not out.exists()


def test_negative_seed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    assert main(["synth", "--task", "mustard", "--seed", "-3", "--out", str(out)]) == 2
    assert "--seed must be >= 0, got -3" in one_line(capsys.readouterr().err)
    assert not out.exists()


def test_unwritable_output_parent_is_file(tmp_path: Path) -> None:
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    out = blocker / "sub" / "o"
    r = run_cli("synth", "--task", "mustard", "--seed", "0", "--out", str(out))
    assert r.returncode == 2
    line = one_line(r.stderr)
    assert "cannot create the parent folder" in line and str(out) in line
    assert blocker.is_file() and sorted(tmp_path.iterdir()) == [blocker]


def test_output_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "taken"
    out.write_text("x")
    assert main(["synth", "--task", "mustard", "--seed", "0", "--out", str(out)]) == 2
    assert "exists and is not a folder" in one_line(capsys.readouterr().err)
    assert out.read_text() == "x"


def test_missing_required_argument(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["synth", "--task", "mustard", "--seed", "0"]) == 2
    assert "required: --out" in one_line(capsys.readouterr().err)


def test_config_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    code = main(["synth", "--task", "mustard", "--seed", "0", "--out", str(out),
                 "synth.widht=3", "synth.height=abc"])
    assert code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2
    assert any("override: synth.widht: unknown key" in ln for ln in lines)
    assert any("override: synth.height: expected an integer, got 'abc'" in ln for ln in lines)
    assert not out.exists()
    assert main(["synth", "--task", "mustard", "--seed", "0", "--out", str(out),
                 "--config", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml: config file not found" in one_line(capsys.readouterr().err)


# --------------------------------------------------------------------- synth: wiring
def test_synth_calls_generator(tmp_path: Path, stub_synth: list[dict[str, Any]],
                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "a" / "ep"
    code = main(["synth", "--task", "drawer", "--seed", "7", "--out", str(out), "synth.width=320",
                 "--config", str(REPO / "configs" / "test_small.yaml"), "--seconds", "1.5",
                 "synth.preview=false"])
    assert code == 0
    [call] = stub_synth
    assert (call["task"], call["seed"], call["out_dir"], call["seconds"]) == ("drawer", 7, out,
                                                                              1.5)
    cfg = call["cfg"]
    assert isinstance(cfg, SynthConfig)
    assert (cfg.width, cfg.height, cfg.preview) == (320, 120, False)
    captured = capsys.readouterr()
    assert json.loads(captured.out) == {"task": "drawer", "out_dir": str(out), "num_frames": 4}
    # Not a TTY: one progress line per quarter.
    assert captured.err.splitlines() == [f"[render] {i}/4" for i in range(5)]
    assert out.parent.is_dir() and list(out.parent.iterdir()) == []  # no temp file left


def test_synth_failure_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    def synthesize(**kwargs: Any) -> dict[str, Any]:
        raise RuntimeError("hand slipped")

    module = types.ModuleType("engine.synth.generate")
    module.synthesize = synthesize  # type: ignore[attr-defined]
    module.SynthError = type("SynthError", (ValueError,), {})  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "engine.synth.generate", module)
    monkeypatch.delenv("EGOENGINE_DEBUG", raising=False)
    assert main(["synth", "--task", "hammer", "--seed", "0", "--out", str(tmp_path / "o")]) == 1
    assert "synthesis failed: RuntimeError: hand slipped" in one_line(capsys.readouterr().err)


def test_synth_impossible_duration_is_a_usage_error(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """The real world refuses a plan compressed below 0.75x before any physics runs."""
    out = tmp_path / "o"
    assert main(["synth", "--task", "mustard", "--seed", "0", "--out", str(out),
                 "--seconds", "2"]) == 2
    err = one_line(capsys.readouterr().err)
    assert "too short for task 'mustard'" in err
    assert not out.exists()


def test_progress_quarters_and_tty() -> None:
    stream = io.StringIO()
    progress = Progress(stream)
    for i in range(101):
        progress(i, 100, "sim")
    progress(1, 2, "render")
    assert stream.getvalue().splitlines() == [
        "[sim] 0/100", "[sim] 25/100", "[sim] 50/100", "[sim] 75/100", "[sim] 100/100",
        "[render] 1/2"]

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty = Tty()
    progress = Progress(tty)
    progress(1, 2, "sim")
    progress(2, 2, "sim")
    progress(1, 3, "render")
    progress.close()
    assert tty.getvalue() == "\r[sim] 1/2\r[sim] 2/2\n\r[render] 1/3\n"


# -------------------------------------------------------------------------- validate
def test_validate_missing_folder(tmp_path: Path) -> None:
    path = tmp_path / "nothere"
    r = run_cli("validate", str(path))
    assert r.returncode == 1
    line = one_line(r.stdout)
    assert line.startswith(f"{path}: ") and "does not exist" in line


def test_validate_empty_folder_lists_problems(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", str(tmp_path)]) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines and all(ln.startswith(f"{tmp_path}: ") for ln in lines)
    assert any("episode.json" in ln for ln in lines)


def test_validate_valid(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                        capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "episode.json").write_text(json.dumps({"num_frames": 12, "task": "mustard"}))
    monkeypatch.setattr(engine.episode, "validate_episode", lambda path: [])
    assert main(["validate", str(tmp_path)]) == 0
    assert capsys.readouterr().out == f"{tmp_path}: valid episode (12 frames, task mustard)\n"


# ---------------------------------------------------------------------- config, misc
def test_config_show(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", "--config", str(REPO / "configs" / "test_small.yaml"),
                 "synth.fps=15"]) == 0
    data = yaml.safe_load(capsys.readouterr().out)
    cfg = EngineConfig.model_validate(data)
    assert (cfg.synth.width, cfg.synth.fps) == (160, 15.0)


def test_config_show_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", "synth.width=641"]) == 2
    err = one_line(capsys.readouterr().err)
    assert "override: synth.width: must be even, got 641" in err


def test_version() -> None:
    r = run_cli("--version")
    assert r.returncode == 0
    assert r.stdout.strip() == f"egoengine {metadata.version('egoengine')}"


def test_no_command_prints_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "synth" in capsys.readouterr().err


def test_convert_comes_from_flows() -> None:
    """convert is a plug-in: engine.cli reads it from the installed entry points, else from
    its fixed allowlist (KNOWN_PLUGINS) when the installed metadata predates the entry
    point (an editable install not yet reinstalled); either way it is flows.cli's."""
    import flows.cli
    from engine.cli import KNOWN_PLUGINS, _plugins

    assert KNOWN_PLUGINS == (("convert", "flows.cli:register"),
                             ("train", "flows.cli:register_train"),
                             ("evaluate", "flows.cli:register_evaluate"))
    [(name, value, register, why)] = [p for p in _plugins() if p[0] == "convert"]
    assert (name, value, register, why) == ("convert", "flows.cli:register",
                                            flows.cli.register, "")


def test_entry_point_plugin(tmp_path: Path) -> None:
    """A command group registered as an installed entry point (a .dist-info on sys.path)
    becomes a command; one whose module is missing gives one error line and exit 1."""
    (tmp_path / "hello_cmd.py").write_text(
        "def register(sub):\n"
        "    p = sub.add_parser('hello', help='say hello')\n"
        "    p.add_argument('--name', default='world')\n"
        "    p.set_defaults(func=lambda args: print(f'hello {args.name}') or 0)\n")
    info = tmp_path / "hello_cmd-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: hello-cmd\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[egoengine.commands]\nhello = hello_cmd:register\n"
                                           "gone = no_such_module:register\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(tmp_path), *filter(None, [os.environ.get("PYTHONPATH")])])}
    r = subprocess.run([sys.executable, "-m", "engine.cli", "hello", "--name", "ego"],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert (r.returncode, r.stdout) == (0, "hello ego\n"), r.stderr
    r = subprocess.run([sys.executable, "-m", "engine.cli", "gone", "x", "--y"], cwd=REPO,
                       env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and r.stdout == ""
    line = one_line(r.stderr)
    assert "the gone command is not available" in line and "no_such_module" in line


def test_convert_without_flows_is_one_error() -> None:
    """engine installed without flows (or Prefect): ``egoengine convert`` says so, exit 1."""
    code = ("import sys; sys.modules['flows'] = None  # makes `import flows` fail\n"
            "from engine.cli import main\n"
            "raise SystemExit(main(['convert', 'ep', '--store', 'st', '--json']))")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1 and r.stdout == ""
    line = one_line(r.stderr)
    assert line.startswith("egoengine convert: error: the convert command is not available")
    assert "flows.cli:register" in line


def test_every_command_checks_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """validate and store take --config/overrides too: an unknown key is one line, exit 2."""
    for argv in (["validate", str(tmp_path)], ["store", "info", str(tmp_path)],
                 ["store", "gc", str(tmp_path)]):
        assert main([*argv, "synth.widht=3"]) == 2
        err = one_line(capsys.readouterr().err)
        assert "synth.widht: unknown key" in err


# ------------------------------------------------------ the single-stage commands
def test_stage_commands_fail_fast(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``egoengine twin|retarget|solve|render``: a missing episode or an unwritable --work
    is exit 2 in one line; a folder that is not an episode is exit 1 with ingest's
    validation (every missing file, one per line), and nothing is committed."""
    for cmd in ("twin", "retarget", "solve", "render"):
        assert main([cmd, str(tmp_path / "nope")]) == 2
        assert "nope is not a folder" in one_line(capsys.readouterr().err)
    (tmp_path / "file").write_text("x")
    (tmp_path / "ep").mkdir()
    assert main(["solve", str(tmp_path / "ep"), "--work", str(tmp_path / "file")]) == 2
    assert "--work" in one_line(capsys.readouterr().err)
    assert main(["render", str(tmp_path / "ep"), "--mode", "replay"]) == 2  # solve's option
    capsys.readouterr()
    assert main(["twin", str(tmp_path / "ep")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("egoengine twin: error: invalid episode") and "episode.json" in err
    work = tmp_path / "ep_work"  # the default: beside the episode
    assert not [p for p in (work / "artifacts" / "ingest").iterdir()
                if not p.name.startswith(".")]


def test_stage_command_help_names_the_work_layout(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["render", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "WORK/artifacts/<stage>/<key>/" in out and "ingest, twin, retarget, solve" in out
