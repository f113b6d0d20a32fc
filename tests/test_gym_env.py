"""The gymnasium environment passes gymnasium's checker and gives the MDP's rewards."""

import numpy as np
from gymnasium.utils.env_checker import check_env

from pipelines import features as F
from pipelines.gym_env import SpeedGuidanceEnv
from pipelines.rewards import RewardConfig


def test_env_passes_the_checker_and_reaches_the_stop_line(session_root):
    env = SpeedGuidanceEnv(home=str(session_root.home), max_steps=120)
    try:
        check_env(env, skip_render_check=True)
        obs, _ = env.reset(seed=5)
        again, _ = env.reset(seed=5)
        np.testing.assert_array_equal(obs, again)  # deterministic per seed
        assert obs.shape == (len(F.STATE_NAMES),) and obs[1] < 1.0  # departs at 0 m/s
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
