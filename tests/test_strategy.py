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


def test_fan_centring_settles_on_the_largest_plane(habits):
    """With ``fan_centre_T`` the centring phase fans ±span about where the search stopped and
    settles on the (measured) fan of the largest kidney view, then sweeps about it."""
    h = replace(habits, fan_centre_T=50, fan_centre_span=np.radians(12.0), short_axis=False)
    rng = np.random.default_rng(3)
    fan0, peak = np.radians(-8.0), np.radians(1.5)  # the search stopped 9.5° off the centre
    s = replace(initial_state(h), phase=Phase.CENTRE, t_phase=0, fan=fan0, fan_centre=fan0,
                f_cmd=h.f_base)
    lag = np.radians(2.0)  # the robot's fan trails the command
    fans = []
    for t in range(h.fan_centre_T):
        measured = s.fan - lag * np.sign(np.cos(np.pi * t / h.fan_centre_T))
        area = 0.12 * np.exp(-((measured - peak) / np.radians(6.0)) ** 2)  # kidney off-centre
        s = strategy_step(s, (area, 0.5, 0.5), 100 + t, True, h, 0.1, rng, rendered_fan=measured)
        fans.append(s.fan)
        assert s.phase == Phase.CENTRE and s.lost == 0  # fanning past the edge is not losing it
    assert max(fans) == pytest.approx(fan0 + h.fan_centre_span, abs=np.radians(0.5))
    assert min(fans) == pytest.approx(fan0 - h.fan_centre_span, abs=np.radians(0.5))
    assert s.best_fan == pytest.approx(peak, abs=np.radians(1.0))  # the measured fan's peak
    assert s.fan == pytest.approx(s.best_fan, abs=np.radians(0.5))
    for t in range(h.centre_T + 1):  # it holds that plane for the centring time, then sweeps it
        s = strategy_step(s, (0.12, 0.5, 0.5), 200 + t, True, h, 0.1, rng)
    assert s.phase == Phase.SWEEP and s.fan_centre == pytest.approx(s.best_fan, abs=np.radians(0.5))


def test_without_fan_centring_the_centring_phase_keeps_its_fan(habits):
    """``fan_centre_T = 0`` (the data set's sonographer): CENTRE holds the search's fan."""
    assert habits.fan_centre_T == 0
    assert sample_habits(SonographerConfig(fan_centre_s=5.0), np.random.default_rng(0), 21.0,
                         40.0) == replace(habits, fan_centre_T=50)
    s = replace(initial_state(habits), phase=Phase.CENTRE, fan=0.1, f_cmd=habits.f_base)
    rng = np.random.default_rng(4)
    for t in range(habits.centre_T + 1):
        s = strategy_step(s, (0.1, 0.5, 0.5), t, True, habits, 0.1, rng)
    assert s.phase == Phase.SWEEP and s.fan_centre == 0.1
