"""Profiles: one object per scale, chosen by name or $ILSG_PROFILE."""

import dataclasses

import pytest

from pipelines.profiles import PROFILES, get_profile


def test_profile_is_chosen_by_argument_then_environment_then_default(monkeypatch):
    assert get_profile().name == "quick"
    monkeypatch.setenv("ILSG_PROFILE", "smoke")
    assert get_profile().name == "smoke"
    assert get_profile("paper").name == "paper"


def test_unknown_profile_names_the_known_ones():
    with pytest.raises(ValueError, match="known profiles: paper, quick, smoke"):
        get_profile("huge")


def test_profiles_grow_in_scale_and_paper_matches_the_paper():
    assert PROFILES["smoke"].synth_minutes < PROFILES["quick"].synth_minutes < PROFILES["paper"].synth_minutes
    assert PROFILES["paper"].synth_minutes == 60  # the paper's 60 minutes of recording
    # The paper's sizes: 100 trials x 5 seeds, 250 epochs x 200 steps.
    paper = PROFILES["paper"]
    assert (paper.tune_trials, paper.train_seeds, paper.tune_epochs, paper.tune_steps_per_epoch) == (100, 5, 250, 200)
    assert paper.train_steps == paper.tune_epochs * paper.tune_steps_per_epoch
    # Every size is positive and never shrinks from smoke to quick to paper.
    sizes = [f.name for f in dataclasses.fields(paper) if f.name not in ("name", "synth_seed")]
    for name in sizes:
        values = [getattr(PROFILES[p], name) for p in ("smoke", "quick", "paper")]
        if isinstance(values[0], tuple):  # grids: never fewer points
            assert values[0] and [len(v) for v in values] == sorted(len(v) for v in values), name
        else:
            assert values[0] > 0 and values == sorted(values), name
    assert paper.mprs == (0.0, 0.25, 0.5, 0.75, 1.0) and paper.decision_samples == 10_000  # §5.3, §5.6
    for p in PROFILES.values():
        assert set(p.as_dict()) == {f.name for f in dataclasses.fields(p)}
