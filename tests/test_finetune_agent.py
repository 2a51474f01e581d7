"""The finetune agent on its own: thinking, the thinking value, the reward model, pose maths.

Small fake world models stand in for SoftGPT here; tests/test_finetune.py runs
the real stack end to end.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from softgpt_cli.finetune.agent import ThinkingSAC
from softgpt_cli.finetune.variants import VARIANTS
from softgpt_cli.world import TOOLS

F, D, A, K = 8, 7, 3, 30
O = 2 * F + D + 1  # [eps, E(g), pose, t/T]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


class FakeDynamics(torch.nn.Module):
    """eps' = eps + W [eps, pose]; poses move by a tenth of the action. Counts its calls."""

    def __init__(self):
        super().__init__()
        self.net = torch.nn.Linear(F + D, F)
        self.calls = 0
        self.depths = []

    def next_pose(self, pose, action):
        return pose + 0.1 * torch.nn.functional.pad(action, (0, pose.shape[-1] - action.shape[-1]))

    def imagine(self, eps, link, next_pose, memory=None):
        self.calls += 1
        depth = 0 if memory is None else memory
        self.depths.append(depth)
        return eps + self.net(torch.cat([eps, next_pose], -1)), depth + 1

    def history(self, eps, link, next_pose):
        return eps.shape[1]  # the memory here is the rollout's position

    def prefix(self, memory, n):
        return n or None


def make_agent(variant="full", H=3, lam=0.5, seed=0):
    return ThinkingSAC(F, D, A, K, variant, hidden=32, think_horizon=H, lam=lam,
                       dynamics=FakeDynamics(), seed=seed, buffer_size=1000)


def fill(agent, n=200, seed=0, T=8):
    """n transitions of episodes of T steps, each step's next_obs the next step's obs."""
    rng = np.random.default_rng(seed)
    nxt = rng.random(O)
    for i in range(n):
        obs, nxt = nxt if i % T else rng.random(O), rng.random(O)
        agent.buffer.add(obs, rng.uniform(-1, 1, A), rng.random(), nxt, float(i % T == T - 1),
                         rng.integers(0, K, K), rng.integers(0, K, K), step=i % T)


def test_think_gives_H_latent_states_and_gradients_reach_the_action():
    agent = make_agent(H=4)
    obs = torch.rand(5, O)
    act = torch.zeros(5, A, requires_grad=True)
    states, actions, logps = agent.think(obs, torch.zeros(5, K, dtype=torch.long), act)
    assert states.shape == (5, 4, O) and actions.shape == (5, 4, A) and logps.shape == (5, 4)
    assert agent.dynamics.calls == 4 and agent.imagined_steps == 5 * 4
    eps, goal, pose, time = agent.split(states)
    assert torch.equal(goal, obs[:, None, F:2 * F].expand(-1, 4, -1))  # the goal rides along unchanged
    assert torch.allclose(pose[:, 0], obs[:, 2 * F:-1])  # zero action: same pose after the first step
    assert torch.allclose(time[:, :, 0], obs[:, None, -1] + torch.arange(1, 5) / agent.horizon)  # the clock runs
    eps[:, -1].sum().backward()
    assert act.grad is not None and act.grad.abs().sum() > 0  # the actor can learn through thinking


def test_lambda_zero_thinking_value_is_the_real_Q():
    agent = make_agent(lam=0.0)
    obs, act = torch.rand(6, O), torch.rand(6, A) * 2 - 1
    link = torch.zeros(6, K, dtype=torch.long)
    (q,) = agent.values(obs, link, act, (agent.qf1,))
    assert torch.allclose(q, agent.qf1(obs, act))
    agent.lam = 1.0
    (q1,) = agent.values(obs, link, act, (agent.qf1,))
    assert not torch.allclose(q1, agent.qf1(obs, act))


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_update_returns_flat_namespaced_scalars(variant):
    agent = make_agent(variant)
    fill(agent)
    info = agent.update(32)
    assert all(isinstance(v, float) and "/" in k for k, v in info.items())
    assert ("losses/reward_model" in info) == VARIANTS[variant].reward_model
    thinks = VARIANTS[variant].thinking
    assert (agent.imagined_steps > 0) == thinks
    assert (agent.dynamics is not None) == thinks
    if thinks:  # target (B H) and actor (B H) rollouts
        assert agent.imagined_steps == 2 * 32 * agent.H
        assert all(p.grad is None for p in agent.dynamics.parameters())  # the agent never trains the world model


