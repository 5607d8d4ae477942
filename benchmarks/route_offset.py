"""How far a closed-loop drive strays from its route, and how fast it goes, per scene type.

Reads the closed-loop MCAP recordings of a scoring run (``metis-eval score ... --record``) and,
at every replanning step, measures the ego's signed sideways offset from the route centreline
(the line LK and EP use; positive: left of it) and its speed against the logged expert's at the
same log step. It prints one row per scene type: the mean absolute offset at the end of stage 1
and of stage 2, the share of scenes that end stage 2 more than 0.5 m left or right of the line,
and the mean speed excess over the log in stage 1.

Usage:
    python benchmarks/route_offset.py runs/diag-cl-metis40
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

import numpy as np

from metis_eval.recording.reader import read_recording
from scenarios.paths import PATH_SPACING, ReferencePath, arc_length, resample

OFF_LINE_M = 0.5  # LK's threshold: further than this from the centreline counts as off it


def signed_offsets(centerline: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) signed distance in m of (N, 2) points from a (M, 2) polyline (positive: left of it).

    The route is resampled every ``PATH_SPACING`` m and projected as every ``ReferencePath`` is
    (the nearest sample and its tangent), so a sparse polyline measures like a dense one.
    """
    dense = resample(np.asarray(centerline, dtype=np.float64), PATH_SPACING)
    path = ReferencePath(dense, arc_length(dense), [""] * len(dense))
    return np.array([path.project(p)[1] for p in points])


def scene_row(path: Path) -> tuple[str, float, float, float] | None:
    """(scene type, stage-1 end offset, stage-2 end offset, mean stage-1 speed excess) of a recording."""
    recording = read_recording(path)
    if recording.mode != "closed-loop" or not recording.steps:
        return None
    scenario = recording.scenario
    ends = {}
    for stage in (1, 2):
        steps = [s for s in recording.steps if s.stage == stage]
        if steps:
            ends[stage] = steps[-1].ego[-1, :2]
    if len(ends) < 2:
        return None
    offsets = signed_offsets(scenario.route.centerline, np.stack([ends[1], ends[2]]))
    excess = [s.issued_from[3] - scenario.ego.states[s.step, 3] for s in recording.steps if s.stage == 1]
    return scenario.scenario_type.value, float(offsets[0]), float(offsets[1]), float(np.mean(excess))


def table(rows: list[tuple[str, float, float, float]]) -> str:
    """The per-type markdown table of :func:`scene_row` results."""
    by_type = collections.defaultdict(list)
    for row in rows:
        by_type[row[0]].append(row[1:])
    lines = [
        "| scene type | scenes | abs. offset, end of stage 1 (m) | abs. offset, end of stage 2 (m) "
        "| stage 2 ends > 0.5 m left | > 0.5 m right | speed over the log, stage 1 (m/s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, values in sorted(by_type.items()) + [("all", [r[1:] for r in rows])]:
        a = np.array(values)
        left, right = np.mean(a[:, 1] > OFF_LINE_M), np.mean(a[:, 1] < -OFF_LINE_M)
        lines.append(
            f"| {name} | {len(a)} | {np.abs(a[:, 0]).mean():.2f} | {np.abs(a[:, 1]).mean():.2f} "
            f"| {left:.0%} | {right:.0%} | {a[:, 2].mean():+.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a scoring run's folder (holding recordings/)")
    args = parser.parse_args(argv)
    files = sorted(Path(args.run, "recordings").glob("*.closed-loop.mcap"))
    if not files:
        sys.exit(f"{args.run}: no closed-loop recordings under recordings/ (score with --record)")
    rows, skipped = [], []
    for path in files:
        row = scene_row(path)
        (rows.append(row) if row is not None else skipped.append(path.name))
    if skipped:  # named, never silently dropped: a drive that ended before stage 2 has no stage-2 end
        print(f"skipped {len(skipped)} recordings without two driven stages: {', '.join(skipped)}", file=sys.stderr)
    print(table(rows))


if __name__ == "__main__":
    main()
