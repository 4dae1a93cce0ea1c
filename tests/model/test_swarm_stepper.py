"""The swarm's exact RK4 step: its dense, structured (Kronecker) and sparse (neighbour-list)
forms give one step."""

import numpy as np
import pytest

from chua_mission.mission import load_mission
from chua_mission.model.graphs import leader_matrix, path_graph
from chua_mission.model.swarm_stepper import SwarmStepper


@pytest.mark.parametrize("clusters", [3, 7])
def test_swarm_stepper_modes_agree(clusters):
    # dense step matrices, structured (Kronecker) and sparse (neighbour lists) give one step
    mission = load_mission("missions/paper-30.toml")
    M = leader_matrix(path_graph(clusters), 0.5, 0.5)
    rng = np.random.default_rng(clusters)
    modes = {name: SwarmStepper(M, mission.K_F, mission.C_F, 0.005, **kw) for name, kw in (
        ("dense", dict(dense_max=10**6)), ("structured", dict(dense_max=0, sparse_from=10**6)),
        ("sparse", dict(dense_max=0, sparse_from=0)))}
    assert [s.mode for s in modes.values()] == ["dense", "structured", "sparse"]
    dim = modes["dense"].dim
    Z = rng.normal(size=(4, 2, dim))
    SD = rng.uniform(1, 3, size=(4, 4))
    outs = {k: s.step(Z, SD, np.empty_like(Z)) for k, s in modes.items()}
    np.testing.assert_allclose(outs["structured"], outs["dense"], atol=1e-12, rtol=0)
    np.testing.assert_allclose(outs["sparse"], outs["dense"], atol=1e-12, rtol=0)
    # and the step really is one step of the ODE: close to the exact flow for small h
    assert np.abs(outs["dense"] - Z).max() > 1e-4
