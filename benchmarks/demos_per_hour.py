"""Successful demonstrations per hour, one mode against another on the same episodes.

Reads action-table rows (``benchmarks/action_table.py --jsonl``; several files may be
given, e.g. one per mode) and keeps the episodes (cases) that every mode of ``--modes``
finished, so a run cut off before the end is compared on what both modes solved. Per mode
over those episodes:

* demos/hour = successes × 3600 s × cores / Σ episode wall s (every core ran one
  single-thread job; ``--cores`` = how many ran at once);
* what bounds it: physics steps/s per core (Σ physics steps / Σ wall) and the control
  steps an episode spends (Cost × length, failures and abandoned branches included), so
  demos/hour = cores × 3600 × SR × (physics steps/s per core) / (physics steps per episode).

    python benchmarks/demos_per_hour.py --jsonl A.jsonl B.jsonl --modes rl,adaptive \\
        --cores 16 --json OUT.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.action_table import _aggregate  # noqa: E402  (SR, Cost, ... as in the table)


def compare(rows: list[dict], modes: list[str], cores: int) -> dict:
    """The per-mode figures on the cases every mode finished (module docs)."""
    by = {(r["case"], r["mode"]): r for r in rows if r["mode"] in modes}
    cases = sorted({c for c, _ in by if all((c, m) in by for m in modes)})
    if not cases:
        raise SystemExit(f"no case was finished in every mode of {modes}")
    out: dict = dict(cases=cases, cores=cores, modes={})
    for m in modes:
        rs = [by[(c, m)] for c in cases]
        agg = _aggregate(rs)
        wall = sum(r["wall_s"] for r in rs)
        agg.update(demos_per_hour=round(agg["successes"] * 3600 * cores / wall, 1),
                   physics_steps_per_s_per_core=round(sum(r["physics_steps"] for r in rs) / wall),
                   control_steps_per_episode=round(sum(r["sim_steps"] for r in rs) / len(rs)),
                   wall_s_per_episode=round(wall / len(rs), 1),
                   succeeded=[r["case"] for r in rs if r["success"]])
        out["modes"][m] = agg
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jsonl", nargs="+", required=True, help="action-table row files")
    ap.add_argument("--modes", default="rl,adaptive")
    ap.add_argument("--cores", type=int, required=True,
                    help="single-thread jobs that ran at once (the cores the rate is for)")
    ap.add_argument("--json", help="write the comparison here")
    a = ap.parse_args(argv)
    rows = []
    for f in a.jsonl:
        p = Path(f)
        if not p.is_file():
            ap.error(f"{p}: no such file")
        try:
            rows += [json.loads(s) for s in p.read_text().splitlines() if s.strip()]
        except json.JSONDecodeError as e:
            ap.error(f"{p}: not action-table JSON lines ({e})")
    res = compare(rows, a.modes.split(","), a.cores)
    res["jsonl"] = a.jsonl
    print(f"{len(res['cases'])} episodes finished in every mode, {a.cores} cores")
    for m, o in res["modes"].items():
        cost = "-" if o["cost"] is None else f"{o['cost']:.0f}"
        print(f"{m:>9}: SR {o['successes']}/{o['episodes']} Cost {cost} "
              f"{o['physics_steps_per_s_per_core'] / 1e3:.1f} k physics steps/s per core, "
              f"{o['control_steps_per_episode'] / 1e3:.0f} k control steps and "
              f"{o['wall_s_per_episode']:.0f} s per episode -> "
              f"{o['demos_per_hour']:.1f} demos/hour")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
