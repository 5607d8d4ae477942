"""metis-eval: the harness (environment, sensors, recording, runner, results, CLI)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("metis-eval")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+source"


def _register() -> None:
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


_register()
