"""The scene graph and the shifted dataset: tiny hand-built graphs, exact values."""
import math

import numpy as np
import pytest
import torch

from softgpt_cli.world import TOOL_INDEX, TOOLS
from softgpt_cli.worldmodel.graph import (MAX_TOOL_NODES, POSE_DIM, TOOL_FEATURES, ShiftedDataset,
                                          adjacency, gcn_norm, graph_features, make_batch,
                                          manipulator_nodes, propagation)
from softgpt_cli.worldmodel.synthetic import episode


def test_adjacency_is_links_and_reverses_without_self_loops():
    link = torch.tensor([1, 0, 1, 3])  # node 3 links to itself: not an edge
    A = adjacency(link)
    expected = torch.tensor([[0, 1, 0, 0], [1, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 0]], dtype=torch.float32)
    assert torch.equal(A, expected)
    assert adjacency(link.expand(5, 2, 4)).shape == (5, 2, 4, 4)


def test_gcn_norm_matches_hand_computed_kipf_welling():
    # path 0 - 1 - 2: A + I has degrees (2, 3, 2); entry ij = 1 / sqrt(d_i d_j)
    P = gcn_norm(adjacency(torch.tensor([1, 0, 1])))
    s6 = 1 / math.sqrt(6)
    expected = torch.tensor([[1 / 2, s6, 0], [s6, 1 / 3, s6], [0, s6, 1 / 2]])
    torch.testing.assert_close(P, expected)
    assert torch.equal(P, P.T)


def test_fast_propagation_equals_the_definition():
    link = torch.randint(0, 9, (4, 3, 9))
    link[0, 0, 2] = 2  # a self-link
    torch.testing.assert_close(propagation(link), gcn_norm(adjacency(link)))


@pytest.mark.parametrize("tool", list(TOOLS))
def test_manipulator_nodes_per_tool(tool):
    t = TOOLS[tool]
    pose = torch.zeros(1, POSE_DIM)
    pose[0, :3] = torch.tensor([0.5, 0.2, 0.4])
    pose[0, 3] = 1.0  # identity quaternion: the plates separate along world x
    if t.has_gap:
        pose[0, 7] = 0.1
    zero, one = torch.zeros(3), torch.ones(3)
    feats, mask = manipulator_nodes(pose, torch.tensor([TOOL_INDEX[tool]]), zero, one)
    assert feats.shape == (1, MAX_TOOL_NODES, TOOL_FEATURES)
    assert mask.tolist() == [[1.0] * t.n_nodes + [0.0] * (MAX_TOOL_NODES - t.n_nodes)]
    onehot = feats[0, 0, 9:]
    assert onehot.argmax().item() == TOOL_INDEX[tool] and onehot.sum().item() == 1
    if t.n_nodes == 2:
        torch.testing.assert_close(feats[0, 0, :3], torch.tensor([0.45, 0.2, 0.4]))
        torch.testing.assert_close(feats[0, 1, :3], torch.tensor([0.55, 0.2, 0.4]))
        assert feats[0, :, 8].tolist() == [-1.0, 1.0]  # plate side
        assert feats[0, 0, 7].item() == pytest.approx(0.1)  # gap
    else:
        torch.testing.assert_close(feats[0, 0, :3], pose[0, :3])
        assert feats[0, 0, 7].item() == 0 and feats[0, 0, 8].item() == 0


def test_shifted_dataset_pairs_state_with_next_pose():
    eps = [graph_features(episode("rolling-pin", "ball", T=6, K=8, seed=s), "rolling-pin") for s in range(2)]
    eps.append(graph_features(episode("dual-flats", "two-balls", T=3, K=8, seed=5), "dual-flats"))
    data = ShiftedDataset(eps, window=4)
    assert data.window == 4
    assert len(data) == (6 + 3) + (6 + 3) + (3 + 3)  # first steps -(L-1)..T-1 per episode
    b = data.batch(torch.arange(len(data)))
    assert b["skeleton"].shape == (24, 5, 8, 3) and b["next_pose"].shape == (24, 4, POSE_DIM)
    assert b["link"].dtype == torch.long and b["tool"].tolist()[-1] == TOOL_INDEX["dual-flats"]
    # window 4 of episode 0 starts at step 1: frames 1..5, next poses 2..5
    torch.testing.assert_close(b["skeleton"][4], torch.as_tensor(eps[0]["skeleton"][1:6]))
    torch.testing.assert_close(b["next_pose"][4], torch.as_tensor(eps[0]["pose"][2:6]))
    assert b["mask"][4].tolist() == [1, 1, 1, 1]
    # the short episode from step 1: 2 real steps, then padding (last frame repeated, masked)
    assert b["mask"][-2].tolist() == [1, 1, 0, 0] and b["contact"][-2, 2:].tolist() == [0, 0]
    torch.testing.assert_close(b["skeleton"][-2, 4], b["skeleton"][-2, 2])


def test_windows_put_every_step_at_every_position():
    """Short episodes still train every position of the window, and mid-episode frames sit at 0."""
    T, L = 3, 8
    ep = graph_features(episode("rolling-pin", "ball", T=T, K=8, seed=0), "rolling-pin")
    data = ShiftedDataset([ep], window=L)
    assert data.window == L  # not cut to the episode
    b = data.batch(torch.arange(len(data)))
    positions = {(int(w), int(p)) for w, p in b["mask"].nonzero()}
    for step in range(T):  # each real step appears once at each position 0..L-1
        where = [p for w, p in positions if int(data.index[w, 1]) + p == step]
        assert sorted(where) == list(range(L)), step
    # front padding (first step -2): the tool rests at its first pose on the first frame, masked
    w = int(((data.index[:, 1] == -2)).nonzero())
    assert b["mask"][w].tolist() == [0, 0, 1, 1, 1, 0, 0, 0]
    assert b["frame_mask"][w].tolist() == [0, 0, 1, 1, 1, 1, 0, 0, 0]
    first = torch.as_tensor(ep["skeleton"][0])
    for p in range(3):
        torch.testing.assert_close(b["skeleton"][w, p], first)
    torch.testing.assert_close(b["next_pose"][w, 0], torch.as_tensor(ep["pose"][0]))  # resting
    torch.testing.assert_close(b["next_pose"][w, 2], torch.as_tensor(ep["pose"][1]))  # the first real step


