"""The ideal simulation records follower velocities (used by the check) exactly."""

import numpy as np

from chua_mission.mission import load_mission
from chua_mission.model.direct import simulate_direct
from chua_mission.model.simulation import simulate
from chua_mission.model.trials import draw_ensemble


def test_recorded_follower_velocities_match_the_direct_transcription():
    m = load_mission("missions/paper-30.toml")
    init, _ = draw_ensemble(m, 2)
    res = simulate(m, init, T=1.0, record_every=20)
    direct = simulate_direct(m, init, 1.0)
    np.testing.assert_allclose(res.follower_vel, direct["follower_vel"][:, ::20], atol=1e-9)
    assert res.select(slice(0, 1)).follower_vel.shape[0] == 1
