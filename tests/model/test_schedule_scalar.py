"""rate_scalar is rate, to the last bit, on every branch (the generating leader's fast path)."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np

from chua_mission.model.schedule import RateParams, rate, rate_scalar


def test_rate_scalar_equals_rate_bit_for_bit_on_every_branch():
    rng = random.Random(7)
    n = 0
    for start, sshape, brake, bshape in itertools.product(
            (0.0, 6.75), ("linear", "smooth"), (0.0, 7.7048), ("constant", "smooth")):
        p = RateParams(v0=1.5, kappa=0.5, B1=2.5, D=39.994, start_time=start,
                       start_shape=sshape, brake_distance=brake, brake_shape=bshape)
        for _ in range(400):
            t = rng.uniform(-1.0, 60.0)
            s = rng.choice([rng.uniform(0.0, 45.0), 39.994, 39.994 - 1e-12, 0.0])
            x1 = rng.uniform(-12.0, 12.0)
            want = rate(t, s, np.array([x1, x1]), p)[0]  # the array path the leader used
            got = rate_scalar(t, s, x1, p)
            assert got == want and math.copysign(1, got) == math.copysign(1, want), \
                (start, sshape, brake, bshape, t, s, x1, got, want)
            assert got == rate(t, s, x1, p)  # and the 0-d path
            n += 1
    assert n == 16 * 400
    p = RateParams(v0=1.5, kappa=0.5, B1=2.5, D=40.0)
    assert rate_scalar(1.0, 40.0, 0.3, p) == 0.0 == rate(1.0, 40.0, 0.3, p)  # stopped at D
    assert math.isnan(rate_scalar(1.0, 1.0, math.nan, p))
