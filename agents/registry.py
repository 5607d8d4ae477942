"""Agents by name, with "did you mean", plus third-party agents from a file or an entry point.

- ``make_agent("pdm_closed")``: a registered agent;
- ``make_agent("path/to/my_agent.py:MyAgent")``: a class loaded from a file;
- packages may register under the ``metis_eval.agents`` entry-point group.

An agent's options are its constructor's keywords: :meth:`AgentRegistry.describe` reads their
types and defaults from its signature and their help from the ``Args:`` section of its
docstring, and every agent is built through :meth:`AgentInfo.check`, so an unknown option or a
value of the wrong type is refused in words before the constructor runs.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import importlib.metadata
import importlib.util
import inspect
import os
import re
import sys
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from agents.base import SENSORS, Agent
from agents.source_signature import SourceFactory, read_factory, read_file_factory

AgentFactory = Callable[..., Agent]
ENTRY_POINT_GROUP = "metis_eval.agents"
REQUIRED = inspect.Parameter.empty
"""The default of an option that has none."""

TRUE_WORDS, FALSE_WORDS = ("true", "yes", "1"), ("false", "no", "0")
NONE_WORDS = ("none", "null")
_KIND_WORDS = {
    "bool": "a boolean (true/false/yes/no/1/0)",
    "int": "an int (a whole number)",
    "float": "a float (a number)",
    "str": "a string",
    "path": "a path",
    "none": "none",
}
# The order in which a value is tried against the kinds of a union: "none" is none before it is
# a string, "1" a boolean (for a bool option) before it is an int.
_PRECEDENCE = ("none", "bool", "int", "float", "str", "path")


class AgentOptionError(ValueError):
    """An option an agent does not take, or a value it cannot take.

    Attributes:
        key: The option, as given.
    """

    def __init__(self, key: str, message: str) -> None:
        super().__init__(message)
        self.key = key


def guess_value(text: str) -> Any:
    """A value typed on the command line for an option of unknown type: bool, none, int, float or text."""
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if lowered in NONE_WORDS:
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:  # not this kind of number: try the next
            continue
    return text


def _untyped(value: Any, text: bool) -> Any:
    """A value for an option of unknown type: command-line text guessed, anything else as given."""
    return guess_value(value) if text and isinstance(value, str) else value


def _kinds(annotation: Any) -> tuple[str, ...]:
    """What an annotation accepts, as kind names (``bool``, ``int``, ...); () if anything goes."""
    if annotation is REQUIRED or annotation is Any or isinstance(annotation, str):
        return ()  # unannotated, or an annotation that could not be resolved
    members = typing.get_args(annotation) if typing.get_origin(annotation) in (typing.Union, types.UnionType) else ()
    found: list[str] = []
    for member in members or (annotation,):
        if member is type(None):
            found.append("none")
        elif member in (bool, int, float, str):
            found.append(member.__name__)
        elif isinstance(member, type) and issubclass(member, (os.PathLike, Path)):
            found.append("path")
        else:
            return ()  # a type we do not convert to: pass the value through
    if "str" in found and "path" in found:
        found.remove("str")  # "str | os.PathLike" is a path
    return tuple(dict.fromkeys(found))


def _from_text(text: str, kind: str) -> Any:
    """``text`` as a value of ``kind``; raises ValueError if it is not one."""
    word = text.strip().lower()
    if kind == "none" and word in NONE_WORDS:
        return None
    if kind == "bool" and word in TRUE_WORDS + FALSE_WORDS:
        return word in TRUE_WORDS
    if kind == "int":
        return int(text)
    if kind == "float":
        return float(text)
    if kind in ("str", "path"):
        return text
    raise ValueError(text)


def _from_value(value: Any, kind: str) -> Any:
    """A typed value (from TOML or Python) as ``kind``; raises ValueError if it is not one."""
    if isinstance(value, str):
        return _from_text(value, kind)
    if kind == "none" and value is None:
        return None
    if kind == "bool" and (isinstance(value, bool) or (isinstance(value, int) and value in (0, 1))):
        return bool(value)
    if kind == "int" and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind == "float" and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if kind == "path" and isinstance(value, os.PathLike):
        return value
    raise ValueError(value)


def shown(value: Any) -> str:
    """A value as a user would type it after ``-o KEY=`` (``true``, ``none``, ``0.5``, ``medoid``)."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


