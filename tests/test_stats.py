"""The one percentile and the per-stage tick times."""

from __future__ import annotations

import itertools
import math

import numpy as np

from common.stats import StageTimes, percentile


def test_percentile_interpolates_between_the_nearest_ranks():
    assert percentile([4.0, 1.0, 3.0, 2.0], 50) == 2.5  # the mean of the middle two
    assert percentile([1.0, 2.0, 3.0], 50) == 2.0
    assert percentile([0.0, 10.0], 90) == 9.0
    assert percentile(range(101), 99) == 99.0
    xs = np.random.default_rng(3).normal(size=57)
    assert percentile(xs, 37) == float(np.percentile(xs, 37))
    assert math.isnan(percentile([], 50))


def test_stage_times_are_off_without_a_timer_and_keep_one_second():
    st = StageTimes()
    st.start(0)
    st.lap("a")
    assert st.last_second_ms() == {}  # no timer: nothing read, nothing kept
    clock = itertools.count()  # 1 s per reading
    st.timer = lambda: float(next(clock))
    for tick in range(5):
        st.start(tick * 400_000_000)
        st.lap("a")
        st.lap("b")
    # ticks at 0, 0.4, 0.8, 1.2, 1.6 s: the last second holds the last three
    assert st.last_second_ms() == {"a": [1000.0] * 3, "b": [1000.0] * 3}


def test_the_cloud_core_times_its_stages_once_given_a_timer():
    from cloud_agent.core import CloudCore
    from common.scenario import load_scenario

    core = CloudCore(load_scenario("occluded-pedestrian"))
    core.tick(1_000_000_000)
    assert core.stages.last_second_ms() == {}
    clock = itertools.count()
    core.stages.timer = lambda: float(next(clock))
    core.tick(1_100_000_000)
    assert core.stages.last_second_ms() == {k: [1000.0] for k in ("to_site_frame", "associate", "remove_egos",
                                                                   "risk", "plan_all")}