def test_thinking_variant_needs_a_world_model():
    with pytest.raises(ValueError, match="world model"):
        ThinkingSAC(F, D, A, K, "sr", hidden=16, dynamics=None)


def test_reward_model_fits_a_synthetic_latent_reward():
    torch.manual_seed(0)
    agent = make_agent("s")
    rng = np.random.default_rng(1)
    goal = rng.uniform(-1, 1, F)
    for _ in range(1000):
        obs, nxt = rng.uniform(-1, 1, O), rng.uniform(-1, 1, O)
        nxt[F:2 * F] = goal
        r = -np.sum((nxt[:F] - goal) ** 2) / F  # closer to the goal in latent space = better
        agent.buffer.add(obs, rng.uniform(-1, 1, A), r, nxt, 0.0, np.zeros(K), np.zeros(K))
    var = float(np.var(agent.buffer.rew[:1000]))
    losses = [agent.reward_step(
        {k: v for k, v in agent.buffer.sample(128, agent.rng).items()})["losses/reward_model"] for _ in range(1500)]
    assert np.mean(losses[-20:]) < 0.1 * var


def test_state_dict_round_trip_acts_the_same():
    agent = make_agent("full")
    fill(agent)
    agent.update(16)
    other = make_agent("full", seed=5)
    other.load_state_dict(agent.state_dict())
    o = np.random.default_rng(2).random(O).astype(np.float32)
    np.testing.assert_array_equal(agent.act(o, deterministic=True), other.act(o, deterministic=True))
    assert other.buffer.size == 200 and other.imagined_steps == agent.imagined_steps
    np.testing.assert_array_equal(other.buffer.next_link[:200], agent.buffer.next_link[:200])


@pytest.mark.parametrize("tool", list(TOOLS))
def test_thinking_pose_map_is_the_simulators(tool):
    """The float32 batch map thinking differentiates through equals the env's float64 one."""
    from softgpt_cli.world import make_tool

    tm = make_tool(tool, 0.03)
    scale = tm.action_scale(0.02, 0.1, 0.02)
    fn = tm.pose_fn(scale)
    rng = np.random.default_rng(0)
    spec = TOOLS[tool]
    q = rng.normal(size=(40, 4))
    poses = np.concatenate([rng.uniform(0.1, 0.9, (40, 3)), q / np.linalg.norm(q, axis=1, keepdims=True),
                            rng.uniform(0.05, 0.5, (40, spec.pose_dim - 7))], 1)
    acts = rng.uniform(-1.3, 1.3, (40, spec.action_dim))
    acts[0] = 0
    ref = np.stack([tm.next_pose(p, a, scale) for p, a in zip(poses, acts)])
    out = fn(torch.tensor(poses, dtype=torch.float32), torch.tensor(acts, dtype=torch.float32))
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-5)


def test_thinking_batches_start_where_their_states_are_in_the_episode():
    """Each update's rows share a step t; the target rollout starts at position t+1, the actor's at t."""
    agent = make_agent("full", H=2)
    fill(agent, n=160)
    for _ in range(6):
        agent.dynamics.depths.clear()
        agent.update(16)
        d = agent.dynamics.depths  # target rollout (H calls), then the actor's
        assert len(d) == 4 and d[1] == d[0] + 1 and d[0] == d[2] + 1  # next_obs is one step later
        assert 0 <= d[2] < 8
    steps = [int(agent.buffer.step[agent.buffer.sample_same_step(32, agent.rng)][0]) for _ in range(200)]
    assert set(steps) == set(range(8))  # every step is drawn


