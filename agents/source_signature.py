"""An agent's constructor read from its source file, without importing the module.

``metis-eval agents list`` describes every agent from its constructor's signature and
docstrings (:func:`agents.registry.describe`). Importing the modules to read them costs seconds:
the Metis agents import torch, PDM-Closed the scorer (scipy). :func:`read_factory` parses the
source with :mod:`ast` instead and gives what ``describe`` reads from a live class: the
signature (annotations and defaults as objects), the docstrings and the ``task`` attribute.

It answers only where the source says everything: a plain class (or function) whose constructor,
bases, annotations and defaults it can resolve exactly as Python would. Annotations may name
builtins and what the module imports from the standard library; defaults may be literals or
module constants bound once to a literal; bases may be classes in the project's sources,
``object`` or ``abc.ABC``. Anything else (a decorator, a metaclass, ``__new__``, a base from a
third-party package, a type alias, a computed default, ...) gives None, and the caller imports
the module and inspects the real object.
"""

from __future__ import annotations

import ast
import builtins
import dataclasses
import functools
import importlib
import importlib.util
import inspect
import sys
from pathlib import Path
from typing import Any

_TRIVIAL_BASES = ("object", "abc.ABC")
"""Bases that add no ``__init__``, ``__new__`` or ``task``: the walk up the bases stops there."""
# Names whose binding in a class body changes what inspect.signature or describe would read.
_SPECIAL = frozenset({"__init__", "__new__", "__signature__", "__doc__", "__text_signature__", "task"})
_ANNOTATION_NODES = (ast.Name, ast.Attribute, ast.BinOp, ast.BitOr, ast.Subscript, ast.Tuple, ast.List, ast.Load)


class _NotStatic(Exception):
    """The source does not settle the answer: the caller imports the module instead."""


@dataclasses.dataclass(frozen=True)
class SourceFactory:
    """What :func:`agents.registry.describe` reads from a factory, as read from its source.

    Attributes:
        signature: The factory's call signature (``self`` dropped for a class), annotations
            evaluated and defaults as values, as ``inspect.signature(..., eval_str=True)`` gives.
        doc: The factory's own docstring (a class's is not inherited), or None.
        init_doc: The docstring of what a call runs: the class's ``__init__`` (inherited, or
            ``object.__init__``'s), or the function's own.
        task: The ``task`` attribute (inherited through the bases), or None if there is none.
    """

    signature: inspect.Signature
    doc: str | None
    init_doc: str | None
    task: Any


@dataclasses.dataclass(frozen=True)
class _Module:
    """One parsed source file and what its top level binds.

    Attributes:
        name: The module's dotted name.
        tree: Its syntax tree.
        bindings: Top-level name -> the one statement that binds it; a name bound more than once,
            inside a compound statement, or declared ``global`` in a function is absent (and
            listed in ``unsure``).
        unsure: Names whose value the top level does not settle.
    """

    name: str
    tree: ast.Module
    bindings: dict[str, ast.stmt]
    unsure: frozenset[str]


def read_factory(module: str, attribute: str) -> SourceFactory | None:
    """The constructor facts of ``module:attribute`` from its source, or None if they need an import.

    Args:
        module: The dotted module name (its parent packages are imported to find it, the module
            itself is not).
        attribute: The class or function in it.
    """
    try:
        return _read(_parse(module), attribute)
    except _NotStatic:
        return None


def read_file_factory(path: Path, attribute: str) -> SourceFactory | None:
    """The constructor facts of ``attribute`` in the agent file ``path`` (a ``file.py:Class`` spec), or None.

    None when they need an import: the file is missing, does not parse, or its source does not
    settle them (the import that builds the agent, in a worker, reports why in its own words).
    """
    try:
        resolved = Path(path).resolve()
        return _read(_parse_file(resolved.stem, resolved, resolved.stat().st_mtime_ns), attribute)
    except (_NotStatic, OSError, SyntaxError, ValueError):
        return None


def _read(mod: _Module, attribute: str) -> SourceFactory:
    node = _definition(mod, attribute)
    if isinstance(node, ast.FunctionDef):
        if _sets_attribute(mod, attribute, "task"):
            raise _NotStatic  # `factory.task = ...` at the top level
        doc = ast.get_docstring(node, clean=False)
        return SourceFactory(_signature(mod, node, drop_first=False), doc, doc, None)
    chain = _class_chain(mod, node)
    init = next(((m, f) for m, c in chain for f in c.body if _defines(f, "__init__")), None)
    if init is None:  # no constructor of its own: object's, which takes nothing
        signature, init_doc = inspect.Signature(), object.__init__.__doc__
    else:
        signature, init_doc = _signature(*init, drop_first=True), ast.get_docstring(init[1], clean=False)
    task = next((t for t in (_task(m, c) for m, c in chain) if t is not None), None)  # the MRO's first
    return SourceFactory(signature, ast.get_docstring(node, clean=False), init_doc, task)


