"""Full-speed stability: random +-1 actions (every tool's top speed) must never blow the simulation up.

The check the test suite runs at the cpu preset (tests/test_sim_settled.py) and
benchmarks/sim_stability.py runs at both presets. A blow-up is what the environment
calls one: a non-finite particle or one faster than one cell per substep.
"""
from __future__ import annotations


def full_speed_run(tool: str, shape: str, cfg, steps: int, seed: int = 0) -> dict:
    """Drive ``tool`` by random +-1 actions for ``steps`` environment steps; count blow-ups."""
    import numpy as np

    from softgpt_cli.sim import lqt
    from softgpt_cli.sim.env import DoughEnv

    env = DoughEnv(tool, shape, cfg)
    rng = np.random.default_rng(seed)
    done, blowups, fastest, episode = 0, 0, 0.0, 0
    limit = 1.0 / cfg.grid / cfg.substep  # one cell per substep
    while done < steps:
        env.reset(seed=seed * 1000 + episode)
        episode += 1
        sim, model = env.sim, env.tool
        v_plan = np.zeros(model.plan_dim)
        for _ in range(cfg.horizon):
            a = rng.choice([-1.0, 1.0], env.action_space.shape)
            ref = sim.tool_pose()
            goal = model.next_pose(ref, a, env.scale)
            pos, vel = lqt.plan(model.to_plan(ref, ref), v_plan, model.to_plan(goal, ref), cfg.lqt_points,
                                cfg.step_time)
            v_plan = vel[-1]
            bad = False
            for x in pos:
                sim.step_to(model.from_plan(x, ref))
                done += 1
                p, v = sim.particles(), sim.velocities()
                speed = float(np.abs(v).max()) if np.isfinite(v).all() else float("inf")
                fastest = max(fastest, speed / limit)
                if not np.isfinite(p).all() or speed > limit:
                    blowups, bad = blowups + 1, True
                    break
                if done >= steps:
                    break
            if bad or done >= steps:
                break
    env.close()
    return {"steps": done, "episodes": episode, "blowups": blowups, "fastest_cells_per_substep": round(fastest, 3)}
