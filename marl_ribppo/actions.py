"""The five discrete meta-actions, in highway-env's ``DiscreteMetaAction`` order."""

from __future__ import annotations

from enum import IntEnum


class Action(IntEnum):
    """A meta-action: a lane change or a change of target speed.

    The integer values are highway-env's ``DiscreteMetaAction.ACTIONS_ALL`` indices, so an
    action sampled from ``gymnasium.spaces.Discrete(5)`` means the same here and there.
    """

    LANE_LEFT = 0
    IDLE = 1
    LANE_RIGHT = 2
    FASTER = 3
    SLOWER = 4

    @property
    def lane_delta(self) -> int:
        """Change of lane index the action asks for: -1 (left), +1 (right), or 0."""
        return {Action.LANE_LEFT: -1, Action.LANE_RIGHT: 1}.get(self, 0)

    @property
    def is_lane_change(self) -> bool:
        return self in (Action.LANE_LEFT, Action.LANE_RIGHT)

    @classmethod
    def parse(cls, value: object) -> Action:
        """An `Action` from an int, a numpy integer, or a name (case-insensitive).

        Raises ``ValueError`` naming the valid actions when ``value`` is none of them.
        """
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            try:
                return cls[value.strip().upper()]
            except KeyError:
                pass
        else:
            try:
                as_int = int(value)  # type: ignore[call-overload]
            except (TypeError, ValueError, OverflowError):
                as_int = None
            if as_int is not None and as_int == value and 0 <= as_int < len(cls):
                return cls(as_int)
        valid = ", ".join(f"{a.value}={a.name}" for a in cls)
        raise ValueError(f"invalid meta-action {value!r}; expected one of {valid}")


N_ACTIONS = len(Action)