@dataclasses.dataclass(frozen=True)
class AgentOption:
    """One keyword an agent's constructor takes.

    Attributes:
        name: The keyword.
        kinds: What it accepts (``bool``, ``int``, ``float``, ``str``, ``path``, ``none``), from
            its annotation; () if it is unannotated or of another type (values pass unchanged).
        default: Its default, or :data:`REQUIRED`.
        help: Its description from the docstring's ``Args:`` section ("" if there is none).
    """

    name: str
    kinds: tuple[str, ...]
    default: Any
    help: str

    @property
    def type(self) -> str:
        """The accepted kinds as a user reads them, e.g. ``int | none``; ``any`` if unannotated."""
        return " | ".join(self.kinds) or "any"

    def convert(self, value: Any, text: bool = False) -> Any:
        """``value`` as this option's type.

        Args:
            value: What was given: a typed value, or the text after ``KEY=`` on the command line.
            text: ``value`` is command-line text: an option of unknown type gets it guessed
                (:func:`guess_value`) rather than as a string.

        Raises:
            ValueError: If the value is not of the option's type, saying what it expects and
                what it found.
        """
        if not self.kinds:
            return _untyped(value, text)
        for kind in sorted(self.kinds, key=_PRECEDENCE.index):
            try:
                return _from_value(value, kind)
            except ValueError:
                continue  # not this kind: try the next one the option accepts
        expected = " or ".join(_KIND_WORDS[kind] for kind in self.kinds)
        found = repr(value) if isinstance(value, str) else shown(value)
        raise ValueError(f"expects {expected}, found {found}")


@dataclasses.dataclass(frozen=True)
class AgentInfo:
    """What ``agents show`` prints: an agent's summary and its options.

    Attributes:
        name: The registry name or file spec.
        summary: The first line of its docstring.
        options: Its constructor's keywords, in signature order.
        open: It also takes keywords it does not list (``**kwargs``), so unknown ones are passed on.
        task: ``drive`` or ``walk``: the suites it runs on (a factory's ``task`` attribute, else drive).
    """

    name: str
    summary: str
    options: tuple[AgentOption, ...]
    open: bool = False
    task: str = "drive"

    def check(self, options: Mapping[str, Any], text: bool = False) -> dict[str, Any]:
        """The options converted to their types, in the given order.

        Args:
            options: Keyword -> value, as given.
            text: The values are command-line text (see :meth:`AgentOption.convert`).

        Raises:
            AgentOptionError: For an option the agent does not take or a value it cannot take,
                naming the agent's options and the closest ones.
        """
        known = {option.name: option for option in self.options}
        out = {}
        for key, value in options.items():
            if key in known:
                try:
                    out[key] = known[key].convert(value, text)
                except ValueError as err:
                    raise AgentOptionError(key, f"option {key!r} of agent {self.name!r} {err}") from None
            elif self.open:
                out[key] = _untyped(value, text)
            else:
                raise AgentOptionError(key, f"agent {self.name!r} takes no {_what(key)}{self._hint(key)}")
        return out

    def _hint(self, key: str) -> str:
        """The closest option names and the full list, for an unknown ``key``."""
        names = [option.name for option in self.options]
        if not names:
            return "; it takes no options"
        close = difflib.get_close_matches(key, names, n=3)
        guess = f"; did you mean {' or '.join(close)}? Its" if close else "; its"
        return f"{guess} options: {', '.join(names)}"


def _what(key: str) -> str:
    """How a message names a keyword: ``checkpoint`` is the weights, anything else an option."""
    return "checkpoint" if key == "checkpoint" else f"option {key!r}"


