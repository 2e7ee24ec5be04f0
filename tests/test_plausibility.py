"""The cloud's plausibility checks of many detections at once against one at a time."""

from __future__ import annotations

import math
import random

import numpy as np

from cloud_agent.plausibility import Plausibility, PlausibilityConfig
from common.messages import OBJECT_CLASSES


def test_many_detections_at_once_pass_and_count_as_one_by_one():
    anchors = np.array([[0.0, 0.0], [30.0, 40.0]])  # radius 50 + the margin
    rng = random.Random(3)
    one, many = Plausibility(anchors, PlausibilityConfig()), Plausibility(anchors, PlausibilityConfig())
    r = one.radius_m
    xs, ys, speeds, classes = [], [], [], []
    for _ in range(2000):
        angle = rng.uniform(0, 2 * math.pi)
        dist = rng.choice([rng.uniform(0, 2 * r), r, math.nextafter(r, 0), math.nextafter(r, 2 * r)])
        x, y = dist * math.cos(angle), dist * math.sin(angle)
        if rng.random() < 0.02:
            x = rng.choice([math.nan, math.inf])
        xs.append(x)
        ys.append(y)
        speeds.append(rng.uniform(0, 80))
        classes.append(rng.choice(OBJECT_CLASSES))
    want = [one.detection(x, y, s, c) is None for x, y, s, c in zip(xs, ys, speeds, classes)]
    got = many.detections_ok(np.array(xs), np.array(ys), np.array(speeds), classes)
    assert got.tolist() == want
    assert many.marked == one.marked and set(one.marked) == {"implausible_position", "implausible_speed"}
