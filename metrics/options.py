"""What a scoring call is given: the plan (validated) and the options that change its scores."""

from __future__ import annotations

import dataclasses

import numpy as np

from metrics.traffic import TrafficPolicy
from scenarios.kinematics import VELOCITY_FITS, LqrParameters, lqr_parameters
from scenarios.types import PLAN_POSES

MAX_PLAN_EXTENT = 300.0  # m from the ego in 4 s (75 m/s): beyond this a plan is nonsense
MAX_HEADING = 4.0 * np.pi


class PlanError(ValueError):
    """A plan cannot be scored; raised before any simulation."""


def validate_plan(plan: object, name: str = "plan") -> np.ndarray:
    """Check a plan and return it as a (8, 3) float64 array.

    Raises:
        PlanError: Naming what is wrong (type, shape, NaN/inf, absurd magnitudes).
    """
    try:
        array = np.asarray(plan, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise PlanError(f"{name}: expected an (8, 3) array of numbers, found {type(plan).__name__} ({err})") from None
    if array.shape != (PLAN_POSES, 3):
        raise PlanError(
            f"{name}: expected shape ({PLAN_POSES}, 3) (x, y, heading at t = 0.5 .. 4 s), found {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(array))[0])
        raise PlanError(f"{name}: expected finite values, found {array[bad]} at pose {bad[0]}, column {bad[1]}")
    extent = float(np.max(np.hypot(array[:, 0], array[:, 1])))
    if extent > MAX_PLAN_EXTENT:
        raise PlanError(
            f"{name}: a pose lies {extent:.0f} m from the ego; at most {MAX_PLAN_EXTENT:.0f} m is plausible in 4 s"
        )
    if np.max(np.abs(array[:, 2])) > MAX_HEADING:
        raise PlanError(f"{name}: heading {np.max(np.abs(array[:, 2])):.1f} rad is out of range (|heading| <= 4 pi)")
    return array


@dataclasses.dataclass(frozen=True)
class ScoringOptions:
    """Choices a scoring call makes.

    Attributes:
        human_filter: ``post_fix`` (default), ``pre_fix`` or ``off`` (NAVSIM's human filter, after or
            before its fix, or none).
        traffic: Traffic policy; None replays the log (overlaps at t = 0 removed).
        lqr: ``navsim`` (default: the velocity-fit matrix NAVSIM v2.2 really builds) or
            ``corrected`` (the textbook jerk penalty).
        traffic_mode: The traffic mode's name (``log``, ``navsim-idm``, ``reactive``): the key of
            cached references; None for a policy that is not one of them (nothing is cached).
        cache: Keep what a frame's scoring does not owe to the agent (the reference, the human
            filter's pass) on disk (:mod:`metrics.cache`); False computes it every time.
    """

    human_filter: str = "post_fix"
    traffic: TrafficPolicy | None = None
    lqr: str = "navsim"
    traffic_mode: str | None = "log"
    cache: bool = True

    def __post_init__(self) -> None:
        if self.lqr not in VELOCITY_FITS:
            raise ValueError(f"ScoringOptions.lqr: expected one of {VELOCITY_FITS}, found {self.lqr!r}")
        if self.traffic is None and self.traffic_mode not in (None, "log"):
            raise ValueError(f"ScoringOptions: traffic_mode {self.traffic_mode!r} needs its policy in traffic")
        if self.traffic is not None and self.traffic_mode == "log":
            object.__setattr__(self, "traffic_mode", None)  # a policy given by hand: not a cache key

    @classmethod
    def for_traffic(cls, mode: str, **kwargs) -> ScoringOptions:
        """Options with the scoring policy of a named traffic mode (``log``, ``navsim-idm``, ``reactive``)."""
        from metrics.traffic import traffic_policy

        return cls(traffic=traffic_policy(mode), traffic_mode=mode, **kwargs)

    @property
    def reactive(self) -> bool:
        """Whether background agents react to the scored ego (the reference is then scored in its world)."""
        return self.traffic is not None

    @property
    def lqr_params(self) -> LqrParameters:
        """The tracker constants these options choose."""
        return lqr_parameters(self.lqr)