_ARGS = re.compile(r"^(\s*)(Args|Arguments|Parameters):\s*$")
_ENTRY = re.compile(r"^(\s+)\**(\w+)(?:\s*\([^)]*\))?:\s*(.*)$")


def docstring_args(doc: str | None) -> dict[str, str]:
    """The Google-style ``Args:`` section of a docstring: name -> description on one line."""
    lines = inspect.cleandoc(doc or "").splitlines()
    starts = [(i, m.group(1)) for i, m in ((i, _ARGS.match(line)) for i, line in enumerate(lines)) if m]
    if not starts:
        return {}
    start, indent = starts[0]
    found: dict[str, list[str]] = {}
    entry_indent = None
    for line in lines[start + 1 :]:
        depth = len(line) - len(line.lstrip())
        if line.strip() and depth <= len(indent):
            break  # the next section
        match = _ENTRY.match(line)
        if match and (entry_indent is None or len(match.group(1)) == entry_indent):
            entry_indent = len(match.group(1))
            found[match.group(2)] = [match.group(3)]
        elif found and line.strip():
            found[list(found)[-1]].append(line.strip())  # a continuation line
    return {name: " ".join(words).replace("``", "").strip() for name, words in found.items()}


def describe(factory: AgentFactory, name: str) -> AgentInfo:
    """An agent's options from its constructor's signature and docstrings.

    Args:
        factory: The class (or function) the registry builds the agent with.
        name: How to name the agent.
    """
    target = factory.__init__ if inspect.isclass(factory) else factory
    try:
        signature = inspect.signature(factory, eval_str=True)
    except (NameError, TypeError, SyntaxError, AttributeError):  # an annotation that cannot be resolved here
        signature = inspect.signature(factory)
    except ValueError:  # no signature to read (a builtin): take whatever is given
        return AgentInfo(name, "", (), open=True)
    init_doc = getattr(target, "__doc__", None)
    return _info(name, signature, factory.__doc__, init_doc, getattr(factory, "task", "drive"))


def describe_source(source: SourceFactory, name: str) -> AgentInfo:
    """What :func:`describe` gives for a factory, from the facts read from its source file.

    Args:
        source: The factory's signature, docstrings and ``task`` (:func:`agents.source_signature.read_factory`).
        name: How to name the agent.
    """
    task = "drive" if source.task is None else source.task
    return _info(name, source.signature, source.doc, source.init_doc, task)


def _info(name: str, signature: inspect.Signature, doc: str | None, init_doc: str | None, task: Any) -> AgentInfo:
    """An :class:`AgentInfo` from a factory's signature, its docstring, its ``__init__``'s and its task."""
    helps = docstring_args(init_doc) | docstring_args(doc)
    options, open_ = [], False
    for param in signature.parameters.values():
        if param.kind is param.VAR_KEYWORD:
            open_ = True
        elif param.kind in (param.POSITIONAL_OR_KEYWORD, param.KEYWORD_ONLY):
            options.append(AgentOption(param.name, _kinds(param.annotation), param.default, helps.get(param.name, "")))
    summary = inspect.cleandoc(doc or "").partition("\n")[0].replace("``", "")
    return AgentInfo(name, summary, tuple(options), open_, task if task in ("drive", "walk") else "drive")


