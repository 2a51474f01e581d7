"""Every random stream comes from softgpt_cli/seeds.py, and no two streams can meet."""
import itertools

import numpy as np
import pytest

from softgpt_cli import seeds
from softgpt_cli.errors import UserError
from softgpt_cli.world import TABLE1, cells

SHARDS = 64  # explore --shard I/N and --ray --shards N
BANK_SEEDS = 100
EPISODES = 10**5
RUN_SEEDS = 100


def reachable() -> dict[str, dict[str, range]]:
    """What the recipes can reach, per stream and part: Table 1 at scale 1.0 (an explorer episode
    records at least one contact sample, so a cell has at most its sample count of episodes, and
    EPISODES covers blow-ups and episode-count runs), 64 shards, 100 bank seeds, 10^5 episodes."""
    per_cell = max(max(TABLE1.values()), EPISODES)
    return {
        "explore": {"seed": range(RUN_SEEDS), "shard": range(SHARDS), "cell": range(len(cells())),
                    "episode": range(per_cell)},
        "explore-agent": {"seed": range(RUN_SEEDS), "shard": range(SHARDS), "cell": range(len(cells()))},
        "goal-train": {"seed": range(BANK_SEEDS), "index": range(EPISODES)},
        "goal-test": {"seed": range(BANK_SEEDS), "index": range(EPISODES)},
        "finetune": {"seed": range(RUN_SEEDS), "episode": range(EPISODES)},
        "evaluate": {"seed": range(RUN_SEEDS), "episode": range(EPISODES)},
        "demo": {"seed": range(RUN_SEEDS), "index": range(EPISODES)},
        "solve": {"seed": range(RUN_SEEDS), "index": range(EPISODES)},
        "goal-head": {"seed": range(RUN_SEEDS), "index": range(EPISODES)},
    }


def test_every_stream_the_code_has_is_enumerated():
    assert set(reachable()) == set(seeds.STREAMS)


def test_no_two_streams_meet_on_what_the_recipes_can_reach():
    # a seed is monotone in each of its parts (bit fields), so a stream's reachable seeds lie in
    # [seed(all parts at their least), seed(all at their most)]: the intervals must not overlap
    spans = {}
    for stream, parts in reachable().items():
        lo = seeds.seed(stream, **{k: r.start for k, r in parts.items()})
        hi = seeds.seed(stream, **{k: r.stop - 1 for k, r in parts.items()})
        spans[stream] = (lo, hi)
        assert 0 <= lo <= hi < 2**63  # an int64 attribute in the files
    for (a, (alo, ahi)), (b, (blo, bhi)) in itertools.combinations(spans.items(), 2):
        assert ahi < blo or bhi < alo, (a, b)


def test_within_a_stream_different_parts_give_different_seeds():
    rng = np.random.default_rng(0)
    for stream, parts in reachable().items():
        corners = [dict(zip(parts, c)) for c in itertools.product(*[(r.start, r.stop - 1) for r in parts.values()])]
        drawn = [{k: int(rng.integers(r.start, r.stop)) for k, r in parts.items()} for _ in range(2000)]
        made = {}
        for p in corners + drawn:
            s = seeds.seed(stream, **p)
            assert seeds.parts_of(s) == (stream, p)  # the seed gives its parts back: nothing is lost
            assert made.setdefault(s, p) == p


def test_the_collision_of_the_old_formulas_is_gone():
    # explore seed 0, shard 3, cell 0, episode i was 3e7 + i: goal_seed("train", 0, i)
    from softgpt_cli.sim.goals import goal_seed

    for i in range(100):
        assert seeds.seed("explore", seed=0, shard=3, cell=0, episode=i) != goal_seed("train", 0, i)
        assert seeds.seed("explore", seed=0, shard=4, cell=0, episode=i) != goal_seed("test", 0, i)
        assert seeds.seed("explore", seed=0, shard=1, cell=0, episode=i) != seeds.seed("finetune", seed=0, episode=i)


def test_an_episodes_child_streams_differ_from_its_start_stream_and_each_other():
    s = seeds.seed("finetune", seed=0, episode=0)
    start = np.random.default_rng(s).random(8)
    actions = seeds.child(s, "actions").random(8)
    params = seeds.child(s, "params").random(8)
    assert not np.allclose(start, actions) and not np.allclose(actions, params)
    assert np.array_equal(seeds.child(s, "actions").random(8), actions)  # and they repeat


def test_out_of_range_parts_are_one_clear_error():
    with pytest.raises(UserError, match=r"episode = 16777216 is out of range for the finetune seeds"):
        seeds.seed("finetune", seed=0, episode=2**24)
    with pytest.raises(UserError, match=r"--seed must be in \[0, 65535\], got -1"):
        seeds.check_seed(-1)
    with pytest.raises(TypeError):
        seeds.seed("finetune", seed=0)


def test_a_seed_out_of_range_on_the_command_line_exits_2(tmp_path):
    from click.testing import CliRunner

    from softgpt_cli.cli import cli

    res = CliRunner().invoke(cli, ["explore", "--tool", "knife", "--shape", "ball", "--seed", "70000",
                                   "-o", str(tmp_path / "x.h5")])
    assert res.exit_code == 2 and "--seed must be in [0, 65535], got 70000" in res.stderr
    assert not list(tmp_path.iterdir())
