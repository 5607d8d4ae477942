"""The golden table: every score of the baselines on the shipped mini scenes, frozen as test data.

``python -m tests.golden`` rewrites ``tests/fixtures/golden/mini_log.json``. Do that only in a
commit of its own that says which deliberate scoring change moved the numbers and why;
``tests/metis_eval/test_golden.py`` holds every later change of the core to it within 1e-9.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from agents import make_agent
from metis_eval.rollout import RolloutOptions, SceneResult, run_scenes
from scenarios.suites import load_suite

PATH = Path(__file__).parent / "fixtures" / "golden" / "mini_log.json"
AGENTS = ("human", "constant_velocity", "pdm_closed")
MODES = ("pseudo", "closed-loop")


def row(result: SceneResult) -> dict:
    """What the table keeps of a scene: outcome, scene and stage scores, every sub-score."""
    return {
        "outcome": result.outcome,
        "epdms": result.epdms,
        "pdms": result.pdms,
        "subscores": dict(sorted(result.subscores.items())),
        "stages": [
            {"stage": s.stage, "epdms": s.epdms, "pdms": s.pdms, "subscores": dict(sorted(s.subscores.items()))}
            for s in result.stages
        ],
    }


def compute(agent: str, mode: str, scene_ids: list[str] | None = None) -> dict[str, dict]:
    """Scene id -> row for one agent and mode, log-replay traffic (the suite's two-stage protocol)."""
    suite = load_suite("mini")
    scenes = [suite.load(i) for i in (scene_ids or suite.scene_ids)]
    results = run_scenes(make_agent(agent), scenes, RolloutOptions(mode=mode, traffic="log", batch_size=8))
    return {r.scene_id: row(r) for r in results}


def main() -> None:
    table = {f"{agent}/{mode}": compute(agent, mode) for agent in AGENTS for mode in MODES}
    PATH.write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")
    print(f"wrote {PATH} ({sum(len(v) for v in table.values())} rows)", file=sys.stderr)


if __name__ == "__main__":
    main()


def check(agent: str, mode: str, tolerance: float = 1e-9) -> None:
    """Recompute one agent and mode and compare every number with the table (raise on a difference)."""
    want = json.loads(PATH.read_text())[f"{agent}/{mode}"]
    got = compute(agent, mode)
    assert sorted(got) == sorted(want), "the scenes differ from the golden table's"
    problems = []
    for scene_id, expected in want.items():
        _compare(f"{agent}/{mode}/{scene_id}", got[scene_id], expected, tolerance, problems)
    assert not problems, f"{len(problems)} values moved, e.g. " + "; ".join(problems[:5])


def _compare(where: str, got, want, tolerance: float, problems: list[str]) -> None:
    if isinstance(want, dict):
        if set(got) != set(want):
            problems.append(f"{where}: keys {sorted(got)} vs {sorted(want)}")
            return
        for key in want:
            _compare(f"{where}.{key}", got[key], want[key], tolerance, problems)
    elif isinstance(want, list):
        if len(got) != len(want):
            problems.append(f"{where}: {len(got)} items vs {len(want)}")
            return
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _compare(f"{where}[{i}]", g, w, tolerance, problems)
    elif isinstance(want, float):
        if not abs(got - want) <= tolerance:
            problems.append(f"{where}: {got!r} vs golden {want!r}")
    elif got != want:
        problems.append(f"{where}: {got!r} vs golden {want!r}")
