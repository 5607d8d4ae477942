"""Leaderboard configs: entries x suites x modes, parsed from TOML as data (``tomllib``)."""

from __future__ import annotations

import dataclasses
import difflib
import os
import tomllib
from pathlib import Path
from typing import Any

from metis_eval.names import safe_name
from metis_eval.runs.config import Execution, ScoreConfig
from scenarios.suites import suite_task

_TOP = {
    "name",
    "out",
    "suites",
    "modes",
    "traffic",
    "protocol",
    "lqr",
    "num_scenes",
    "root",
    "record",
    "execution",
    "entries",
}
_ENTRY = {"name", "agent", "checkpoint", "options", "note", "step_scores"}
_EXECUTION = {"workers", "batch_size", "backend", "address", "threads", "gpus_per_worker"}


class LeaderboardConfigError(ValueError):
    """A leaderboard config that cannot be used; names the file and the field."""


@dataclasses.dataclass(frozen=True)
class Entry:
    """One row of the table.

    Attributes:
        name: Display name (also its directory name, sanitised).
        agent: Registry name or ``file.py:Class``.
        checkpoint: Checkpoint directory, relative to the config file (or absolute).
        options: Agent options.
        note: Free text shown under the table.
        step_scores: Score this entry's closed-loop plans one-shot too (diagnostics in recordings).
    """

    name: str
    agent: str
    checkpoint: str | None = None
    options: tuple[tuple[str, Any], ...] = ()
    note: str = ""
    step_scores: bool = False


@dataclasses.dataclass(frozen=True)
class Leaderboard:
    """A parsed leaderboard config.

    Attributes:
        name: Title.
        out: Output directory.
        suites: Suites to score on.
        modes: ``pseudo`` and/or ``closed-loop``.
        traffic: ``log``, ``navsim-idm`` or ``reactive``; None: each suite's default.
        protocol: ``one-stage`` or ``two-stage`` for pseudo cells; None: each suite's default.
        lqr: The tracker's velocity fit (``navsim`` or ``corrected``).
        num_scenes: First N scenes of each suite (None: all).
        root: Where suites live.
        record: Write MCAPs.
        entries: The rows.
        execution: Workers, batch size, backend.
    """

    name: str
    out: Path
    suites: tuple[str, ...]
    modes: tuple[str, ...]
    traffic: str | None
    protocol: str | None
    lqr: str
    num_scenes: int | None
    root: str | None
    record: bool
    entries: tuple[Entry, ...]
    execution: Execution

    def entry_dir(self, entry_name: str) -> Path:
        """An entry's run directory (its name sanitised, so it cannot leave ``out``)."""
        return self.out / safe_name(entry_name)

    def cells(self) -> list[tuple[Entry, str, str, ScoreConfig]]:
        """(entry, suite, mode, config) for every cell, entries first."""
        out = []
        for entry in self.entries:
            for suite in self.suites:
                for mode in self.modes:
                    config = ScoreConfig(
                        agent=entry.agent,
                        suite=suite,
                        mode=mode,
                        traffic=self.traffic,
                        protocol=self.protocol if mode == "pseudo" else None,
                        lqr=self.lqr,
                        checkpoint=entry.checkpoint,
                        agent_options=entry.options,
                        root=self.root,
                        num_scenes=self.num_scenes,
                        record=self.record,
                        step_scores=entry.step_scores,
                    )
                    out.append((entry, suite, mode, config))
        return out


