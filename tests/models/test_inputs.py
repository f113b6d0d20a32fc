"""What the networks read: the support guard, the leader-gap encoding, and old checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from models.crr import CRR, CRRConfig
from models.inputs import GAP_CLIP_M, NetworkInput
from pipelines import features as F

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
FEATURES = tuple(F.STATE_NAMES)
I = {f: i for i, f in enumerate(FEATURES)}


def _training_states(n: int = 500, seed: int = 0) -> np.ndarray:
    """States like the data's: d 0–200 m, v 0–15 m/s, a leader in 60 % of them (else dd = 1000)."""
    rng = np.random.default_rng(seed)
    s = np.zeros((n, len(FEATURES)))
    s[:, I["d"]] = rng.uniform(0, 200, n)
    s[:, I["v"]] = rng.uniform(0, 15, n)
    s[:, I["t_cur"]] = rng.uniform(0, 55, n)
    s[:, I["p_cur"]] = rng.integers(0, 2, n)
    s[:, I["t_next"]] = np.where(s[:, I["p_cur"]] == 1, 0.0, rng.uniform(0, 60, n))
    lead = rng.random(n) < 0.6
    s[:, I["dd"]] = np.where(lead, rng.gamma(2.0, 8.0, n), F.NO_LEADER["dd"])
    s[:, I["dv"]] = np.where(lead, rng.normal(0, 2, n), 0.0)
    s[:, I["da"]] = np.where(lead, rng.normal(0, 1, n), 0.0)
    return s


def test_states_outside_the_support_are_clipped_into_it_and_counted():
    train = _training_states()
    inputs = NetworkInput.fit(FEATURES, train, None)
    assert inputs.support["d"] == [train[:, I["d"]].min(), train[:, I["d"]].max()]
    far = train[:3].copy()
    far[0, I["d"]] = 395.0  # where SUMO used to hand a departing CAV over: beyond the drone's view
    far[1, I["v"]] = -1.0
    assert inputs.out_of_support(far).tolist() == [True, True, False]
    assert not inputs.out_of_support(train).any()
    clipped = far.copy()
    clipped[0, I["d"]] = inputs.support["d"][1]
    clipped[1, I["v"]] = inputs.support["v"][0]
    x = torch.as_tensor(far, dtype=torch.float32)
    torch.testing.assert_close(inputs.encode(x), inputs.encode(torch.as_tensor(clipped, dtype=torch.float32)))
    # A policy acts on the clipped state, and tells which states it clipped.
    model = CRR(CRRConfig(seeds=(0,), hidden=(16,)), inputs)
    np.testing.assert_array_equal(model.act(far), model.act(clipped))
    assert model.out_of_support(far).tolist() == [True, True, False]


def test_the_network_reads_real_gaps_and_a_has_leader_flag():
    train = _training_states()
    inputs = NetworkInput.fit(FEATURES, train, None)
    assert inputs.columns == (*FEATURES, "has_leader") and inputs.dim == len(FEATURES) + 1
    enc = inputs.encode(torch.as_tensor(train, dtype=torch.float32)).numpy()
    assert abs(enc.mean(axis=0)).max() < 1e-4 and np.allclose(enc.std(axis=0), 1.0, atol=1e-3)  # standardised
    lead = train[:, I["dd"]] < F.NO_LEADER["dd"]
    flag = enc[:, -1]
    assert (flag[lead] > 0).all() and (flag[~lead] < 0).all()
    # Gaps of 5 m and 25 m lie 20 m / std apart; standardised raw (1000 m mixed in) they would be squeezed.
    dd_std = inputs.std[I["dd"]]
    raw_std = train[:, I["dd"]].std()
    assert dd_std < GAP_CLIP_M and raw_std / dd_std > 5
    # No leader and a leader beyond the clip differ only in the flag.
    pair = train[:2].copy()
    pair[0, I["dd"]], pair[1, I["dd"]] = F.NO_LEADER["dd"], 150.0
    pair[1, [I["dv"], I["da"]]] = pair[0, [I["dv"], I["da"]]]
    pair[1, :I["dd"]] = pair[0, :I["dd"]]
    e = inputs.encode(torch.as_tensor(pair, dtype=torch.float32)).numpy()
    assert np.allclose(e[0, :-1], e[1, :-1]) and e[0, -1] != e[1, -1]


def test_the_encoding_round_trips_through_the_checkpoint(tmp_path):
    inputs = NetworkInput.fit(FEATURES, _training_states(), None)
    model = CRR(CRRConfig(seeds=(0, 1), hidden=(16,)), inputs)
    back = CRR.load(model.save(tmp_path / "m.pt"))
    assert back.inputs == inputs
    states = _training_states(20, seed=1)
    np.testing.assert_array_equal(back.act(states), model.act(states))


def test_a_format_1_checkpoint_loads_unguarded_and_acts_as_it_did():
    """tests/fixtures/crr_format1.pt was written by the code before network inputs (format 1):
    features, mean and std only. It loads, reads dd raw, clips nothing and acts as it did then."""
    from models import load_checkpoint

    old = load_checkpoint(FIXTURES / "crr_format1.pt")
    assert old.inputs.support is None and old.inputs.columns == FEATURES
    x = np.array([[150.0, 12.0, 20.0, 0.0, 1.0, 30.0, -1.0, 0.0], [10.0, 0.0, 5.0, 5.0, 0.0, 1000.0, 0.0, 0.0]],
                 dtype=np.float32)
    # The actions the format-1 code gave for these states when the fixture was written.
    np.testing.assert_allclose(old.act(x), [[2.284695625305176, -4.5], [-4.4786176681518555, -4.5]], atol=1e-6)
    assert not old.out_of_support(x * 100).any()


def test_a_support_must_name_every_feature():
    with pytest.raises(ValueError, match="no bounds"):
        NetworkInput.fit(("d", "v"), np.zeros((3, 2)), {"d": [0.0, 1.0]})