def test_imagined_rollouts_continue_the_real_history_window():
    """The first imagined latent from s_t with its real history is the world model's teacher-forced
    prediction at position t of the real window, the position pretraining trained it at."""
    from softgpt_cli.finetune.latent import SoftGPTDynamics
    from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig

    torch.manual_seed(0)
    Kn, Hh = 4, 4
    model = SoftGPT(SoftGPTConfig(hidden=Hh, layers=1, heads=2, window=8, n_object_nodes=Kn)).eval()
    L = model.latent_dim  # the per-node latent, flat
    for p in (model.head_out.weight, model.scene_readout.weight):  # not persistence: positions matter
        torch.nn.init.normal_(p, 0.0, 0.5)
    dyn = SoftGPTDynamics(model, "knife", lambda pose, a: pose + 0.1 * torch.nn.functional.pad(a, (0, D - A)))
    agent = ThinkingSAC(L, D, A, Kn, "full", hidden=16, think_horizon=2, dynamics=dyn, buffer_size=100)
    rng = np.random.default_rng(0)
    obs = np.concatenate([rng.normal(size=L), rng.normal(size=L), rng.uniform(0.3, 0.7, D), [0.0]])
    eps, link, pose, acts = [], [], [], []
    for t in range(4):  # one real episode, poses moved by the same map as thinking's
        a = rng.uniform(-1, 1, A)
        nxt = obs.copy()
        nxt[:L], nxt[2 * L:2 * L + 3], nxt[-1] = rng.normal(size=L), obs[2 * L:2 * L + 3] + 0.1 * a, (t + 1) / 8
        lk = rng.integers(0, Kn, Kn)
        agent.buffer.add(obs, a, 0.0, nxt, 0.0, lk, lk, step=t)
        eps.append(obs[:L]), link.append(lk), pose.append(nxt[2 * L:-1]), acts.append(a)
        obs = nxt
    t = 3
    as_t = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float32)  # noqa: E731
    history = agent.real_history(np.array([t]), t, include_self=False)
    assert history.tokens.shape[:2] == (1, t) and len(history.kv) == model.config.layers
    o_t = as_t(agent.buffer.obs[t])[None]
    with torch.no_grad():
        states, _, _ = agent.think(o_t, torch.as_tensor(link[t])[None].long(), as_t(acts[t])[None], history=history)
        z = model.nodes(as_t(eps))  # (T, Kn, Hh)
        g, obj = model.encode_scene(z, torch.as_tensor(np.stack(link)).long(), as_t(pose), 1)
        teacher = model.next(z[None], g[None], obj[None])[0, t]  # pretraining's prediction at position t
        fresh, _, _ = agent.think(o_t, torch.as_tensor(link[t])[None].long(), as_t(acts[t])[None])
    torch.testing.assert_close(agent.split(states)[0][0, 0], teacher.flatten(), atol=1e-5, rtol=1e-5)
    assert not torch.allclose(agent.split(fresh)[0][0, 0], teacher.flatten(), atol=1e-3)  # position 0 differs


def test_finetune_world_model_step_is_pretrains_and_honours_node_weight():
    """finetune trains SoftGPT with pretrain's own step: pretrain.node_weight changes the update."""
    import dataclasses

    from softgpt_cli.finetune.latent import train_world_model
    from softgpt_cli.worldmodel.config import PretrainConfig
    from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig
    from softgpt_cli.worldmodel.train import make_optimizer

    rng = np.random.default_rng(0)
    T, K = 5, 6
    ep = {"skeleton": rng.random((T + 1, K, 3), dtype=np.float32),
          "radius": rng.random((T + 1, K), dtype=np.float32) * 0.05,
          "link": rng.integers(0, K, (T + 1, K)), "pose": rng.random((T + 1, 8), dtype=np.float32),
          "contact": np.ones(T, bool), "tool": np.int64(0)}
    after = []
    for node_weight in (0.0, 1.0):
        torch.manual_seed(0)
        model = SoftGPT(SoftGPTConfig(hidden=16, layers=1, heads=2, window=3, n_object_nodes=K))
        cfg = dataclasses.replace(PretrainConfig(), node_weight=node_weight)
        logs = train_world_model(model, make_optimizer(model, 1e-2, 0.0), [ep], 2, 4,
                                 np.random.default_rng(1), cfg)
        assert set(logs) >= {"world_model/latent", "world_model/total"}
        after.append(torch.cat([p.detach().flatten() for p in model.parameters()]))
    assert not torch.allclose(after[0], after[1])


