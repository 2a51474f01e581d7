"""SoftGPT's verbs on tiny hand-built graphs: shapes, causality, the thinking path, checkpoints."""
import dataclasses

import pytest
import torch

from softgpt_cli.errors import UserError
from softgpt_cli.world import TOOL_INDEX, TOOLS
from softgpt_cli.worldmodel.graph import POSE_DIM, make_batch
from softgpt_cli.worldmodel.model import (HeteroGCNLayer, SoftGPT, SoftGPTConfig, chamfer,
                                          load_softgpt, model_record)
from softgpt_cli.checkpoint import save_checkpoint

K, H, W = 6, 8, 5


@pytest.fixture
def model():
    torch.manual_seed(0)
    return SoftGPT(SoftGPTConfig(hidden=H, layers=2, heads=2, window=W, n_object_nodes=K, decoder_hidden=16)).eval()


def graphs(*lead):
    g = torch.Generator().manual_seed(1)
    skeleton = 0.5 + 0.1 * torch.randn(*lead, K, 3, generator=g)
    radius = 0.05 + 0.01 * torch.rand(*lead, K, generator=g)
    link = torch.tensor([1, 0, 1, 2, 3, 4]).expand(*lead, K)  # a chain
    pose = torch.zeros(*lead, POSE_DIM)
    pose[..., :3], pose[..., 3], pose[..., 7] = 0.5, 1.0, 0.1
    return skeleton, radius, link, pose


@pytest.mark.parametrize("tool", list(TOOLS))
def test_shapes_of_every_verb(model, tool):
    B, T = 3, 4
    skeleton, radius, link, pose = graphs(B)
    tid = torch.full((B,), TOOL_INDEX[tool])
    obj = model.encode_objects(skeleton, radius, link)
    assert obj.shape == (B, K, H)
    eps = model.state_embedding(skeleton, radius, link)
    assert eps.shape == (B, K * H) == (B, model.latent_dim)  # flat, what a policy reads
    torch.testing.assert_close(model.nodes(eps), obj)
    g, nodes = model.encode_scene(obj, link, pose, tid)
    assert g.shape == (B, H) and nodes.shape == (B, K, H)
    assert model.encode_scene(obj, link, pose[:, :TOOLS[tool].pose_dim], tid)[0].shape == (B, H)  # unpadded
    assert model.transformer(torch.randn(B, T, H)).shape == (B, T, H)
    assert model.next(torch.randn(B, T, K, H), torch.randn(B, T, H), torch.randn(B, T, K, H)).shape == (B, T, K, H)
    nxt, hist = model.imagine(eps, link, pose, tid)
    assert nxt.shape == eps.shape and hist.shape == (B, 1, H)  # the same kind of latent as E(s)
    nxt2, hist2 = model.imagine(obj, link, pose, tid, history=hist)  # object embeddings also accepted
    assert nxt2.shape == (B, K, H) and hist2.shape == (B, 2, H)
    s, r = model.decode(nxt)
    assert s.shape == (B, K, 3) and r.shape == (B, K)
    # any leading dims
    assert model.state_embedding(*graphs(2, T)[:3]).shape == (2, T, K * H)
    assert model.decode(torch.zeros(2, T, K * H))[0].shape == (2, T, K, 3)


def test_each_node_keeps_its_own_features(model):
    """The per-node latent: changing one node's position changes that node's embedding most."""
    skeleton, radius, link, _ = graphs(1)
    moved = skeleton.clone()
    moved[0, 4] += 0.05
    d = (model.encode_objects(moved, radius, link) - model.encode_objects(skeleton, radius, link)).norm(dim=-1)[0]
    assert d.argmax() == 4 and d[0] == 0  # node 0 is two links away from node 4


def test_history_is_cropped_to_the_window(model):
    skeleton, radius, link, pose = graphs(2)
    eps, hist = model.state_embedding(skeleton, radius, link), None
    for _ in range(W + 3):
        eps, hist = model.imagine(eps, link, pose, 0, hist)
    assert hist.shape == (2, W, H) and torch.isfinite(eps).all()


def test_causal_mask_later_frames_do_not_change_earlier_predictions(model):
    seq = torch.randn(2, W, H)
    out = model.transformer(seq)
    changed = seq.clone()
    changed[:, 3] += 5.0
    out2 = model.transformer(changed)
    torch.testing.assert_close(out[:, :3], out2[:, :3])
    assert not torch.allclose(out[:, 3:], out2[:, 3:])