def reject_unknown(path: Path, where: str, found: set[str], allowed: set[str]) -> None:
    """Raise for the first field of a TOML table that is not ``allowed``, with a "did you mean".

    Raises:
        LeaderboardConfigError: Naming the file, the table and the field.
    """
    for key in sorted(found - allowed):
        close = difflib.get_close_matches(key, sorted(allowed), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else f"; expected one of {sorted(allowed)}"
        raise LeaderboardConfigError(f"{path}: {where}: unknown field {key!r}{hint}")


def expect_type(path: Path, where: str, value: Any, kind: type | tuple[type, ...], expected: str) -> Any:
    """``value`` if it is a ``kind`` (a bool is not an int here), else a config error naming the field.

    Raises:
        LeaderboardConfigError: Naming the file, the field, what was expected and what was found.
    """
    if not isinstance(value, kind) or (isinstance(value, bool) and kind in (int, float)):
        raise LeaderboardConfigError(f"{path}: {where}: expected {expected}, found {value!r}")
    return value


def _entry(path: Path, index: int, data: Any) -> Entry:
    where = f"entries[{index}]"
    expect_type(path, where, data, dict, "a table")
    reject_unknown(path, where, set(data), _ENTRY)
    for key in ("name", "agent"):
        if key not in data:
            raise LeaderboardConfigError(f"{path}: {where}: missing field {key!r}")
    name = expect_type(path, f"{where}.name", data["name"], str, "a string")
    agent = expect_type(path, f"{where}.agent", data["agent"], str, "a string")
    checkpoint = data.get("checkpoint")
    if checkpoint is not None:
        checkpoint = expect_type(path, f"{where}.checkpoint", checkpoint, str, "a path string")
        checkpoint = str((path.parent / checkpoint) if not os.path.isabs(checkpoint) else Path(checkpoint))
    options = expect_type(path, f"{where}.options", data.get("options", {}), dict, "a table of agent options")
    note = expect_type(path, f"{where}.note", data.get("note", ""), str, "a string")
    step_scores = expect_type(path, f"{where}.step_scores", data.get("step_scores", False), bool, "true or false")
    return Entry(name, agent, checkpoint, tuple(sorted(options.items())), note, step_scores)


def _folder_key(name: str) -> str:
    """What decides whether two entries share a folder: the sanitised name, case folded.

    Case folded because the output may live on a case-insensitive filesystem (macOS and Windows
    by default, or a copy synced there), where ``Metis`` and ``metis`` are one folder; refusing
    the pair everywhere keeps a config valid or invalid the same on every machine.
    """
    return safe_name(name).lower()  # safe_name leaves ASCII only, where lower() is casefold()


def _check_folders(path: Path, out: Path, entries: tuple[Entry, ...]) -> None:
    """Refuse entries whose names sanitise to one folder (the second would overwrite the first's runs)."""
    seen: dict[str, Entry] = {}
    for entry in entries:
        first = seen.setdefault(_folder_key(entry.name), entry)
        if first is entry:
            continue
        folder, other = out / safe_name(first.name), out / safe_name(entry.name)
        where = f"the folder {folder}" if folder == other else f"one folder, {folder} = {other} where case is ignored"
        raise LeaderboardConfigError(
            f"{path}: entries: {first.name!r} and {entry.name!r} would share {where} (a name becomes a folder "
            "name with every character but A-Z a-z 0-9 . _ - replaced by '_'); rename one of them"
        )


def _out(path: Path, data: dict[str, Any], out: str | os.PathLike | None) -> Path:
    """The output directory: ``out`` if given, else the config's, else ``runs/leaderboards/<stem>``."""
    if out is not None:
        return Path(out)
    if "out" in data:
        return Path(expect_type(path, "out", data["out"], str, "a path string"))
    return Path("runs") / "leaderboards" / path.stem


def _entries(path: Path, data: dict[str, Any], out: Path) -> tuple[Entry, ...]:
    """The ``[[entries]]`` tables, with unique names that name distinct folders."""
    entries = data.get("entries")
    if not isinstance(entries, list) or not entries:
        raise LeaderboardConfigError(f"{path}: entries: expected at least one [[entries]] table, found {entries!r}")
    parsed = tuple(_entry(path, i, e) for i, e in enumerate(entries))
    names = [e.name for e in parsed]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise LeaderboardConfigError(f"{path}: entries: names must be unique, found {duplicates} more than once")
    _check_folders(path, out, parsed)
    return parsed


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file's top-level table.

    Raises:
        LeaderboardConfigError: For a missing file or invalid TOML, naming the file.
    """
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise LeaderboardConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as err:
        raise LeaderboardConfigError(f"{path}: not valid TOML ({err})") from None


def load_leaderboard(path: str | os.PathLike, out: str | os.PathLike | None = None) -> Leaderboard:
    """Read and check a leaderboard TOML file.

    Args:
        path: The TOML file.
        out: Output directory replacing the config's ``out`` (the command line's ``--out``).

    Raises:
        LeaderboardConfigError: Naming the file, the field, what was expected and what was found.
    """
    path = Path(path)
    data = read_toml(path)
    reject_unknown(path, "top level", set(data), _TOP)
    out = _out(path, data, out)
    parsed = _entries(path, data, out)
    execution = expect_type(path, "execution", data.get("execution", {}), dict, "a table")
    reject_unknown(path, "execution", set(execution), _EXECUTION)
    suites = expect_type(path, "suites", data.get("suites", ["mini"]), list, "a list of suite names")
    modes = expect_type(path, "modes", data.get("modes", ["pseudo", "closed-loop"]), list, "a list of modes")
    for mode in modes:
        if mode not in ("pseudo", "closed-loop"):
            raise LeaderboardConfigError(f"{path}: modes: expected 'pseudo' or 'closed-loop', found {mode!r}")
    name = expect_type(path, "name", data.get("name", path.stem), str, "a string")
    try:
        board = Leaderboard(
            name=name,
            out=out,
            suites=tuple(suites),
            modes=tuple(modes),
            traffic=data.get("traffic"),
            protocol=data.get("protocol"),
            lqr=data.get("lqr", "navsim"),
            num_scenes=data.get("num_scenes"),
            root=data.get("root"),
            record=bool(data.get("record", True)),
            entries=parsed,
            execution=Execution(**execution),
        )
        board.cells()  # validates every cell's config
    except (ValueError, TypeError) as err:
        raise LeaderboardConfigError(f"{path}: {err}") from None
    _one_task(path, board)
    return board


def _one_task(path: Path, board: Leaderboard) -> None:
    """Refuse walking and driving suites in one board: no entry could run both (an agent walks or drives).

    Raises:
        LeaderboardConfigError: Naming every suite's task.
    """
    tasks = {suite: suite_task(suite) for suite in board.suites}
    if len(set(tasks.values())) > 1:
        kinds = ", ".join(f"{suite} ({task})" for suite, task in tasks.items())
        raise LeaderboardConfigError(f"{path}: suites: expected all driving or all walking suites, found {kinds}")