def test_pretraining_reaches_every_position_thinking_uses():
    """Positions past a short episode's end get gradient, so thinking from late states is trained."""
    from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig

    T, L = 3, 8
    eps = [graph_features(episode("knife", "cuboid", T=T, K=8, seed=s), "knife") for s in range(2)]
    data = ShiftedDataset(eps, window=L)
    torch.manual_seed(0)
    model = SoftGPT(SoftGPTConfig(hidden=8, layers=1, heads=2, window=L, n_object_nodes=8, decoder_hidden=8))
    torch.nn.init.normal_(model.head_out.weight)  # open the zero-initialised head so gradients flow back
    model(data.batch(torch.arange(len(data))))[0].backward()
    grad = model.wpe.weight.grad.abs().sum(-1)  # (L,): one row per position
    assert (grad > 0).all(), grad


def test_make_batch_pads_short_poses_and_shifts():
    B, L, K = 2, 3, 5
    pose = torch.arange(B * (L + 1) * 7, dtype=torch.float32).view(B, L + 1, 7)
    b = make_batch(torch.zeros(B, L + 1, K, 3), torch.zeros(B, L + 1, K),
                   torch.zeros(B, L + 1, K, dtype=torch.int16), pose, torch.tensor([0, 1]))
    assert b["next_pose"].shape == (B, L, POSE_DIM)
    torch.testing.assert_close(b["next_pose"][..., :7], pose[:, 1:])
    assert (b["next_pose"][..., 7] == 0).all() and b["mask"].shape == (B, L)


def test_synthetic_dynamics_respond_to_the_tool():
    e = episode("rolling-pin", "ball", T=20, K=30, seed=3)
    height = e["skeleton"][:, :, 1].max(1) - e["skeleton"][:, :, 1].min(1)
    assert e["contact"].any() and height[-1] < 0.8 * height[0]  # pressed flat
    assert np.all(np.diff(height) <= 1e-6)  # never grows back
    moved = np.abs(np.diff(e["skeleton"], axis=0)).max(axis=(1, 2))
    assert np.all(moved[~e["contact"]] < 1e-6)  # no contact: nothing changes


@pytest.mark.parametrize("mode", ["d4", "rotate"])
def test_scene_symmetry_moves_dough_and_tool_as_one_rigid_scene(mode):
    """Every tool's surface at the moved pose is the moved surface (signed distances of moved points
    agree), the dough keeps its shape, the workspace maps to itself under d4, and both the turn and
    the mirror are drawn."""
    from softgpt_cli.worldmodel.graph import scene_symmetry
    rng = np.random.default_rng(0)
    B, L, K = 64, 3, 5
    for name, tool in TOOLS.items():
        pose = np.zeros((B, L + 1, POSE_DIM), np.float32)
        pose[..., :3] = rng.uniform(0.15, 0.85, (B, L + 1, 3))
        q = rng.normal(size=(B, L + 1, 4))
        pose[..., 3:7] = q / np.linalg.norm(q, axis=-1, keepdims=True)
        pose[..., 7] = rng.uniform(0.05, 0.3, (B, L + 1))
        skel = rng.uniform(0.3, 0.7, (B, L + 1, K, 3)).astype(np.float32)
        batch = make_batch(skel, np.full((B, L + 1, K), 0.02), np.zeros((B, L + 1, K), int), pose,
                           np.full(B, TOOL_INDEX[name]))
        moved = scene_symmetry(batch, mode, torch.Generator().manual_seed(1))
        assert torch.equal(moved["radius"], batch["radius"]) and torch.equal(moved["link"], batch["link"])
        d = lambda s: torch.cdist(s.flatten(0, 1), s.flatten(0, 1))  # noqa: E731
        torch.testing.assert_close(d(moved["skeleton"]), d(batch["skeleton"]), atol=1e-5, rtol=0)
        assert (moved["next_pose"][..., 3] >= 0).all()
        old, new = batch["next_pose"].numpy(), moved["next_pose"].numpy()
        # the moved skeleton points against the moved tool: the same signed distances
        for b in range(0, B, 7):
            i = rng.integers(L)
            pts, pts_moved = batch["skeleton"][b, i + 1].numpy(), moved["skeleton"][b, i + 1].numpy()
            # the tool as a whole (a mirror swaps the dual flats' two plates)
            np.testing.assert_allclose(tool.sdf(new[b, i, :tool.pose_dim], pts_moved).min(0),
                                       tool.sdf(old[b, i, :tool.pose_dim], pts).min(0), atol=1e-5)
    if mode == "d4":  # quarter turns and the mirror keep the square workspace [0.1, 0.9]^2
        xz = moved["next_pose"][..., [0, 2]]
        assert xz.min() >= 0.15 - 1e-5 and xz.max() <= 0.85 + 1e-5
        assert not torch.equal(moved["skeleton"], batch["skeleton"])
    assert torch.equal(scene_symmetry(batch, "none", torch.Generator())["skeleton"], batch["skeleton"])
