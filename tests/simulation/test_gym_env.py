"""The gymnasium environment passes gymnasium's checker and gives the MDP's rewards."""

import numpy as np
from gymnasium.utils.env_checker import check_env

from pipelines import features as F
from pipelines.simulation.gym_env import SpeedGuidanceEnv
from pipelines.rewards import RewardConfig


def test_env_passes_the_checker_and_reaches_the_stop_line(session_root):
    env = SpeedGuidanceEnv(home=str(session_root.home), max_steps=120)
    try:
        check_env(env, skip_render_check=True)
        obs, _ = env.reset(seed=5)
        again, _ = env.reset(seed=5)
        np.testing.assert_array_equal(obs, again)  # deterministic per seed
        # It departs at 0 m/s, but IDM drives it to the control zone (the drone's field of view here)
        # and the episode starts there: entering at speed, as the drivers in the data do.
        zone = env.site.view_distance_m
        assert obs.shape == (len(F.STATE_NAMES),) and zone - 7.5 < obs[0] <= zone and obs[1] > 5.0
        total, done, steps, info, led = 0.0, False, 0, {}, 0
        while not done:
            obs, r, term, trunc, info = env.step(np.array([F.ACTION_HIGH], dtype=np.float32))
            total += r
            steps += 1
            led += int(obs[F.STATE_NAMES.index("dd")] < 1000)
            done = term or trunc
        assert led > 0, "in medium traffic the ego follows someone on the approach at some point"
        assert term, "full throttle under the shield reaches the stop line within 60 s"
        # The reward is the MDP's: its parts add up with the default weights.
        cfg = RewardConfig()
        assert abs(info["r_e"] * cfg.w1 + info["r_u"] * cfg.w2 + info["r_s"] * cfg.w3 + info["r_slow"]
                   - r) < 1e-9
        assert total > 0
    finally:
        env.close()


def test_the_first_observation_lies_in_the_datasets_support(session_root, small_dataset):
    """The ego is handed over where the data begins: its first state is one the data covers."""
    from pipelines.simulation.scenario import ScenarioConfig

    ds = small_dataset
    support, zone = ds.manifest["support"], ds.manifest["control_zone"]
    assert zone["start_m"] == support["d"][1] <= zone["site_view_m"]
    env = SpeedGuidanceEnv(ScenarioConfig(mpr=0.0, duration_s=3600.0, zone_start_m=zone["start_m"]),
                           home=str(session_root.home), max_steps=10)
    try:
        for seed in range(3):
            obs, _ = env.reset(seed=seed)
            for f in ("d", "v"):
                lo, hi = support[f]
                assert lo <= obs[F.STATE_NAMES.index(f)] <= hi, (f, obs, support[f])
    finally:
        env.close()