def test_pooled_input_sees_every_node_alike_and_trains():
    """finetune.policy_input = pooled: the actor, critics and reward model see mean and max over
    the object nodes (4h + D + 1 numbers), so reordering the nodes changes nothing, while the
    whole observation (for thinking) stays in the buffer."""
    h, Kn = 4, 6
    L = Kn * h
    agent = ThinkingSAC(L, D, A, Kn, "s", hidden=32, seed=0, buffer_size=100, pooled=True)
    assert agent.actor.trunk[0].in_features == 4 * h + D + 1
    assert agent.reward_model.net[0].in_features == 4 * h
    rng = np.random.default_rng(0)
    obs = torch.as_tensor(rng.random((5, 2 * L + D + 1)), dtype=torch.float32)
    perm = torch.as_tensor(rng.permutation(Kn))
    shuffled = obs.clone()
    for part in (0, 1):  # eps and E(g): the same node order change
        block = obs[:, part * L:(part + 1) * L].unflatten(-1, (Kn, h))
        shuffled[:, part * L:(part + 1) * L] = block[:, perm].flatten(-2)
    act = torch.zeros(5, A)
    torch.testing.assert_close(agent.actor(obs), agent.actor(shuffled))
    torch.testing.assert_close(agent.qf1(obs, act), agent.qf1(shuffled, act))
    obs[:, 0] += 1.0  # one node's feature moves: the pooled view sees it
    assert not torch.allclose(agent.actor(obs)[0], agent.actor(shuffled)[0])
    for i in range(40):
        o = rng.random(2 * L + D + 1).astype(np.float32)
        agent.buffer.add(o, rng.uniform(-1, 1, A), rng.random(), o, 0.0, rng.integers(0, Kn, Kn),
                         rng.integers(0, Kn, Kn), step=i % 8)
    assert agent.buffer.obs.shape[1] == 2 * L + D + 1
    assert np.isfinite(list(agent.update(8).values())).all()


