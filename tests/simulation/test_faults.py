"""Each observation fault changes exactly the features it should."""

import numpy as np
import pytest

from pipelines import features as F
from pipelines.simulation.faults import FaultConfig, FaultModel

IDX = {n: i for i, n in enumerate(F.STATE_NAMES)}
OBS = np.array([[120.0, 10.0, 12.0, 0.0, 1.0, 30.0, -2.0, 0.5],
                [60.0, 5.0, 20.0, 20.0, 0.0, 1000.0, 0.0, 0.0]])
IDS = ["a", "b"]


def _changed(cfg: FaultConfig, steps=1, obs=OBS) -> set[str]:
    fm = FaultModel(cfg, seed=1)
    out = None
    for k in range(steps):
        out = fm.apply(IDS, obs + k)  # the truth moves every step
    truth = obs + (steps - 1)
    return {n for n, i in IDX.items() if not np.allclose(out[:, i], truth[:, i])}


def test_no_fault_changes_nothing():
    assert _changed(FaultConfig()) == set()


def test_v2v_loss_sets_the_leader_defaults_only():
    assert _changed(FaultConfig(v2v_loss=True)) == {"dd", "dv", "da"}
    out = FaultModel(FaultConfig(v2v_loss=True)).apply(IDS, OBS)
    assert (out[:, IDX["dd"]] == 1000).all() and (out[:, IDX["dv"]] == 0).all() and (out[:, IDX["da"]] == 0).all()


def test_v2i_loss_sets_the_spat_defaults_only():
    assert _changed(FaultConfig(v2i_loss=True)) == {"t_cur", "t_next", "p_cur"}
    out = FaultModel(FaultConfig(v2i_loss=True)).apply(IDS, OBS)
    assert (out[:, [IDX["t_cur"], IDX["t_next"], IDX["p_cur"]]] == 0).all()


def test_delay_lags_the_v2x_features_by_k_steps():
    fm = FaultModel(FaultConfig(delay_steps=2))
    outs = [fm.apply(IDS, OBS + k) for k in range(4)]
    v2x = [IDX[n] for n in (*F.LEADER_FEATURES, *F.SPAT_FEATURES)]
    own = [IDX["d"], IDX["v"]]
    np.testing.assert_allclose(outs[3][:, v2x], (OBS + 1)[:, v2x])  # two steps old
    np.testing.assert_allclose(outs[3][:, own], (OBS + 3)[:, own])  # own sensors are current
    assert _changed(FaultConfig(delay_steps=2), steps=4) == {"t_cur", "t_next", "p_cur", "dd", "dv", "da"}


def test_packet_loss_holds_the_last_message_and_noise_touches_sensed_quantities():
    fm = FaultModel(FaultConfig(packet_loss=1.0))
    fm.apply(IDS, OBS)
    held = fm.apply(IDS, OBS + 5)
    v2x = [IDX[n] for n in (*F.LEADER_FEATURES, *F.SPAT_FEATURES)]
    np.testing.assert_allclose(held[:, v2x], OBS[:, v2x])
    assert _changed(FaultConfig(noise_std=0.5)) == {"d", "v", "dd", "dv"}
    with pytest.raises(ValueError):
        FaultModel(FaultConfig(packet_loss=1.5))
