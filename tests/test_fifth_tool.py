"""A fifth tool, defined here alone, works through the simulator and the world model.

The toy tool is a flat press plate (one box, moved by translation). Registering
it is all it takes: no project file names it, and the engine only sees a box.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from softgpt_cli import world
from softgpt_cli.sim.config import SimConfig
from softgpt_cli.tools.base import Primitive, Tool


class PressPlate(Tool):
    name = "press-plate"
    description = "one flat plate pressed down on the dough; translation"
    # 6 cm thick at grid 32 (two cells), wider than the ball: it flattens rather than cuts
    primitives = (Primitive("box", (0.14, 0.03, 0.14)),)
    action_dim = 3
    shapes = ("ball",)


TINY = SimConfig(n_particles=300, grid=32, lqt_points=3, horizon=4, surface_points=64,
                 randomize=False, yield_stress=20.0)


@pytest.fixture
def plate():
    tool = world.register_tool(PressPlate)
    yield tool
    world.unregister_tool(PressPlate.name)


def test_the_press_plate_presses_the_dough(plate):
    from softgpt_cli.sim.env import DoughEnv

    assert world.valid_shapes("press-plate") == ["ball"] and world.TOOL_INDEX["press-plate"] == 4
    env = DoughEnv("press-plate", "ball", TINY)
    try:
        obs, _ = env.reset(seed=0)
        top0 = env.particles()[:, 1].max()
        scale = plate.action_scale(TINY.move_scale, TINY.rotate_scale, TINY.gap_scale)
        contact = False
        for _ in range(3):
            before = env.pose()
            obs, reward, terminated, _, info = env.step(np.array([0.0, -1.0, 0.0]))
            assert not info["blowup"] and env.observation_space.contains(obs)
            expected = before.copy()
            expected[1] = max(before[1] - TINY.move_scale, plate.primitives[0].size[1] + 3 / 32)
            np.testing.assert_allclose(env.pose(), expected, atol=1e-6)  # translation, floor-clipped
            contact |= bool(info["contact"])
        assert np.allclose(scale, 0.05) and contact
        assert env.particles()[:, 1].max() < top0 - 0.02  # pressed flatter
        assert env.particles()[:, 1].max() < env.pose()[1] - 0.03 + 1 / 32  # and kept under the plate
    finally:
        env.close()


def test_the_world_model_builds_its_graph_and_imagines_with_it(plate):
    from softgpt_cli.worldmodel.graph import make_batch, manipulator_nodes
    from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig
    from softgpt_cli.worldmodel.train import make_optimizer, train_step

    torch.manual_seed(0)
    model = SoftGPT(SoftGPTConfig(hidden=16, layers=1, heads=2, window=4, n_object_nodes=6))
    assert model.config.n_tools == 5
    for p in (*model.scene_readout.parameters(), *model.head_out.parameters()):  # not persistence: see the tool
        torch.nn.init.normal_(p, std=0.3)
    tid = world.TOOL_INDEX["press-plate"]
    pose = torch.tensor([[0.5, 0.3, 0.45, 1.0, 0.0, 0.0, 0.0, 0.0]])
    feats, mask = manipulator_nodes(pose, torch.tensor([tid]), torch.zeros(3), torch.ones(3),
                                    model.config.n_tools, model.config.tool_nodes)
    assert mask.tolist() == [[1.0, 0.0]] and feats.shape[-1] == model.config.tool_features
    torch.testing.assert_close(feats[0, 0, :3], pose[0, :3])  # one node at the plate's centre
    assert feats[0, 0, 9:].argmax().item() == tid

    B, L, K = 2, 3, 6
    skel = torch.rand(B, L + 1, K, 3)
    link = torch.randint(0, K, (B, L + 1, K))
    poses = pose[:, :7].expand(B, L + 1, 7).clone()
    poses[:, :, 1] -= torch.linspace(0, 0.1, L + 1)  # the plate goes down
    batch = make_batch(skel, torch.rand(B, L + 1, K) * 0.05, link, poses, torch.full((B,), tid))
    logs = train_step(model, batch, make_optimizer(model, 1e-3, 0.0))
    assert np.isfinite(logs["losses/total"])

    model.eval()
    eps = model.state_embedding(skel[:, 0], batch["radius"][:, 0], link[:, 0])
    nxt, hist = model.imagine(eps, link[:, 0], batch["next_pose"][:, 0], tid)
    low = batch["next_pose"][:, 0].clone()
    low[:, 1] -= 0.2
    other, _ = model.imagine(eps, link[:, 0], low, tid)
    assert nxt.shape == (B, model.latent_dim) and hist.shape == (B, 1, 16) and torch.isfinite(nxt).all()
    assert not torch.allclose(nxt, other)  # where the plate is changes the imagined state