def test_scene_graph_uses_separate_weights_per_edge_type():
    torch.manual_seed(0)
    layer = HeteroGCNLayer(H, 5)
    obj, tool = torch.randn(1, K, H), torch.randn(1, 2, 5)
    P = torch.eye(K).unsqueeze(0)
    one_tool = torch.tensor([[1.0, 0.0]])
    torch.nn.init.zeros_(layer.tool_obj.weight)  # cut manipulator -> object messages only
    a, ta = layer(obj, P, tool, one_tool)
    b, tb = layer(obj, P, tool * 3, one_tool)
    torch.testing.assert_close(a, b)  # objects no longer see the tool...
    assert not torch.allclose(ta, tb)  # ...but the tool still sees itself
    # the masked second plate contributes nothing
    c, _ = layer(obj, P, torch.cat([tool[:, :1], 100 + tool[:, 1:]], 1), one_tool)
    torch.testing.assert_close(a, c)


def test_chamfer_hand_computed():
    a = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    assert chamfer(a, a).item() == pytest.approx(0.0, abs=1e-5)
    b = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
    # a -> b: both exact (0); b -> a: 0, 0, 2 -> mean 2/3
    assert chamfer(a, b).item() == pytest.approx(2 / 3, abs=1e-5)
    assert chamfer(a, b, squared=True).item() == pytest.approx(4 / 3, abs=1e-5)
    assert chamfer(b[[2, 0, 1]], a).item() == pytest.approx(chamfer(b, a).item())  # order-free


def test_forward_loss_and_logs(model):
    skeleton, radius, link, pose = graphs(2, W + 1)
    loss, logs = model(make_batch(skeleton, radius, link, pose, torch.tensor([0, 2])))
    assert loss.requires_grad and torch.isfinite(loss)
    assert {"losses/latent", "losses/recon", "losses/pred_skeleton", "losses/total"} <= set(logs)
    loss.backward()
    assert model.obj_gcn.lin.weight.grad is not None and model.obj_gcn.self_lin.weight.grad is not None
    assert model.head_out.weight.grad.abs().sum() > 0  # the zero-initialised head learns
    assert model.wpe.weight.grad is not None


