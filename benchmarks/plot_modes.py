"""Plots of an action-table run (``benchmarks/action_table.py --jsonl ROWS``), drawn with
OpenCV (no plotting library needed):

* ``OUT/mode_timeline.png`` — per episode of ``--mode`` (default adaptive), one cell per
  committed chunk coloured by the mode that solved it (like the paper's mode-switching
  figure); a crossed cell is a chunk committed without a feasible window (no mode made
  both chunks feasible; the episode ends there if it fails within the committed chunk).
* ``OUT/reward_vs_sim_steps.png`` — per episode, the evaluation reward Σ (C − e_t) so far
  against the simulator steps spent so far (log axis), ``--mode`` against ``--versus``
  (default pure RL), one polyline per episode.

    python benchmarks/plot_modes.py --jsonl benchmarks/results/action_table_modes.jsonl \
        --out docs/images
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.episode.draw import put_label  # noqa: E402

COLOURS = {"replay": (90, 200, 110), "mpc": (240, 160, 60), "rl": (160, 90, 220)}  # RGB
WHITE, GREY, BLACK = (255, 255, 255), (200, 200, 200), (30, 30, 30)


def _rows(path: Path) -> list[dict]:
    return [json.loads(s) for s in path.read_text().splitlines() if s.strip()]


def timeline(rows: list[dict], mode: str, out: Path, cell: int = 22, suffix: str = "") -> Path:
    eps = sorted((r for r in rows if r["mode"] == mode), key=lambda r: r["case"])
    if not eps:
        raise SystemExit(f"no {mode!r} rows in the input")
    n = max(len(r["chunk_log"]) for r in eps)
    left, top = 120, 60
    img = np.full((top + cell * len(eps) + 20, max(420, left + cell * n + 20), 3), 255, np.uint8)
    put_label(img, f"{mode}: mode per chunk (H steps each)", (8, 20), BLACK, 0.5, shadow=False)
    x = left
    for name, c in COLOURS.items():
        cv2.rectangle(img, (x, 30), (x + 14, 44), c, -1)
        put_label(img, name, (x + 18, 43), BLACK, 0.45, shadow=False)
        x += 90
    for i, r in enumerate(eps):
        y = top + i * cell
        ok = "ok" if r["success"] else f"{r['tau']}/{r['steps']}"
        put_label(img, f"{r['case']} {ok}", (4, y + cell - 7), BLACK, 0.4, shadow=False)
        for j, ch in enumerate(r["chunk_log"]):
            x0 = left + j * cell
            cv2.rectangle(img, (x0 + 1, y + 1), (x0 + cell - 2, y + cell - 2),
                          COLOURS.get(ch["mode"], GREY), -1)
            if not ch["feasible"]:
                cv2.line(img, (x0 + 3, y + 3), (x0 + cell - 4, y + cell - 4), BLACK, 2)
                cv2.line(img, (x0 + 3, y + cell - 4), (x0 + cell - 4, y + 3), BLACK, 2)
    path = out / f"mode_timeline{suffix}.png"
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path


def reward_vs_steps(rows: list[dict], modes: tuple[str, str], out: Path,
                    size: tuple[int, int] = (720, 440), suffix: str = "") -> Path:
    W, H = size
    L, R, T, B = 70, 20, 40, 50
    series = {m: [r for r in rows if r["mode"] == m] for m in modes}

    def curve(r: dict) -> list[tuple[float, float]]:
        # per committed chunk; the episode's last point at its total simulator steps (the
        # abandoned branches of backtracking included: older rows' chunk_log counts
        # committed chunks only)
        c = [(ch["sim_steps"], ch["reward_sum"]) for ch in r["chunk_log"]]
        if c and r.get("sim_steps", 0) > c[-1][0]:
            c.append((r["sim_steps"], c[-1][1]))
        return c
    pts = [p for m in modes for r in series[m] for p in curve(r)]
    if not pts:
        raise SystemExit(f"no rows for {modes}")
    xs = np.log10(np.maximum([p[0] for p in pts], 1))
    x_lo, x_hi = math.floor(xs.min()), math.ceil(xs.max() + 1e-9)
    y_hi = max(1.0, max(p[1] for p in pts)) * 1.05
    img = np.full((H, W, 3), 255, np.uint8)

    def px(s, rew):
        u = L + (math.log10(max(s, 1)) - x_lo) / max(x_hi - x_lo, 1e-9) * (W - L - R)
        v = H - B - rew / y_hi * (H - T - B)
        return int(round(u)), int(round(v))
    cv2.rectangle(img, (L, T), (W - R, H - B), GREY, 1)
    for e in range(x_lo, x_hi + 1):
        u, _ = px(10 ** e, 0)
        cv2.line(img, (u, H - B), (u, H - B + 5), BLACK, 1)
        put_label(img, f"1e{e}", (u - 12, H - B + 20), BLACK, 0.4, shadow=False)
    for k in range(5):
        rew = y_hi * k / 4
        _, v = px(1, rew)
        cv2.line(img, (L - 5, v), (L, v), BLACK, 1)
        put_label(img, f"{rew:.0f}", (8, v + 4), BLACK, 0.4, shadow=False)
    put_label(img, "simulator steps spent (control steps, log)", (L + 120, H - 8), BLACK,
              0.45, shadow=False)
    put_label(img, "cumulative reward sum(C - e_t) per episode", (L, 24), BLACK, 0.5,
              shadow=False)
    cols = {modes[0]: (40, 90, 220), modes[1]: (220, 60, 60)}
    for m in modes:
        for r in series[m]:
            poly = [px(x, y) for x, y in curve(r)]
            cv2.polylines(img, [np.array(poly, np.int32)], False, cols[m], 1, cv2.LINE_AA)
            cv2.circle(img, poly[-1], 3, cols[m], -1)
    for i, m in enumerate(modes):
        cv2.line(img, (L + 12, T + 18 + 18 * i), (L + 42, T + 18 + 18 * i), cols[m], 2)
        put_label(img, m, (L + 50, T + 22 + 18 * i), BLACK, 0.45, shadow=False)
    path = out / f"reward_vs_sim_steps{suffix}.png"
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jsonl", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--mode", default="adaptive")
    ap.add_argument("--versus", default="rl")
    ap.add_argument("--suffix", default="", help="appended to the file names, e.g. _retries3")
    a = ap.parse_args(argv)
    rows = _rows(a.jsonl)
    a.out.mkdir(parents=True, exist_ok=True)
    print(timeline(rows, a.mode, a.out, suffix=a.suffix))
    if any(r["mode"] == a.versus for r in rows):
        print(reward_vs_steps(rows, (a.mode, a.versus), a.out, suffix=a.suffix))
    else:
        print(f"no {a.versus!r} rows: reward_vs_sim_steps not drawn")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
