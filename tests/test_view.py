"""``egoengine view``: a Rerun recording of a store episode made by the convert flow (and of
its source episode folder), read back with rerun's own reader (``rerun rrd verify`` and
``rerun rrd print`` of the rerun-sdk package)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from engine.cli import main

pytest.importorskip("rerun")

_CHUNK = re.compile(r"^Chunk\(\S+\) with (\d+) rows \([^)]*\) - (\S+) - data columns: \[(.*)\]")


def _read_rrd(path: Path) -> tuple[Counter[str], dict[str, set[str]]]:
    """Rows per entity path and archetype (``"/world/camera Transform3D"``; also per entity
    path alone) and the archetype:component columns per entity, as rerun's CLI reads the
    file (after ``rerun rrd verify`` succeeds)."""
    rerun = [sys.executable, "-m", "rerun"]
    v = subprocess.run([*rerun, "rrd", "verify", str(path)], capture_output=True, text=True,
                       timeout=120)
    assert v.returncode == 0, v.stderr
    out = subprocess.run([*rerun, "rrd", "print", str(path)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    rows: Counter[str] = Counter()
    cols: dict[str, set[str]] = {}
    for line in out.stdout.splitlines():
        m = _CHUNK.match(line)
        if m:
            rows[m[2]] += int(m[1])
            for arch in {c.split(":")[0] for c in m[3].split()}:
                rows[f"{m[2]} {arch}"] += int(m[1])
            cols.setdefault(m[2], set()).update(m[3].split())
    assert rows, out.stdout[:2000]
    return rows, cols


def test_view_store_episode_and_episode_folder(convert_flow_store: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from engine.store.store import DatasetStore

    ep = DatasetStore(convert_flow_store, read_only=True).open_episode("mustard_seed1")
    n, source = ep.frames, Path(ep.provenance["source_path"])
    rrd = tmp_path / "store.rrd"
    assert main(["view", str(convert_flow_store), "--episode", "mustard_seed1",
                 "--rrd", str(rrd)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episode"] == "mustard_seed1"
    assert set(info["sources"]) == {"episode", "store", "twin", "retarget", "solve", "render"}
    rows, cols = _read_rrd(rrd)
    per_frame = ["world/camera Transform3D", "world/camera/image/rgb EncodedImage",
                 "world/camera/image/removed EncodedImage",
                 "world/camera/image/robot EncodedImage", "world/objects/mustard Transform3D",
                 "world/sim_objects/mustard Transform3D"]
    for e in per_frame:  # one row per video frame
        assert rows["/" + e] == n, (e, rows["/" + e], n)
    expected = {"world", "world/camera/image", "world/human/right/keypoints",
                "world/human/right/bones", "world/objects/mustard/mesh",
                "world/retarget/right/wrist", "world/retarget/right/tips",
                "world/retarget/right/palm", "world/solve/wrist", "solve/chunks",
                "plots/solve/tracking_error", "plots/solve/mode",
                "plots/retarget/right/right_thumb_bend", "plots/solve/fingers/right_thumb_bend",
                "plots/store/proprio/right_wrist_x", "plots/store/action/right_wrist_x_act"}
    assert {"/" + e for e in expected} <= set(rows), sorted(rows)
    assert {"Pinhole:image_from_camera", "Pinhole:resolution"} <= cols["/world/camera/image"]
    assert "Transform3D:translation" in cols["/world/solve/wrist"]
    assert "TextLog:text" in cols["/solve/chunks"]
    # the proprio / action columns, one series each, named as the store names them
    paths = {e for e in rows if " " not in e}
    assert sum(e.startswith("/plots/store/proprio/") for e in paths) == len(ep.proprio_names)
    assert sum(e.startswith("/plots/store/action/") for e in paths) == len(ep.action_names)

    # the source episode folder: the same stage chain, found by the folder's content hash
    rrd2 = tmp_path / "episode.rrd"
    assert main(["view", str(source), "--work", str(convert_flow_store),
                 "--rrd", str(rrd2)]) == 0
    info2 = json.loads(capsys.readouterr().out)
    assert set(info2["sources"]) == {"episode", "twin", "retarget", "solve", "render"}
    rows2, _ = _read_rrd(rrd2)
    assert rows2["/world/camera/image/robot EncodedImage"] == n and "/world/solve/wrist" in rows2
    assert not any(e.startswith("/plots/store") for e in rows2)

    # errors: one line naming the path / the episode, exit 1
    assert main(["view", str(convert_flow_store), "--episode", "nope",
                 "--rrd", str(tmp_path / "x.rrd")]) == 1
    err = capsys.readouterr().err
    assert "no committed episode 'nope'" in err and "mustard_seed0" in err
    assert main(["view", str(tmp_path), "--rrd", str(tmp_path / "x.rrd")]) == 1
    assert "neither an episode folder" in capsys.readouterr().err