def test_checkpoint_round_trip(model, tmp_path):
    model.set_feature_stats({"pos_mean": torch.tensor([0.1, 0.2, 0.3]), "rad_std": torch.tensor(0.5)})
    path = save_checkpoint(tmp_path / "m.pt", {**model_record(model), "step": 3})
    loaded, ckpt = load_softgpt(path)
    assert dataclasses.asdict(loaded.config) == dataclasses.asdict(model.config) and ckpt["step"] == 3
    skeleton, radius, link, _ = graphs(2)
    torch.testing.assert_close(loaded.state_embedding(skeleton, radius, link),
                               model.state_embedding(skeleton, radius, link))
    with pytest.raises(UserError, match="does not exist"):
        load_softgpt(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_text("not a checkpoint")
    with pytest.raises(UserError, match="not a readable SoftGPT checkpoint"):
        load_softgpt(tmp_path / "bad.pt")


def test_paper_sizes_are_the_defaults():
    c = SoftGPTConfig()
    assert (c.hidden, c.layers, c.heads, c.n_object_nodes) == (32, 12, 4, 30)


def test_untrained_model_is_persistence(model):
    """The zero-initialised per-node head: eps~_{t+1} = eps_t exactly at init."""
    skeleton, radius, link, pose = graphs(3)
    eps = model.state_embedding(skeleton, radius, link)
    nxt, hist = model.imagine(eps, link, pose, 1)
    torch.testing.assert_close(nxt, eps)
    nxt2, _ = model.imagine(nxt, link, pose, 1, hist)
    torch.testing.assert_close(nxt2, eps)


def test_checkpoint_with_the_old_pooled_latent_is_refused(model, tmp_path):
    rec = model_record(model)
    rec["model"]["pool_proj.weight"] = torch.zeros(H, K * H)  # what a pooled-latent SoftGPT saved
    with pytest.raises(UserError, match="old pooled"):
        load_softgpt(save_checkpoint(tmp_path / "old.pt", rec))


# ---------------------------------------------------------------- the residual decoder
def still_episodes(n=3, T=5, K=K, contact=True):
    """Graph-feature episodes in which the dough does not move (the tool touches it, or hovers)."""
    import numpy as np
    from softgpt_cli.worldmodel.graph import graph_features
    from softgpt_cli.worldmodel.synthetic import blob
    out = []
    for e, tool in zip(range(n), ("rolling-pin", "knife", "dual-flats")):
        s, r, link = blob("ball", (0.08 + 0.01 * e, 0.09, 0.08), (0.45 + 0.05 * e, 0.09, 0.5), K)
        pose = np.zeros((T + 1, TOOLS[tool].pose_dim), np.float32)
        pose[:, :3], pose[:, 3] = (0.5, 0.2, 0.5), 1.0
        pose[:, 1] += np.linspace(0, -0.02, T + 1)  # the tool moves; the dough does not
        ep = {"skeleton": np.repeat(s[None], T + 1, 0), "radius": np.repeat(r[None], T + 1, 0),
              "link": np.repeat(link[None], T + 1, 0), "tool_pose": pose, "contact": np.full(T, contact)}
        out.append(graph_features(ep, tool))
    return out


@pytest.mark.parametrize("residual", [True, False])
def test_an_unchanged_state_decodes_to_itself_only_with_the_residual_decoder(residual):
    from softgpt_cli.worldmodel.graph import ShiftedDataset
    from softgpt_cli.worldmodel.metrics import rollout_metrics
    torch.manual_seed(0)
    model = SoftGPT(SoftGPTConfig(hidden=H, layers=2, heads=2, window=W, n_object_nodes=K, decoder_hidden=16,
                                  residual_decoder=residual)).eval()
    data = ShiftedDataset(still_episodes(), W)
    s, r, link, pose = data.skeleton[:, 0], data.radius[:, 0], data.link[:, 0], data.pose[:, 1]
    with torch.no_grad():
        eps = model.state_embedding(s, r, link)
        pred, _ = model.imagine(eps, link, pose, data.tool)  # the fresh model predicts no change
        s1, r1 = model.decode_prediction(pred, eps, s, r)
        m = rollout_metrics(model, data, 4)
        loss = model(data.batch(torch.arange(len(data))))[1]["losses/pred_skeleton"]
    error = max((s1 - s).abs().max(), (r1 - r).abs().max())
    assert m["frames/1step"] == 3 * 5 and m["frames/4step"] == 3 * 2
    if residual:
        assert error <= 1e-6  # exactly the input skeleton: no decoder floor
        for h in (1, 4):  # the decoded prediction is persistence, bit for bit
            assert m[f"skeleton/{h}step_model"] == m[f"skeleton/{h}step_persistence"]
        assert loss < 1e-6
    else:  # a latent read alone decodes with the decoder's error
        assert error > 1e-2
        assert m["skeleton/1step_model"] > 10 * m["skeleton/1step_persistence"]
        assert loss > 1e-2


def test_untrained_residual_model_is_persistence_in_skeleton_space_on_real_dynamics():
    from softgpt_cli.worldmodel.graph import ShiftedDataset, feature_stats, graph_features
    from softgpt_cli.worldmodel.metrics import rollout_metrics
    from softgpt_cli.worldmodel.synthetic import episode
    eps = [graph_features(episode(tool, "ball", T=8, K=K, seed=i), tool)
           for i, tool in enumerate(("rolling-pin", "knife", "dual-flats"))]
    data, gains = ShiftedDataset(eps, W), {}
    for residual in (True, False):
        torch.manual_seed(0)
        model = SoftGPT(SoftGPTConfig(hidden=H, layers=2, heads=2, window=W, n_object_nodes=K, decoder_hidden=16,
                                      residual_decoder=residual))
        model.set_feature_stats(feature_stats(eps))
        gains[residual] = rollout_metrics(model, data, 4)
    assert gains[True]["frames/1step"] > 5
    assert gains[True]["skeleton/1step_gain"] == gains[True]["skeleton/4step_gain"] == 0.0
    assert gains[False]["skeleton/1step_gain"] < -1  # the decoder floor: several times persistence's error


def test_checkpoints_from_before_the_residual_decoder_decode_as_before(model, tmp_path):
    assert model.config.residual_decoder  # new models
    rec = model_record(model)
    del rec["model_config"]["residual_decoder"]  # what a checkpoint written before the field holds
    old, _ = load_softgpt(save_checkpoint(tmp_path / "old.pt", rec))
    assert not old.config.residual_decoder
    skeleton, radius, link, pose = graphs(2)
    eps = old.state_embedding(skeleton, radius, link)
    pred = eps + 0.1
    for a, b in zip(old.decode_prediction(pred, eps, skeleton, radius), model.decode(pred)):
        torch.testing.assert_close(a, b)  # the latent read alone, as before
    assert load_softgpt(save_checkpoint(tmp_path / "new.pt", model_record(model)))[0].config.residual_decoder


def test_a_checkpoint_of_another_version_is_one_user_error(model, tmp_path):
    rec = model_record(model)
    rec["model_config"]["from_the_future"] = 1
    with pytest.raises(UserError, match="cannot rebuild"):
        load_softgpt(save_checkpoint(tmp_path / "future.pt", rec))
