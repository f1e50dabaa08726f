"""The sonographer's strategy step (shared by the data set and the closed-loop expert)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from drake_us.demos.sonographer import SonographerConfig
from drake_us.demos.strategy import (
    LOST_FRAMES,
    Phase,
    StrategyState,
    initial_state,
    orientation,
    orientation_angles,
    sample_habits,
    strategy_step,
)


@pytest.fixture()
def habits():
    return sample_habits(SonographerConfig(), np.random.default_rng(0), 21.0, 40.0)


def test_orientation_angles_invert_orientation():
    rng = np.random.default_rng(1)
    for _ in range(50):
        yaw, fan, rock = rng.uniform(-1.5, 1.5), rng.uniform(-1.2, 1.2), rng.uniform(-1.5, 1.5)
        assert orientation_angles(orientation(yaw, fan, rock)) == pytest.approx((yaw, fan, rock))


def test_state_vector_round_trip(habits):
    s = replace(initial_state(habits, yaw=0.1, search_dir=-1.0), phase=Phase.SWEEP, t_phase=7,
                lost=3, short_done=True, best_area=0.2)
    back = StrategyState.from_vector(s.to_vector())
    assert back == s and isinstance(back.phase, Phase) and isinstance(back.t_phase, int)
    with pytest.raises(ValueError, match="expected"):
        StrategyState.from_vector(np.zeros(3))


def test_phases_follow_the_view(habits):
    h = replace(habits, short_axis=False)
    rng = np.random.default_rng(2)
    seen, none = (0.1, 0.5, 0.5), (0.0, 0.5, 0.5)
    s = initial_state(h)
    for t in range(5):  # not aligned yet: nothing moves
        s = strategy_step(s, seen, t, False, h, 0.1, rng)
    assert s.phase == Phase.ALIGN and s.f_cmd == h.f_align and (s.yaw, s.fan) == (0.0, 0.0)
    s = strategy_step(s, none, 5, True, h, 0.1, rng)
    assert s.phase == Phase.SEARCH and s.f_cmd == h.f_base and s.fan != 0.0
    for t in range(6, 9):  # the kidney shows for 3 frames: on to the long axis
        s = strategy_step(s, seen, t, True, h, 0.1, rng)
    assert s.phase == Phase.LONG_AXIS
    # The long-axis search remembers the yaw of the largest view: here the measured one.
    areas = np.concatenate([np.full(10, 0.1), [0.3], np.full(h.long_axis_T, 0.1)])
    for k, a in enumerate(areas[: h.long_axis_T + 1]):
        s = strategy_step(s, (a, 0.5, 0.5), 9 + k, True, h, 0.1, rng,
                          rendered_yaw=0.123 if a == 0.3 else s.yaw)
    assert s.phase == Phase.CENTRE and s.best_yaw == 0.123 and s.best_area == 0.3
    # Lost for more than LOST_FRAMES frames: search again around the current fan.
    for k in range(LOST_FRAMES + 1):
        s = strategy_step(s, none, 100 + k, True, h, 0.1, rng)
    assert s.phase == Phase.SEARCH and s.fan_centre == s.fan and s.lost == 0
