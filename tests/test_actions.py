"""Action: highway-env's DiscreteMetaAction order and parsing."""

import numpy as np
import pytest
from highway_env.envs.common.action import DiscreteMetaAction

from marl_ribppo import Action


def test_order_matches_highway_env():
    assert {a.value: a.name for a in Action} == DiscreteMetaAction.ACTIONS_ALL


def test_lane_delta():
    assert Action.LANE_LEFT.lane_delta == -1
    assert Action.LANE_RIGHT.lane_delta == 1
    assert [a.lane_delta for a in (Action.IDLE, Action.FASTER, Action.SLOWER)] == [0, 0, 0]


@pytest.mark.parametrize("value", [3, np.int64(3), "faster", "FASTER", Action.FASTER, 3.0])
def test_parse_accepts_ints_and_names(value):
    assert Action.parse(value) is Action.FASTER


@pytest.mark.parametrize("value", [5, -1, 2.5, "JUMP", None, [1]])
def test_parse_rejects_with_the_valid_set(value):
    with pytest.raises(ValueError, match="invalid meta-action .* expected one of 0=LANE_LEFT"):
        Action.parse(value)