class AgentRegistry:
    """An explicit name -> factory map."""

    def __init__(self) -> None:
        self._factories: dict[str, AgentFactory | str] = {}
        self._paths: dict[str, str] = {}  # "module:attribute" as registered, kept once imported
        self._entry_points_loaded = False

    def register(self, name: str, factory: AgentFactory | str | None = None):
        """Register ``factory`` as ``name`` (usable as a decorator).

        Args:
            name: The registry name.
            factory: A class or function, or ``"module:attribute"``, imported on first use (so
                listing names does not import, say, torch).

        Raises:
            ValueError: If ``name`` is already taken.
        """

        def add(fn: AgentFactory | str) -> AgentFactory | str:
            if name in self._factories:
                raise ValueError(f"agent {name!r} is already registered")
            self._factories[name] = fn
            if isinstance(fn, str):
                self._paths[name] = fn
            return fn

        return add(factory) if factory is not None else add

    def path_of(self, spec: str) -> str | None:
        """The ``"module:attribute"`` a name was registered as (imported or not); None if it was not."""
        return self._paths.get(spec)

    def names(self) -> list[str]:
        """Registered names (entry points included)."""
        self._load_entry_points()
        return sorted(self._factories)

    def factory(self, spec: str) -> AgentFactory:
        """What builds the agent ``spec`` names: a registered one or ``file.py:ClassName``.

        Raises:
            KeyError: Unknown name, with close matches.
            ValueError: A file spec that cannot be loaded.
        """
        if ":" in spec and spec.split(":", 1)[0].endswith(".py"):
            return _load_from_file(spec)
        self._load_entry_points()
        if spec not in self._factories:
            close = difflib.get_close_matches(spec, list(self._factories), n=3)
            hint = f"; did you mean {' or '.join(repr(c) for c in close)}? Known" if close else "; known"
            raise KeyError(f"unknown agent {spec!r}{hint} agents: {', '.join(sorted(self._factories))}")
        target = self._factories[spec]
        if isinstance(target, str):
            module, _, attribute = target.partition(":")
            target = self._factories[spec] = getattr(importlib.import_module(module), attribute)
        return target

    def describe(self, spec: str, imports: bool = True) -> AgentInfo:
        """The agent's summary and options (see :func:`describe`).

        An agent registered as ``"module:attribute"`` whose module is not imported yet, and an
        agent file (``file.py:Class``), is read from its source
        (:mod:`agents.source_signature`), so ``agents list`` does not import torch or the scorer
        and a run's driver never imports an agent's module. One whose source does not settle its
        options (a decorator, a computed default, ...) is imported and inspected, or, with
        ``imports`` off (a run's driver), described as taking any option, untyped: its worker
        builds it, and refuses what it does not take.
        """
        source = self._source(spec)
        if source is not None:
            return describe_source(source, spec)
        if not imports and not self._imported(spec):
            return AgentInfo(spec, "", (), open=True)
        return describe(self.factory(spec), spec)

    def _imported(self, spec: str) -> bool:
        """Whether describing ``spec`` needs no import of agent code (a registered, already imported factory)."""
        if _is_file_spec(spec):
            return False
        target = self._factories.get(spec)
        return target is not None and (not isinstance(target, str) or target.partition(":")[0] in sys.modules)

    def _source(self, spec: str) -> SourceFactory | None:
        """A registered ``"module:attribute"`` or agent file read from source (None: imported or unreadable)."""
        if _is_file_spec(spec):
            path, _, attribute = spec.rpartition(":")
            return read_file_factory(Path(path), attribute)
        self._load_entry_points()
        target = self._factories.get(spec)
        if not isinstance(target, str):
            return None  # unknown (factory() says so with close matches) or already imported
        module, _, attribute = target.partition(":")
        if module in sys.modules:
            return None  # imported already: the live object costs nothing
        return read_factory(module, attribute)

    def make(self, spec: str, **options: Any) -> Agent:
        """Build an agent from a name or ``file.py:ClassName``, its options checked first.

        Raises:
            KeyError: Unknown name, with close matches.
            AgentOptionError: An option the agent does not take, or a value of the wrong type.
            ValueError: A file spec that cannot be loaded, or an object that is not an agent.
        """
        factory = self.factory(spec)
        agent = factory(**describe(factory, spec).check(options))
        _check_agent(agent, spec)
        return agent

    def _load_entry_points(self) -> None:
        """Add the agents of the ``metis_eval.agents`` entry-point group, once per process.

        Scanning the installed distributions costs about 0.1 s, and ``agents list`` would scan
        them once per agent; what is installed does not change while a command runs.
        """
        if self._entry_points_loaded:
            return
        for point in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            if point.name not in self._factories:
                self._factories[point.name] = point.load()
        self._entry_points_loaded = True  # only after every point loaded: a failed load is retried