def _parse(module: str) -> _Module:
    """Find a module's source file (importing its parent packages only) and parse it."""
    try:
        spec = importlib.util.find_spec(module)
        if spec is None or not spec.origin or not spec.origin.endswith(".py") or spec.submodule_search_locations:
            raise _NotStatic  # not found, not Python source, or a package's __init__
        path = Path(spec.origin)
        return _parse_file(module, path, path.stat().st_mtime_ns)
    except (ImportError, ValueError, OSError, SyntaxError) as err:
        raise _NotStatic from err  # the import that follows reports it in its own words


@functools.lru_cache(maxsize=64)
def _parse_file(module: str, path: Path, mtime_ns: int) -> _Module:
    """Parse one source file; cached by its path and modification time (the agents share their bases)."""
    source = path.read_text(encoding="utf-8")
    tree = ast.parse(source, filename=str(path))
    bindings, unsure = _top_level_bindings(tree, source)
    return _Module(module, tree, bindings, frozenset(unsure))


def _mentions_global(source: str) -> bool:
    """Whether the text could hold a ``global`` or ``nonlocal`` statement (else no tree walk is needed)."""
    return "global" in source or "nonlocal" in source


def _top_level_bindings(tree: ast.Module, source: str) -> tuple[dict[str, ast.stmt], set[str]]:
    """Names the top level binds once, directly; and the names it binds otherwise."""
    seen: dict[str, list[ast.stmt]] = {}
    unsure: set[str] = set()
    for statement in tree.body:
        direct = isinstance(statement, (ast.Import, ast.ImportFrom, ast.ClassDef, ast.FunctionDef, ast.Assign))
        for name in _bound_names(statement):
            if direct:
                seen.setdefault(name, []).append(statement)
            else:
                unsure.add(name)  # bound in an if, a try, a loop, ...: which value holds is not read here
    for node in ast.walk(tree) if _mentions_global(source) else ():
        if isinstance(node, (ast.Global, ast.Nonlocal)):
            unsure.update(node.names)  # a function may rebind it when called
    unsure.update(name for name, statements in seen.items() if len(statements) > 1)
    return {name: s[0] for name, s in seen.items() if name not in unsure}, unsure


