"""Adam on the open-loop action sequence through the differentiable twin (PlasticineLab's solver).

Each iteration runs the goal's episode in the twin (sim/diff.py) from the goal's own start, takes the
loss toward the goal on the metric's own grid (sim/diff_loss.py: solve.density_weight x density +
solve.sdf_weight x SDF on the final state, + solve.contact_weight x the contact term averaged over
the steps, which pulls the tool to the dough while it does not touch it), and steps Adam on the
actions, projected back into [-1, 1]. The twin gives the engine's particles to 1e-4, so each
iterate is also scored: the sequence kept is the one with the best normalized incremental IoU of
its final state (the score the replay in the simulator then reports). With ``solve.backtrack`` a step
that raises the loss is taken back: the next step starts from the lowest-loss point again, with half
the learning rate (on cutting, plain Adam at 0.1 climbed from loss 5.1 to 17 and lost the cut).
One iteration costs one simulated episode forward and its backward pass.
"""
from __future__ import annotations

import numpy as np

def goal_start(task: str, sim_cfg, goal):
    """The goal's own start, settled as a GoalEnv starts it (its seed's start, else the stored particles),
    as the twin's Start."""
    from softgpt_cli.sim.diff import start_of
    from softgpt_cli.sim.env import DoughEnv
    from softgpt_cli.sim.goals import task_sim
    from softgpt_cli.world import get_task
    t = get_task(task)
    env = DoughEnv(t.tool, t.shape, task_sim(t.name, sim_cfg), target="initial")
    try:
        env.reset(seed=goal.seed, options={"start_seed": goal.seed, "pose": goal.initial_pose, "target": goal.target})
        if np.abs(env.particles() - goal.initial_particles).max() > 1e-5:
            env.reset(seed=goal.seed, options={"particles": goal.initial_particles, "pose": goal.initial_pose,
                                               "target": goal.target})
        return start_of(env)
    finally:
        env.close()


def adam(task: str, recipe, goal, start: np.ndarray, report=None) -> dict:
    """Optimise ``start`` (T, A) toward ``goal`` by Adam through the twin: {actions, score, history}."""
    import torch

    from softgpt_cli.sim.diff import episode, make_twin
    from softgpt_cli.sim.diff_loss import GoalLoss
    from softgpt_cli.sim.goals import task_sim
    from softgpt_cli.sim.metrics import Tracker
    from softgpt_cli.world import get_task

    cfg, t = recipe.solve, get_task(task)
    sim = task_sim(t.name, recipe.sim)
    twin = make_twin(sim, t.tool)  # made once per (settings, tool) in the process (diff._TWINS)
    begin = goal_start(t.name, recipe.sim, goal)
    weights = {"density": cfg.density_weight, "sdf": cfg.sdf_weight, "contact": cfg.contact_weight}
    loss_fn = GoalLoss(goal.target, twin.tool, weights)
    tool = twin.tool

    def tool_args(pose):
        return tool.prim_poses(pose)[0], (lambda pts: tool.sdf(pose, pts))
    tracker = Tracker(goal.target, np.asarray(begin.x, np.float64), *tool_args(np.asarray(begin.pose)))
    a = torch.tensor(np.asarray(start, np.float64), requires_grad=True)
    lr = cfg.lr
    opt = torch.optim.Adam([a], lr=lr)
    best, best_score, history = a.detach().numpy().astype(np.float32), -np.inf, []
    kept = None  # backtracking: (loss, actions, gradient) of the lowest loss so far
    for it in range(cfg.iterations):
        x, poses = episode(twin, begin, a)
        contact = torch.stack([loss_fn.contact(x[k], poses[k + 1]) for k in range(len(x))]).mean()  # every step
        loss = loss_fn.terms(x[-1])["loss"] + cfg.contact_weight * contact  # density and SDF: the final state
        opt.zero_grad()
        loss.backward()
        final_x, final_pose = x[-1].detach().numpy(), poses[-1].detach().numpy()
        score = tracker.measure(final_x, *tool_args(final_pose))["norm_inc_iou"]
        if score > best_score:  # the iterate just simulated (before this step)
            best, best_score = a.detach().numpy().astype(np.float32).copy(), float(score)
        grad_norm = float(a.grad.norm())
        value, backtracked = float(loss.detach()), False
        if cfg.backtrack:
            if kept is None or value <= kept[0]:
                kept = (value, a.detach().clone(), a.grad.detach().clone())
            else:  # the step made the loss worse: from the best point again, with half the step
                backtracked, lr = True, lr * 0.5
                with torch.no_grad():
                    a.copy_(kept[1])
                opt = torch.optim.Adam([a], lr=lr)  # a fresh Adam: its moments were of the overshoot
                a.grad = kept[2].clone()
        opt.step()
        with torch.no_grad():
            a.clamp_(-1, 1)
        history.append({"iteration": it + 1, "loss": round(value, 6), "score": round(float(score), 6),
                        "best": round(best_score, 6), "grad_norm": round(grad_norm, 6), "lr": lr,
                        "backtracked": backtracked, "episodes": it + 1})
        if report is not None:
            report(history[-1])
    return {"actions": best, "score": best_score, "history": history, "episodes": cfg.iterations}