def _load_from_file(spec: str) -> AgentFactory:
    path_text, class_name = spec.rsplit(":", 1)
    path = Path(path_text)
    if not path.is_file():
        raise ValueError(f"agent file {path} does not exist (from {spec!r})")
    module_spec = importlib.util.spec_from_file_location(f"metis_eval_user_agent_{path.stem}", path)
    if module_spec is None or module_spec.loader is None:
        raise ValueError(f"cannot import {path} as a Python module")
    module = importlib.util.module_from_spec(module_spec)
    try:
        module_spec.loader.exec_module(module)
    except SyntaxError as err:  # IndentationError and TabError too
        raise ValueError(_syntax_error(path, err, spec)) from err
    if not hasattr(module, class_name):
        found = [n for n in dir(module) if not n.startswith("_")]
        raise ValueError(f"{path} has no {class_name!r}; it defines {', '.join(found) or 'nothing public'}")
    return getattr(module, class_name)


def _syntax_error(path: Path, err: SyntaxError, spec: str) -> str:
    """The one line for an agent file Python cannot compile: the file, the line (and column), what is wrong.

    Python's own message names the file only by its base name, and a file the agent file imports
    may be the one at fault, so the file is the one the error names, else the agent file.
    """
    where = Path(err.filename) if err.filename and not err.filename.startswith("<") else path
    line = f", line {err.lineno}" if err.lineno else ""
    column = f", column {err.offset}" if err.lineno and err.offset else ""
    via = "" if where == path else f" (imported by the agent file {path})"
    return f"agent file {where}{line}{column}{via}: syntax error: {err.msg} (from {spec!r})"


def _check_agent(agent: object, spec: str) -> None:
    missing = [attr for attr in ("name", "sensors", "reset", "act", "act_batch") if not hasattr(agent, attr)]
    if missing:
        lacks = ", ".join(missing)
        raise ValueError(f"agent {spec!r} built a {type(agent).__name__}, which lacks {lacks} of the Agent protocol")
    unknown = set(agent.sensors) - SENSORS
    if unknown:
        raise ValueError(
            f"agent {spec!r} asks for unknown sensors {', '.join(sorted(unknown))}; known: {', '.join(sorted(SENSORS))}"
        )


AGENTS = AgentRegistry()


def make_agent(spec: str, **options: Any) -> Agent:
    """Build an agent by name or file spec (see module docstring)."""
    import agents.baselines  # noqa: F401 - registers the built-in agents

    return AGENTS.make(spec, **options)


def describe_agent(spec: str, imports: bool = True) -> AgentInfo:
    """An agent's summary and options, by name or file spec, without building it.

    Args:
        spec: A registered name or ``file.py:Class``.
        imports: Whether agent code may be imported to read what its source does not settle
            (off in a run's driver, which never imports an agent's module: see
            :meth:`AgentRegistry.describe`).
    """
    import agents.baselines  # noqa: F401 - registers the built-in agents

    return AGENTS.describe(spec, imports)


def builtin_module(spec: str) -> str | None:
    """The module of a built-in agent (``agents.baselines`` registers each by module path), not imported.

    None for anything else (a file, a class registered at run time, an entry point): a run's
    fork server imports a built-in agent's module for its workers (torch with Metis), never code
    from outside this package.
    """
    import agents.baselines  # noqa: F401 - registers the built-in agents

    path = AGENTS.path_of(spec)
    return path.partition(":")[0] if path is not None and path.startswith("agents.") else None


def _is_file_spec(spec: str) -> bool:
    return ":" in spec and spec.rpartition(":")[0].endswith(".py")


def agent_names() -> list[str]:
    """Every agent name: the built-in ones, registered ones and entry points."""
    import agents.baselines  # noqa: F401 - registers the built-in agents

    return AGENTS.names()