def test_thinking_moves_the_tool_as_the_env_would_under_a_residual_prior():
    """With finetune.residual the imagined step t gets the env's action clip(program_t + s a),
    the program step picked by the state's own t/T."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune.prior import ActionPrior
    from softgpt_cli.sim.programs import scripted_actions

    sim = load_recipe(None, ()).sim
    prior = ActionPrior("rolling", sim, 0.5)
    agent = ThinkingSAC(F, D, A, K, "full", hidden=32, think_horizon=3, dynamics=FakeDynamics(), seed=0,
                        buffer_size=100, horizon=sim.horizon, prior=prior)
    seen = []
    next_pose = agent.dynamics.next_pose
    agent.dynamics.next_pose = lambda pose, a: seen.append(a.detach().clone()) or next_pose(pose, a)
    obs = torch.rand(4, O)
    t0 = torch.tensor([0, 2, 5, 7])
    obs[:, -1] = t0 / sim.horizon
    act = torch.rand(4, A) * 2 - 1
    _, actions, _ = agent.think(obs, torch.zeros(4, K, dtype=torch.long), act)
    program = np.zeros((sim.horizon + 1, A), np.float32)
    program[:len(scripted_actions("rolling", sim))] = scripted_actions("rolling", sim)
    policy_actions = [act] + [actions[:, h] for h in range(2)]  # a_t, then the imagined states' actions
    for h, (a, env_a) in enumerate(zip(policy_actions, seen)):
        want = np.clip(program[np.minimum(t0.numpy() + h, sim.horizon)] + 0.5 * a.detach().numpy(), -1, 1)
        np.testing.assert_allclose(env_a.numpy(), want, atol=1e-6)
    # the numpy path (the real env, evaluate) agrees with the torch one, and s = 0 is the identity
    np.testing.assert_allclose(prior.env_action(2, act[1].numpy()), seen[0][1].numpy(), atol=1e-6)
    np.testing.assert_array_equal(ActionPrior("rolling", sim, 0.0).env_action(3, act[0].numpy()), act[0].numpy())


def test_thinking_with_the_transformer_cache_gives_the_rollouts_and_values_of_the_whole_sequence():
    """[speed] A rollout's memory keeps the transformer's keys and values (worldmodel.model.Memory),
    so each imagined step passes one token: the imagined latents, the values and their gradient
    with respect to the action are those of passing the whole sequence, to float rounding, at every
    step t of an episode (history lengths 0..7), also past the window (the cache is dropped)."""
    from softgpt_cli.finetune.latent import SoftGPTDynamics
    from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig

    for window in (16, 4):
        torch.manual_seed(0)
        Kn, Hh = 5, 8
        model = SoftGPT(SoftGPTConfig(hidden=Hh, layers=3, heads=2, window=window, n_object_nodes=Kn)).eval()
        for p in model.parameters():  # a model that predicts change (a fresh head predicts none)
            torch.nn.init.normal_(p, 0.0, 0.3)
        L, D_, A_ = Kn * Hh, 7, 3
        dyn = SoftGPTDynamics(model, "knife", lambda pose, a: pose + 0.1 * torch.nn.functional.pad(a, (0, D_ - A_)))
        agent = ThinkingSAC(L, D_, A_, Kn, "full", hidden=16, think_horizon=3, dynamics=dyn, buffer_size=200)
        rng = np.random.default_rng(0)
        for e in range(4):
            obs = np.concatenate([rng.normal(size=L), rng.normal(size=L), rng.uniform(0.3, 0.7, D_), [0.0]])
            for t in range(8):
                nxt = obs.copy()
                nxt[:L], nxt[-1] = rng.normal(size=L), (t + 1) / 8
                lk = rng.integers(0, Kn, Kn)
                agent.buffer.add(obs, rng.uniform(-1, 1, A_), 0.0, nxt, 0.0, lk, lk, step=t)
                obs = nxt
        for t in range(8):
            idx = np.flatnonzero(agent.buffer.step[:agent.buffer.size] == t)
            cached = agent.real_history(idx, t + 1, include_self=True)
            whole = None if t + 1 > window else cached.tokens  # a plain token history: no cache
            obs = torch.as_tensor(agent.buffer.next_obs[idx])
            link = torch.as_tensor(agent.buffer.next_link[idx]).long()
            act = torch.zeros(len(idx), A_, requires_grad=True)
            outs = []
            for memory in (cached, cached.tokens):
                torch.manual_seed(1)  # the policy's samples along the rollout
                states, _, _ = agent.think(obs, link, act, history=memory)
                torch.manual_seed(1)
                q = agent.values(obs, link, act, (agent.qf1,), history=memory)[0]
                grad, = torch.autograd.grad(q.sum(), act)
                outs.append((states, q, grad))
            for a, b in zip(*outs):
                torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
            assert whole is None or cached.kv is not None
            prefix = dyn.prefix(cached, t)
            assert (prefix is None) == (t == 0) and (t == 0 or torch.equal(prefix.tokens, cached.tokens[:, :t]))


def test_return_gap_compares_imagined_with_real_returns_step_by_step():
    """Issue #28 item 4: an untrained SoftGPT imagines no change (its last layer is zero), so the
    imagined return from s_t is sum_k gamma^(k-1) 2 eta(eps_t), against the real
    sum_k gamma^(k-1) (r_{t+k-1} + eta(eps_{t+k})); with eta the mean latent both are known exactly."""
    import types

    from softgpt_cli.finetune.latent import return_gap
    from softgpt_cli.worldmodel.graph import ShiftedDataset
    from softgpt_cli.worldmodel.metrics import OpenLoop
    from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig

    rng = np.random.default_rng(0)
    T, K, H, gamma = 5, 6, 2, 0.9
    ep = {"skeleton": rng.random((T + 1, K, 3), dtype=np.float32),
          "radius": rng.random((T + 1, K), dtype=np.float32) * 0.05,
          "link": rng.integers(0, K, (T + 1, K)), "pose": rng.random((T + 1, 8), dtype=np.float32),
          "contact": np.ones(T, bool), "tool": np.int64(0)}
    torch.manual_seed(0)
    model = SoftGPT(SoftGPTConfig(hidden=16, layers=1, heads=2, window=4, n_object_nodes=K)).train()
    agent = types.SimpleNamespace(gamma=gamma, eta=lambda eps, goal: eps.mean(-1) + goal.mean(-1))
    goal, rewards = rng.random(K * 16, dtype=np.float32), rng.random(T).tolist()
    rollouts = OpenLoop(model, ShiftedDataset([ep], model.config.window), H, keep=True)
    gap = return_gap(rollouts, agent, rewards, goal)
    assert model.training  # the rollouts ran in eval mode and restored its mode
    assert gap == return_gap(rollouts, agent, rewards, goal)  # a second pass replays the kept rollouts
    with torch.no_grad():
        eta = (model.state_embedding(torch.as_tensor(ep["skeleton"]), torch.as_tensor(ep["radius"]),
                                     torch.as_tensor(ep["link"])).mean(-1) + goal.mean()).double().numpy()
    disc = gamma ** np.arange(H)
    starts = range(T - H + 1)
    real = [disc @ (np.array(rewards[t:t + H]) + eta[t + 1:t + H + 1]) for t in starts]
    imagined = [disc @ (2 * np.full(H, eta[t])) for t in starts]
    assert gap["think/starts"] == T - H + 1
    np.testing.assert_allclose(gap["think/real_sum"], sum(real), rtol=1e-4)
    np.testing.assert_allclose(gap["think/imagined_sum"], sum(imagined), rtol=1e-4)
    np.testing.assert_allclose(gap["think/abs_gap_sum"], sum(abs(i - r) for i, r in zip(imagined, real)), rtol=1e-4)
    modelled = sum(disc @ (2 * eta[t + 1:t + H + 1]) for t in starts)
    np.testing.assert_allclose(gap["think/reward_model_sum"], modelled, rtol=1e-4)


@pytest.mark.parametrize("think_dropout", [True, False])
def test_think_dropout_false_thinks_with_the_world_model_in_eval_mode(think_dropout):
    """finetune.think_dropout (issue #28's lever): false runs every update's rollouts with the world
    model in eval mode (no dropout masks) and leaves it in train mode for its own training after."""
    agent = make_agent("full")
    agent.think_dropout = think_dropout
    fill(agent)
    model = agent.dynamics
    model.train()
    modes = []
    think = agent.think
    agent.think = lambda *a, **k: modes.append(model.training) or think(*a, **k)
    agent.update(16)
    assert modes and all(m == think_dropout for m in modes)
    assert model.training


def test_prior_weight_keeps_the_mean_action_near_the_prior():
    """finetune.prior_weight: where the critic favours leaving the prior (here every action dimension
    pays), the penalised actor's mean action stays much nearer 0 (its prior) than plain SAC's."""
    means = {}
    for weight in (0.0, 5.0):
        torch.manual_seed(0)
        agent = ThinkingSAC(F, D, A, K, "sac", hidden=32, seed=0, buffer_size=1000, zero_init=True,
                            prior_weight=weight, alpha0=0.01, target_entropy=-10.0)
        rng = np.random.default_rng(0)
        for i in range(400):
            a = rng.uniform(-1, 1, A)
            agent.buffer.add(rng.random(O), a, float(a.mean()), rng.random(O), 1.0, np.zeros(K), np.zeros(K))
        for _ in range(200):
            agent.update(32)
        with torch.no_grad():
            obs = torch.as_tensor(rng.random((256, O)), dtype=torch.float32)
            means[weight] = float(agent.actor.sample(obs)[2].mean())
    assert means[0.0] > 0.5, means  # plain SAC goes where the reward is
    assert 0 <= means[5.0] < 0.5 * means[0.0], means


def test_critic_dropout_gives_droq_critics_that_train_and_resume():
    """finetune.critic_dropout: both critics and their targets get dropout and layer norm (DroQ), drawn
    afresh on every pass while training and off in eval mode; updates run, and the agent's state
    (with the layer norms) loads into a fresh agent that then values actions the same."""
    agent = ThinkingSAC(F, D, A, K, "sac", hidden=32, seed=0, buffer_size=1000, critic_dropout=0.2)
    for q in (agent.qf1, agent.qf2, agent.qf1_target, agent.qf2_target):
        kinds = [type(m).__name__ for m in q.net]
        assert kinds.count("Dropout") == 2 and kinds.count("LayerNorm") == 2, kinds
    plain = ThinkingSAC(F, D, A, K, "sac", hidden=32, seed=0, buffer_size=1000)
    assert not any(isinstance(m, torch.nn.Dropout) for m in plain.qf1.net)
    rng = np.random.default_rng(0)
    for _ in range(64):
        a = rng.uniform(-1, 1, A)
        agent.buffer.add(rng.random(O), a, float(a.mean()), rng.random(O), 1.0, np.zeros(K), np.zeros(K))
    losses = [agent.update(32)["losses/qf1"] for _ in range(60)]
    assert np.mean(losses[-10:]) < np.mean(losses[:10]), losses
    obs, act = torch.rand(16, O), torch.rand(16, A) * 2 - 1
    with torch.no_grad():
        assert not torch.allclose(agent.qf1(obs, act), agent.qf1(obs, act))  # dropout while training
        agent.qf1.eval()
        assert torch.equal(agent.qf1(obs, act), agent.qf1(obs, act))
        again = ThinkingSAC(F, D, A, K, "sac", hidden=32, seed=1, buffer_size=1000, critic_dropout=0.2)
        again.load_state_dict(agent.state_dict())
        again.qf1.eval()
        torch.testing.assert_close(again.qf1(obs, act), agent.qf1(obs, act))
