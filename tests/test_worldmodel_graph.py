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
    assert len(data) == 3 + 3 + 1  # starts 0..T-L per episode, one padded window for T < L
    b = data.batch(torch.arange(len(data)))
    assert b["skeleton"].shape == (7, 5, 8, 3) and b["next_pose"].shape == (7, 4, POSE_DIM)
    assert b["link"].dtype == torch.long and b["tool"].tolist()[-1] == TOOL_INDEX["dual-flats"]
    # window 1 of episode 0 starts at step 1: frames 1..5, next poses 2..5
    torch.testing.assert_close(b["skeleton"][1], torch.as_tensor(eps[0]["skeleton"][1:6]))
    torch.testing.assert_close(b["next_pose"][1], torch.as_tensor(eps[0]["pose"][2:6]))
    # the short episode: 3 real steps, the 4th is padding (last frame repeated, masked)
    assert b["mask"][-1].tolist() == [1, 1, 1, 0]
    torch.testing.assert_close(b["skeleton"][-1, 4], b["skeleton"][-1, 3])
    assert b["contact"][-1, 3] == 0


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
