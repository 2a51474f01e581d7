"""make_vec_env and Scenes: B scenes in worker processes give what one environment gives, seed for seed."""
from dataclasses import replace

import numpy as np

from softgpt_cli.sim.config import SimConfig
from softgpt_cli.sim.env import DoughEnv
from softgpt_cli.sim import make_vec_env
from softgpt_cli.sim.vec import Episode, Scenes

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


class Fixed(Episode):
    """Pushes down for ``length`` steps, then ends itself; keeps the clouds it saw."""

    def __init__(self, seed: int, length: int):
        super().__init__(seed)
        self.length = length

    def start(self, obs, info, extra):
        self.frames = [obs["points"]]

    def act(self, obs, t):
        assert t == len(self.frames) - 1  # the episode's own step count, not the scene's
        return DOWN

    def record(self, obs, reward, terminated, truncated, info, extra):
        self.frames.append(obs["points"])
        return len(self.frames) - 1 >= self.length


def test_a_scene_whose_episode_ends_takes_the_next_and_the_data_stays_the_same():
    sim = replace(SIM, horizon=3)
    lengths = (1, 3, 1, 2)
    runs, steps = {}, {}
    for B in (1, 2):
        episodes = [Fixed(20 + i, n) for i, n in enumerate(lengths)]
        with Scenes(("knife", "ball"), B, sim) as scenes:
            calls = []
            step = scenes.vec.step
            scenes.vec.step = lambda a: calls.append(1) or step(a)
            scenes.run(episodes)
        runs[B], steps[B] = episodes, len(calls)
    assert steps[1] == sum(lengths)
    # batches of two in lockstep would take max(1, 3) + max(1, 2) = 5 steps; refilled: 4
    assert steps[2] == 4
    for a, b in zip(runs[1], runs[2]):
        assert len(a.frames) == len(b.frames) == a.length + 1
        for x, y in zip(a.frames, b.frames):
            assert np.array_equal(x, y)


class StartRead(Fixed):
    """Reads the tool pose at every step and the shape's parameters at the start only."""

    reads, start_reads = ("pose",), ("shape_params",)

    def start(self, obs, info, extra):
        super().start(obs, info, extra)
        self.extras = [extra]

    def record(self, obs, reward, terminated, truncated, info, extra):
        self.extras.append(extra)
        return super().record(obs, reward, terminated, truncated, info, extra)


def test_start_reads_reach_the_start_only_and_cost_one_call_per_start():
    episodes = [StartRead(30 + i, n) for i, n in enumerate((2, 1, 2))]
    with Scenes(("knife", "ball"), 2, SIM) as scenes:
        names = []
        call = scenes.vec.call
        scenes.vec.call = lambda name, *a: names.append(name) or call(name, *a)
        scenes.run(episodes)
    for ep in episodes:
        assert set(ep.extras[0]) == {"pose", "shape_params"} and ep.extras[0]["shape_params"]["shape"] == "ball"
        assert all(set(e) == {"pose"} for e in ep.extras[1:]) and len(ep.extras) == ep.length + 1
    assert names.count("shape_params") == 2  # two refills: episodes 0 and 1 together, then episode 2
