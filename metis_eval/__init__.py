"""metis-eval: the harness (environment, sensors, recording, runner, results, CLI).

Importing the package is cheap: every command line starts here, and ``metis-eval --help`` must
not pay for gymnasium (and numpy under it) or for reading the installed distribution's metadata.

- ``__version__`` is read from the distribution's metadata on first access (PEP 562).
- The gymnasium environments (``metis_eval/LogReplay-v0``, ``metis_eval/CityWalk-v0``) are
  registered as soon as gymnasium is imported, in either order: at once if it already is,
  otherwise by a one-shot import hook (:class:`_RegisterOnGymnasiumImport`) that registers them
  right after ``import gymnasium`` finishes, so ``import metis_eval; import gymnasium as gym;
  gym.make("metis_eval/LogReplay-v0")`` works without importing gymnasium here.
"""

from __future__ import annotations

import importlib.util
import sys
from typing import Any

_GYMNASIUM = "gymnasium"


def __getattr__(name: str) -> Any:
    """``__version__``, read from the installed distribution on first use and then kept."""
    if name != "__version__":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        found = version("metis-eval")
    except PackageNotFoundError:  # running from a source tree without installation
        found = "0.0.0+source"
    globals()["__version__"] = found
    return found


def _register() -> None:
    """Register the environments with gymnasium (idempotent: an id already there is kept)."""
    import gymnasium

    if "metis_eval/LogReplay-v0" not in gymnasium.registry:
        gymnasium.register(
            id="metis_eval/LogReplay-v0",
            entry_point="metis_eval.env.gym_env:LogReplayEnv",
            max_episode_steps=8,  # one 4 s stage at 0.5 s per plan
        )
    if "metis_eval/CityWalk-v0" not in gymnasium.registry:
        # no step limit here: a walk ends with its scene's log (the env truncates it)
        gymnasium.register(id="metis_eval/CityWalk-v0", entry_point="metis_eval.walking.env:CityWalkEnv")


class _RegisterOnGymnasiumImport:
    """A one-shot meta path finder: runs :func:`_register` once ``import gymnasium`` has finished.

    It finds nothing itself. Asked for ``gymnasium``, it looks the module up with the rest of
    ``sys.meta_path`` and wraps that spec's loader's ``exec_module`` (on the loader instance, so
    the module keeps its own loader and resources), then leaves ``sys.meta_path``.
    """

    def __init__(self) -> None:
        self._finding = False  # set while it asks the other finders, so it does not ask itself

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        """None always; for ``gymnasium``, first arm the registration on the spec the import will use."""
        if fullname != _GYMNASIUM or self._finding:
            return None
        self._finding = True
        try:
            spec = importlib.util.find_spec(fullname)
        finally:
            self._finding = False
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return None  # not installed (the import fails as it would) or a loader we cannot wrap
        exec_module = spec.loader.exec_module

        def exec_then_register(module: Any) -> None:
            exec_module(module)
            self._leave()
            _register()

        spec.loader.exec_module = exec_then_register
        return spec

    def _leave(self) -> None:
        """Leave ``sys.meta_path`` (called after the import, never while a lookup walks the list)."""
        if self in sys.meta_path:
            sys.meta_path.remove(self)


if _GYMNASIUM in sys.modules:
    _register()
elif not any(isinstance(finder, _RegisterOnGymnasiumImport) for finder in sys.meta_path):
    sys.meta_path.insert(0, _RegisterOnGymnasiumImport())
