"""An HTML report of a dataset store: per committed episode, a strip of side-by-side
frames (human | removed | robot), the preview videos embedded with ``<video>`` (H.264, see
``engine.episode.video.PreviewWriter``), the solver and visual metrics, and links to the
artifacts it came from (the provenance's stage keys point into ``artifacts/``).

    egoengine report STORE [--out STORE/report.html] [--work DIR]
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from engine.artifacts import RenderArtifact, RetargetArtifact, SolveArtifact
from engine.store.artifacts import ArtifactStore
from engine.store.store import DatasetStore, StoreError, is_url


def _strip(video: Path, out_png: Path, n: int = 4) -> bool:
    """``n`` evenly spaced frames of ``video`` stacked vertically into a PNG."""
    from engine.episode.video import VideoReader
    if not video.is_file():
        return False
    with VideoReader(video) as vr:
        idx = np.linspace(0, len(vr) - 1, n).astype(int)
        frames = [vr.read(int(i)) for i in idx]
    cv2.imwrite(str(out_png), cv2.cvtColor(np.concatenate(frames, 0), cv2.COLOR_RGB2BGR))
    return True


def _video(path: Path, title: str) -> str:
    """A ``<video>`` of a preview mp4 (by its file URI), captioned ``title``."""
    return (f"<figure><video controls muted preload='auto' src='{path.as_uri()}' "
            f"title='{html.escape(title)}'></video><figcaption>{html.escape(title)}"
            "</figcaption></figure>")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def _artifact_dir(arts: ArtifactStore | None, stage: str, key: Any) -> Path | None:
    """Folder of the committed artifact ``(stage, key)`` an episode's provenance names, or
    ``None`` (no artifact store, no such key, not committed)."""
    if arts is None or not isinstance(key, str):
        return None
    try:
        manifest = arts.lookup(stage, key)
    except ValueError:  # not a stage key
        return None
    return None if manifest is None else arts.dir_of(manifest)


def write_report(store_path: str | Path, out: str | Path | None = None,
                 work: str | Path | None = None) -> Path:
    """Write the report (and its PNG strips beside it); returns the HTML path. The videos
    and strips come from the stage artifacts under ``work`` (default: the store folder,
    where ``egoengine convert`` keeps them unless given ``--work``)."""
    store = DatasetStore(store_path, read_only=True)
    remote = is_url(store_path)
    if remote and out is None:
        raise StoreError(f"{store_path}: the store is a URL: give the report a local path "
                         "(--out FILE)")
    root = store.root if remote else Path(store_path).resolve()
    # the stage artifacts (videos, previews): none to show for a URL store without ``work``
    arts: ArtifactStore | None = None
    if work:
        arts = ArtifactStore(Path(work).resolve())
    elif not remote:
        arts = ArtifactStore(root)
    out = Path(out) if out else Path(root) / "report.html"
    out.parent.mkdir(parents=True, exist_ok=True)
    assets = out.parent / (out.stem + "_files")
    assets.mkdir(exist_ok=True)
    parts = [f"<html><head><meta charset='utf-8'><title>EgoEngine report</title>"
             "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:2px 8px;text-align:left}"
             "img{max-width:100%}video{max-width:100%;display:block}"
             "figure{display:inline-block;margin:0 1em 1em 0;vertical-align:top}"
             "</style></head><body>",
             f"<h1>EgoEngine dataset report</h1><p>Store <code>{html.escape(str(root))}"
             f"</code>: {len(store.episodes())} committed episodes.</p>"]
    for info in store.episodes():
        ep = store.open_episode(info.id)
        keys = ep.provenance.get("stage_keys", {})
        render_dir = _artifact_dir(arts, "render", keys.get("render"))
        solve_dir = _artifact_dir(arts, "solve", keys.get("solve"))
        retarget_dir = _artifact_dir(arts, "retarget", keys.get("retarget"))
        m = dict(ep.metrics)
        vis = m.pop("visual", {}) or {}
        parts.append(f"<h2>{html.escape(info.id)} <small>({html.escape(info.task)}, "
                     f"{info.frames} frames at {info.fps:g} fps, committed "
                     f"{html.escape(info.committed_at)})</small></h2>")
        png = assets / f"{info.id}_side_by_side.png"
        if render_dir is not None and _strip(render_dir / RenderArtifact.SIDE_BY_SIDE, png):
            parts.append(f"<p><img src='{assets.name}/{png.name}' "
                         "alt='human | removed | robot'></p>")
        rows = [("solver " + k, _fmt(v)) for k, v in m.items()]
        for k, v in vis.items():
            if isinstance(v, dict):
                rows += [(f"visual {k} {kk}", _fmt(vv)) for kk, vv in v.items()]
            else:
                rows.append((f"visual {k}", _fmt(v)))
        parts.append("<table><tr><th>metric</th><th>value</th></tr>" + "".join(
            f"<tr><td>{html.escape(k)}</td><td>{v}</td></tr>" for k, v in rows) + "</table>")
        files = [(render_dir / f, f) for f in RenderArtifact.PREVIEWS if render_dir is not None]
        files += [(solve_dir / f, f"solve {f}") for f in (SolveArtifact.PREVIEW,
                                                          SolveArtifact.SUMMARY)
                  if solve_dir is not None]
        if retarget_dir is not None:
            files.append((retarget_dir / RetargetArtifact.OVERLAY,
                          f"retarget {RetargetArtifact.OVERLAY}"))
        files = [(p, t) for p, t in files if p.is_file()]
        parts.append("".join(_video(p, t) for p, t in files if p.suffix == ".mp4"))
        parts.append("<p>" + " · ".join(
            f"<a href='{p.as_uri()}'>{html.escape(t)}</a>" for p, t in files) + "</p>")
        parts.append(f"<p><small>provenance: <code>{html.escape(json.dumps(ep.provenance))}"
                     "</code></small></p>")
    parts.append("</body></html>")
    out.write_text("\n".join(parts), "utf-8")
    return out
