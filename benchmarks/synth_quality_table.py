"""Format a synth_quality.py JSON report as the markdown table used in docs/benchmarks.md.

    python benchmarks/synth_quality_table.py benchmarks/results/synth_quality.json
"""

from __future__ import annotations

import json
import sys


def table(report: dict) -> str:
    rows = ["| task | episodes | human success | keypoints in mask | object mask IoU | "
            "s / episode (mean, max) | video s | peak RSS MB |",
            "|---|---|---|---|---|---|---|---|"]
    items = list(report["per_task"].items()) + [("**overall**", report["overall"])]
    for name, r in items:
        rows.append(f"| {name} | {r['episodes']} | {r['human_success_rate']:.2f} | "
                    f"{r['keypoints_in_mask']:.3f} | {r['object_mask_iou']:.3f} | "
                    f"{r['seconds_per_episode']:.0f}, {r['seconds_per_episode_max']:.0f} | "
                    f"{r['video_seconds']:.1f} | {r['peak_rss_mb']:.0f} |")
    ten = report.get("ten_second_episode")
    if ten:
        rows.append("")
        rows.append(f"One 10 s mustard episode alone (jobs=1): {ten['seconds_per_episode']:.0f} s, "
                    f"peak RSS {ten['peak_rss_mb']:.0f} MB, {ten['frames']} frames.")
    return "\n".join(rows)


if __name__ == "__main__":
    print(table(json.loads(open(sys.argv[1]).read())))
