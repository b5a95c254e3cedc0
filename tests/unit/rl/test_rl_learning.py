"""RLPD learns: on a 2-D point mass, the trained policy's return beats a random policy's by a clear margin."""

from __future__ import annotations

import numpy as np
from rl_helpers import PointMass, small_config

from flora.rl.demos import DemoEpisode, demo_buffer
from flora.rl.learner import RLPDLearner, run_lockstep


def _evaluate(env: PointMass, policy, seeds: range) -> float:
    returns = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total += reward
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def _expert_demos(env: PointMass, seeds: range) -> list[DemoEpisode]:
    episodes = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        observations, actions, rewards, done, terminated = [obs], [], [], False, False
        while not done:
            action = env.expert(obs)
            obs, reward, terminated, truncated, _ = env.step(action)
            observations += [obs]
            actions += [action]
            rewards += [reward]
            done = terminated or truncated
        episodes.append(DemoEpisode(np.array(observations), np.array(actions), np.array(rewards), terminated))
    return episodes


def test_rlpd_learns_to_reach_the_goal() -> None:
    env = PointMass(horizon=30)
    config = small_config(
        hidden_dims=(64, 64),
        num_critics=4,
        utd_ratio=2,
        batch_size=64,
        learning_starts=100,
        gamma=0.9,
        init_temperature=0.1,
        actor_lr=1e-3,
        critic_lr=1e-3,
        temperature_lr=1e-3,
        replay_capacity=5000,
        seed=0,
    )
    learner = RLPDLearner(2, 2, config, demo_buffer(_expert_demos(env, range(500, 505))))
    eval_seeds = range(1000, 1020)
    rng = np.random.default_rng(0)
    random_return = _evaluate(env, lambda _: rng.uniform(-1, 1, 2), eval_seeds)
    untrained_return = _evaluate(env, lambda o: learner.act(o, deterministic=True), eval_seeds)

    steps = 1200
    run_lockstep(env, learner, steps, seed=0)
    trained_return = _evaluate(env, lambda o: learner.act(o, deterministic=True), eval_seeds)
    expert_return = _evaluate(env, env.expert, eval_seeds)

    # learning happened: every step after learning_starts took utd critic updates and one actor update
    updates = steps - config.learning_starts + 1
    assert learner.agent.num_critic_updates == config.utd_ratio * updates
    assert learner.agent.num_actor_updates == updates
    assert learner.agent.temperature != config.init_temperature
    assert learner.last_metrics["q_mean"] < -0.3  # from ≈ 0 at initialisation to the (negative) returns' scale
    # returns are negative distances summed over an episode: random ≈ −32, expert ≈ −5 (seeds 0–3 all reach ≈ −6)
    assert trained_return > random_return + 0.5 * (expert_return - random_return), (
        f"trained {trained_return:.2f}, random {random_return:.2f}, untrained {untrained_return:.2f}, "
        f"expert {expert_return:.2f}"
    )
    assert trained_return > untrained_return + 5.0