def _bound_names(statement: ast.stmt) -> list[str]:
    """Every name a top-level statement binds in the module namespace (nested scopes excluded)."""
    if isinstance(statement, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        return [statement.name]
    if isinstance(statement, (ast.Import, ast.ImportFrom)):
        return [(alias.asname or alias.name).split(".")[0] for alias in statement.names]
    names: list[str] = []
    for node in _walk_same_scope(statement):
        if isinstance(node, ast.Name) and isinstance(node.ctx, (ast.Store, ast.Del)):
            names.append(node.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names += [(alias.asname or alias.name).split(".")[0] for alias in node.names]
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.append(node.name)
    return names


def _walk_same_scope(node: ast.AST):
    """``ast.walk`` that does not enter functions, classes, lambdas or comprehensions."""
    yield node
    for child in ast.iter_child_nodes(node):
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            yield child  # its name is bound here; its body is another scope
        elif not isinstance(child, (ast.Lambda, ast.ListComp, ast.SetComp, ast.DictComp, ast.GeneratorExp)):
            yield from _walk_same_scope(child)


def _definition(mod: _Module, name: str) -> ast.ClassDef | ast.FunctionDef:
    """The plain top-level class or function ``name`` (no decorators, no metaclass)."""
    node = mod.bindings.get(name)
    if not isinstance(node, (ast.ClassDef, ast.FunctionDef)) or node.decorator_list:
        raise _NotStatic
    if isinstance(node, ast.ClassDef) and node.keywords:
        raise _NotStatic  # a metaclass (or class keywords) may change how the class is called
    return node


def _class_chain(mod: _Module, node: ast.ClassDef) -> list[tuple[_Module, ast.ClassDef]]:
    """The class and its bases up to a trivial one: its MRO, single inheritance only."""
    chain: list[tuple[_Module, ast.ClassDef]] = []
    while node is not None:
        _check_body(node)
        chain.append((mod, node))
        bases = [base for base in node.bases if not _is_trivial(mod, base)]
        if len(bases) > 1:
            raise _NotStatic  # several non-trivial bases: the MRO is not a chain
        if len(chain) > 32:
            raise _NotStatic
        node, mod = (None, mod) if not bases else _base_class(mod, bases[0])
    return chain


def _check_body(node: ast.ClassDef) -> None:
    """Refuse a class body that binds a special name other than by one plain ``def __init__`` or ``task = ...``."""
    special = [name for statement in node.body for name in _bound_names(statement) if name in _SPECIAL]
    if len(special) != len(set(special)):
        raise _NotStatic  # bound twice: the last binding wins, which is not what is read here
    for statement in node.body:
        plain = _defines(statement, "__init__") or _is_task(statement)
        if not plain and any(name in _SPECIAL for name in _bound_names(statement)):
            raise _NotStatic  # __new__, __signature__, a decorated __init__, a property called task, ...


def _defines(statement: ast.stmt, name: str) -> bool:
    """``statement`` is a plain ``def name(...)`` (not async, not decorated)."""
    return isinstance(statement, ast.FunctionDef) and statement.name == name and not statement.decorator_list


def _is_task(statement: ast.stmt) -> bool:
    """``statement`` binds only ``task`` and only by a plain assignment."""
    return isinstance(statement, (ast.Assign, ast.AnnAssign)) and _bound_names(statement) == ["task"]


def _task(mod: _Module, node: ast.ClassDef) -> Any:
    """The ``task`` a class body assigns (None if it assigns none)."""
    for statement in node.body:
        if _is_task(statement):
            if statement.value is None:
                raise _NotStatic  # `task: str` alone binds nothing, but a base might
            return _value(mod, statement.value)
    return None


def _is_trivial(mod: _Module, base: ast.expr) -> bool:
    """The base is ``object`` or ``abc.ABC`` (resolved through the module's imports)."""
    if not all(isinstance(part, (ast.Name, ast.Attribute, ast.Load)) for part in ast.walk(base)):
        return False  # a call, a subscript (Generic[T]), ...: nothing trivial, and nothing to run here
    try:
        value = _evaluate(mod, base)
    except _NotStatic:
        return False
    return any(value is _stdlib_object(name) for name in _TRIVIAL_BASES)


def _stdlib_object(dotted: str) -> Any:
    module, _, name = dotted.rpartition(".")
    return getattr(importlib.import_module(module) if module else builtins, name)


def _base_class(mod: _Module, base: ast.expr) -> tuple[ast.ClassDef, _Module]:
    """The source definition of a base class named by ``base``: in this module or one it imports."""
    if not isinstance(base, ast.Name):
        raise _NotStatic
    statement = mod.bindings.get(base.id)
    if isinstance(statement, ast.ClassDef):
        return _definition(mod, base.id), mod
    if isinstance(statement, ast.ImportFrom):
        alias = next(a for a in statement.names if (a.asname or a.name) == base.id)
        name = _absolute(mod, statement)
        if name.split(".")[0] in sys.stdlib_module_names:
            raise _NotStatic  # typing.Protocol, collections.abc.Callable, ...: not plain classes
        source = _parse(name)
        return _definition(source, alias.name), source
    raise _NotStatic


def _absolute(mod: _Module, statement: ast.ImportFrom) -> str:
    """The module a ``from ... import`` names, relative imports resolved against ``mod``."""
    if not statement.level:
        return statement.module or ""
    package = mod.name.rsplit(".", statement.level)[0]
    return f"{package}.{statement.module}" if statement.module else package


def _sets_attribute(mod: _Module, name: str, attribute: str) -> bool:
    """Anything in the module assigns ``name.attribute``."""
    return any(
        isinstance(node, ast.Attribute)
        and isinstance(node.ctx, ast.Store)
        and node.attr == attribute
        and isinstance(node.value, ast.Name)
        and node.value.id == name
        for node in ast.walk(mod.tree)
    )


def _signature(mod: _Module, function: ast.FunctionDef, drop_first: bool) -> inspect.Signature:
    """The signature of ``function`` as ``inspect.signature`` gives it (``self`` dropped for a class)."""
    args = function.args
    positional = [*args.posonlyargs, *args.args]
    defaults = [None] * (len(positional) - len(args.defaults)) + list(args.defaults)
    kinds = [inspect.Parameter.POSITIONAL_ONLY] * len(args.posonlyargs)
    kinds += [inspect.Parameter.POSITIONAL_OR_KEYWORD] * len(args.args)
    entries = list(zip(positional, kinds, defaults, strict=True))
    if drop_first:
        if not entries:
            raise _NotStatic  # no self: inspect would bind the first of *args
        entries = entries[1:]
    if args.vararg:
        entries.append((args.vararg, inspect.Parameter.VAR_POSITIONAL, None))
    entries += [(a, inspect.Parameter.KEYWORD_ONLY, d) for a, d in zip(args.kwonlyargs, args.kw_defaults, strict=True)]
    if args.kwarg:
        entries.append((args.kwarg, inspect.Parameter.VAR_KEYWORD, None))
    return inspect.Signature([_parameter(mod, arg, kind, default) for arg, kind, default in entries])


def _parameter(mod: _Module, arg: ast.arg, kind: inspect._ParameterKind, default: ast.expr | None) -> inspect.Parameter:
    annotation = inspect.Parameter.empty if arg.annotation is None else _annotation(mod, arg.annotation)
    value = inspect.Parameter.empty if default is None else _value(mod, default)
    return inspect.Parameter(arg.arg, kind, default=value, annotation=annotation)


def _annotation(mod: _Module, node: ast.expr) -> Any:
    """An annotation's value: names of builtins and of standard-library imports, ``|`` and ``[]``."""
    for part in ast.walk(node):
        if isinstance(part, ast.Constant) and part.value is not None and part.value is not Ellipsis:
            raise _NotStatic  # a quoted annotation, or a Literal: leave those to inspect
        if not isinstance(part, (*_ANNOTATION_NODES, ast.Constant)):
            raise _NotStatic
    if any(isinstance(part, ast.BinOp) and not isinstance(part.op, ast.BitOr) for part in ast.walk(node)):
        raise _NotStatic
    return _evaluate(mod, node)


def _evaluate(mod: _Module, node: ast.expr) -> Any:
    """A name expression's value: builtins and the module's standard-library imports, ``.``, ``[]``, ``|``.

    Walked node by node, never compiled: nothing of the module, and no other code, runs.
    """
    try:
        return _value_of(mod, node)
    except (AttributeError, TypeError) as err:
        raise _NotStatic from err  # e.g. an attribute the module does not have: let the import say so


def _value_of(mod: _Module, node: ast.expr) -> Any:
    """:func:`_evaluate` for one node (anything else in the expression is not static)."""
    if isinstance(node, ast.Name):
        return _stdlib_name(mod, node.id)
    if isinstance(node, ast.Attribute):
        return getattr(_value_of(mod, node.value), node.attr)
    if isinstance(node, ast.Subscript):
        return _value_of(mod, node.value)[_value_of(mod, node.slice)]
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitOr):
        return _value_of(mod, node.left) | _value_of(mod, node.right)
    if isinstance(node, ast.Tuple):
        return tuple(_value_of(mod, element) for element in node.elts)
    if isinstance(node, ast.List):
        return [_value_of(mod, element) for element in node.elts]
    if isinstance(node, ast.Constant) and (node.value is None or node.value is Ellipsis):
        return node.value
    raise _NotStatic


def _stdlib_name(mod: _Module, name: str) -> Any:
    """What ``name`` is in the module: a builtin, or what it imports from the standard library."""
    if name in mod.unsure:
        raise _NotStatic
    statement = mod.bindings.get(name)
    if statement is None:
        if not hasattr(builtins, name):
            raise _NotStatic
        return getattr(builtins, name)
    if isinstance(statement, ast.Import):
        alias = next(a for a in statement.names if (a.asname or a.name).split(".")[0] == name)
        target = alias.name if alias.asname else alias.name.split(".")[0]
        return _stdlib_module(target)
    if isinstance(statement, ast.ImportFrom) and not statement.level:
        alias = next(a for a in statement.names if (a.asname or a.name) == name)
        return getattr(_stdlib_module(statement.module or ""), alias.name)
    raise _NotStatic  # a class, function or constant of the module's own: a type we would have to build


def _stdlib_module(name: str) -> Any:
    """Import a standard-library module (cheap, side-effect free); anything else needs the real import."""
    if name.split(".")[0] not in sys.stdlib_module_names or name == "__future__":
        raise _NotStatic
    return importlib.import_module(name)


def _value(mod: _Module, node: ast.expr) -> Any:
    """A default's value: a literal, or a module constant bound once to a literal."""
    if isinstance(node, ast.Name):  # None, True and False are constants, not names
        statement = None if node.id in mod.unsure else mod.bindings.get(node.id)
        if not (isinstance(statement, ast.Assign) and [type(t) for t in statement.targets] == [ast.Name]):
            raise _NotStatic  # a builtin, an import, a function, or unpacked from something
        node = statement.value
    try:
        return ast.literal_eval(node)
    except ValueError as err:
        raise _NotStatic from err  # computed (a call, an expression): only running the module gives it
