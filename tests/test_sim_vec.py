"""make_vec_env: B scenes in worker processes give what one environment gives, seed for seed."""
import numpy as np

from softgpt_cli.sim.config import SimConfig
from softgpt_cli.sim.env import DoughEnv
from softgpt_cli.sim import make_vec_env

SIM = SimConfig(n_particles=600, lqt_points=2, horizon=2, surface_points=64, settle_time=0.01)
DOWN = np.array([0.0, -1.0, 0.0], np.float32)


def test_same_seeds_same_data_whatever_B():
    single = DoughEnv("knife", "ball", SIM)
    expected = []
    for seed in (10, 11):
        obs, _ = single.reset(seed=seed)
        frames = [obs["points"]]
        for _ in range(2):
            obs, r, *_ = single.step(DOWN)
            frames.append(obs["points"])
        expected.append((frames, r))
    single.close()
    vec = make_vec_env(("knife", "ball"), 2, SIM)
    assert vec.num_envs == 2 and vec.single_action_space.shape == (3,)
    obs, _ = vec.reset(seed=[10, 11])
    frames = [obs["points"]]
    for _ in range(2):
        obs, rewards, terminated, truncated, _ = vec.step(np.stack([DOWN, DOWN]))
        frames.append(obs["points"])
    vec.close()
    assert truncated.all() and not terminated.any()
    for i, (want, r) in enumerate(expected):
        for t in range(3):
            assert np.array_equal(frames[t][i], want[t]), (i, t)
        assert rewards[i] == r
