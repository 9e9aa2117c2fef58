"""PPO pieces on constructed inputs, real learning on the reach task, checkpoints and resume."""

from __future__ import annotations

import math
import shutil
import typing
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from netcatch.training import checkpoint, configs, envs, ppo, runs, task, train
from tests.conftest import run_cli


def test_gae_against_a_hand_computed_sequence():
    # Four steps of one agent: step 1 terminates (catch/crash), step 3 is truncated (time limit).
    gamma, lam = 0.9, 0.8
    rewards = np.array([1.0, 2.0, 0.5, -1.0])
    values = np.array([0.5, 1.0, 0.2, 0.4])
    dones = np.array([False, True, False, True])
    truncated = np.array([False, False, False, True])
    terminal_values = np.array([0.0, 9.0, 0.0, 3.0])  # only used where truncated
    last_value = 7.0  # V after the last step: unused because the episode ended there
    # Hand computation, backwards:
    d3 = -1.0 + gamma * 3.0 - 0.4  # truncated: bootstrap from the state reached
    a3 = d3
    d2 = 0.5 + gamma * 0.4 - 0.2
    a2 = d2 + gamma * lam * a3
    d1 = 2.0 + 0.0 - 1.0  # terminated: no bootstrap, terminal value ignored
    a1 = d1
    d0 = 1.0 + gamma * 1.0 - 0.5
    a0 = d0 + gamma * lam * a1
    adv, target = ppo.gae(jnp.asarray(rewards), jnp.asarray(values), jnp.asarray(dones), jnp.asarray(truncated),
                          jnp.asarray(terminal_values), jnp.asarray(last_value), gamma, lam)
    np.testing.assert_allclose(adv, [a0, a1, a2, a3], rtol=1e-6)
    np.testing.assert_allclose(target, np.array([a0, a1, a2, a3]) + values, rtol=1e-6)
    # Without any episode end the last value is bootstrapped.
    adv, _ = ppo.gae(jnp.asarray([1.0]), jnp.asarray([0.5]), jnp.asarray([False]), jnp.asarray([False]),
                     jnp.asarray([0.0]), jnp.asarray(7.0), gamma, lam)
    assert float(adv[0]) == pytest.approx(1.0 + gamma * 7.0 - 0.5)


def test_tanh_gaussian_log_prob_is_the_density_of_the_squashed_sample():
    mean, log_std = jnp.asarray([0.3]), jnp.asarray([math.log(0.8)])
    # Integrates to 1 over the action interval (-1, 1) (substituting a = tanh(u), da = (1 - a^2) du).
    u = jnp.linspace(-8.0, 8.0, 200_001)[:, None]
    density = jnp.exp(ppo.tanh_gaussian_log_prob(u, mean, log_std))
    a = np.tanh(np.asarray(u[:, 0]))
    assert np.trapezoid(np.asarray(density), a) == pytest.approx(1.0, abs=2e-3)
    # Agrees with a histogram of squashed samples.
    samples = np.tanh(0.3 + 0.8 * np.random.default_rng(0).standard_normal(400_000))
    hist, edges = np.histogram(samples, bins=40, range=(-0.95, 0.95), density=False)
    centres = 0.5 * (edges[1:] + edges[:-1])
    pdf = np.exp(np.asarray(ppo.tanh_gaussian_log_prob(jnp.arctanh(jnp.asarray(centres))[:, None], mean, log_std)))
    np.testing.assert_allclose(hist / (len(samples) * (edges[1] - edges[0])), pdf, rtol=0.05)
    # Finite far in the tails, where tanh rounds to 1 in float32.
    assert np.isfinite(float(ppo.tanh_gaussian_log_prob(jnp.asarray([[30.0]]), mean, log_std)[0]))


def test_a_state_independent_log_std_is_one_learned_vector():
    cfg = configs.CONFIGS["smoke"].ppo.replace(state_independent_log_std=True, log_std_init=-1.2, log_std_max=-1.0)
    actor = ppo.actor_of(cfg)
    weights = actor.init(jax.random.PRNGKey(0), jnp.zeros(24))
    assert set(weights["params"]) == {"Dense_0", "Dense_1", "Dense_2", "log_std"}
    obs = jax.random.normal(jax.random.PRNGKey(1), (3, 24))
    mean, log_std = actor.apply(weights, obs)
    np.testing.assert_array_equal(log_std, np.full((3, 4), -1.2, np.float32))
    assert not np.allclose(mean[0], mean[1])
    # Its gradient is that of the vector alone: the hidden layers see only the mean's.
    grads = jax.grad(lambda w: jnp.sum(actor.apply(w, obs)[1]))(weights)
    assert all(not np.any(np.asarray(g)) for g in jax.tree_util.tree_leaves(
        {k: v for k, v in grads["params"].items() if k != "log_std"}))
    np.testing.assert_array_equal(grads["params"]["log_std"], np.full(4, 3.0, np.float32))


def test_clipped_losses_on_a_constructed_batch():
    cfg = configs.CONFIGS["smoke"].ppo.replace(entropy_coef=0.0, value_coef=1.0)
    actor, critic = ppo.Actor((8,)), ppo.Critic((8,))
    obs = jnp.asarray([[0.1] * 24, [-0.2] * 24])
    crit_in = jnp.asarray([[0.3] * 34, [0.5] * 34])
    a_params = actor.init(jax.random.PRNGKey(0), obs[0])
    c_params = critic.init(jax.random.PRNGKey(1), crit_in[0])
    mean, log_std = actor.apply(a_params, obs)
    pre_tanh = mean + 0.1
    new_logp = ppo.tanh_gaussian_log_prob(pre_tanh, mean, log_std)
    value_new = critic.apply(c_params, crit_in)
    # Sample 0: advantage +1, ratio 1.5 -> clipped to 1.2. Sample 1: advantage -1, ratio 0.5 -> clipped 0.8.
    batch = {
        "obs": obs, "pre_tanh": pre_tanh, "critic": crit_in, "mask": jnp.ones(2),
        "demonstration": jnp.zeros((2, 4)), "demonstration_weight": jnp.zeros(2),
        "log_prob": new_logp - jnp.log(jnp.asarray([1.5, 0.5])),
        "advantage": jnp.asarray([1.0, -1.0]),
        # Old values 0.5 below the new ones: the clipped value moves only clip_eps = 0.2.
        "value": value_new - 0.5,
        "target": value_new + jnp.asarray([1.0, -1.0]),
    }
    total, m = ppo.ppo_loss(a_params, c_params, actor, critic, batch, cfg)
    expected_policy = np.mean([-1.2 * 1.0, -(0.8 * -1.0)])  # -min(r A, clip(r) A) per sample
    v_clip = np.asarray(value_new) - 0.5 + 0.2
    target = np.asarray(batch["target"])
    expected_value = np.mean(0.5 * np.maximum((np.asarray(value_new) - target) ** 2, (v_clip - target) ** 2))
    assert float(m["policy_loss"]) == pytest.approx(expected_policy, rel=1e-5)
    assert float(m["value_loss"]) == pytest.approx(expected_value, rel=1e-5)
    assert float(total) == pytest.approx(expected_policy + expected_value, rel=1e-5)
    assert float(m["clip_fraction"]) == pytest.approx(1.0)
    # Without value clipping the value loss is the plain squared error (the critic may move as far as it needs).
    _, m = ppo.ppo_loss(a_params, c_params, actor, critic, batch, cfg.replace(clip_value_loss=False))
    assert float(m["value_loss"]) == pytest.approx(np.mean(0.5 * (np.asarray(value_new) - target) ** 2), rel=1e-5)
    assert float(m["value_loss"]) < expected_value
    # A masked-out sample (a heuristic acted) does not count.
    masked = {**batch, "mask": jnp.asarray([1.0, 0.0])}
    _, m = ppo.ppo_loss(a_params, c_params, actor, critic, masked, cfg)
    assert float(m["clip_fraction"]) == pytest.approx(1.0)
    # The imitation term: imitation_coef x squared distance of tanh(mean) from the demonstration, where it counts.
    demo = jnp.asarray([[0.5, -0.5, 0.2, 0.0], [0.9, 0.9, 0.9, 0.9]])
    shown = {**batch, "demonstration": demo, "demonstration_weight": jnp.asarray([1.0, 0.0])}
    with_demo, m = ppo.ppo_loss(a_params, c_params, actor, critic, shown, cfg.replace(imitation_coef=3.0))
    expected_imitation = 0.5 * float(jnp.sum((jnp.tanh(mean[0]) - demo[0]) ** 2))  # averaged over the 2 samples
    assert float(m["imitation_loss"]) == pytest.approx(expected_imitation, rel=1e-5)
    assert float(with_demo) == pytest.approx(float(total) + 3.0 * expected_imitation, rel=1e-5)


def test_ppo_really_learns_the_reach_task(params):
    cfg = ppo.PPOConfig(num_envs=128, rollout_steps=64, total_env_steps=0, learning_rate=1e-3, gamma=0.99,
                        gae_lambda=0.95, epochs=4, minibatches=4, clip_eps=0.2, entropy_coef=0.0, value_coef=0.5,
                        max_grad_norm=0.5, hidden=(64, 64))
    init, iteration = ppo.make_train(cfg, envs.ReachEnv(params))
    state = init(jax.random.PRNGKey(0))
    step = jax.jit(iteration)
    returns, crash = [], []
    for _ in range(60):
        state, m = step(state)
        returns.append(float(m["episode_return"][0]))
        crash.append(float(m["crash_rate"]))
    early, late = np.mean(returns[:5]), np.mean(returns[-5:])
    assert late > early + 25.0, (early, late)  # measured: about 3 -> 45
    assert np.mean(crash[-5:]) < 0.5 < np.mean(crash[:5])


def smoke_cfg():
    base = configs.CONFIGS["smoke"]
    return configs.TrainConfig(**{**base.__dict__, "eval_every_iterations": 10_000, "checkpoint_every_iterations": 1})


@pytest.fixture(scope="module")
def smoke_run(params, tmp_path_factory) -> Path:
    """One smoke run of three iterations, for the tests that read a trained run and change nothing in it (each
    train() traces and compiles its programs anew)."""
    run = tmp_path_factory.mktemp("smoke") / "run"
    train.train(smoke_cfg(), "small", run, resume=False, seed=0, p=params, max_iterations=3, show_progress=False)
    return run


def test_checkpoint_round_trip_and_exact_resume(params, tmp_path):
    cfg = smoke_cfg()
    run = tmp_path / "run"
    train.train(cfg, "small", run, resume=False, seed=0, p=params, max_iterations=2, show_progress=False)
    saved = tmp_path / "at2.ckpt"
    shutil.copy(run / train.CHECKPOINT_NAME, saved)
    meta, _, restored = runs.load_run(saved, params)
    assert meta["iteration"] == 2 and meta["env_steps"] == 2 * cfg.ppo.steps_per_iteration
    assert meta["config"]["name"] == "smoke" and meta["jax_version"] == jax.__version__ and meta["git_commit"]
    a = train.train(cfg, "small", run, resume=True, seed=0, p=params, max_iterations=1, show_progress=False)
    shutil.copy(saved, run / train.CHECKPOINT_NAME)
    b = train.train(cfg, "small", run, resume=True, seed=0, p=params, max_iterations=1, show_progress=False)
    assert int(a.iteration) == int(b.iteration) == 3
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # The restored state equals what was saved.
    assert int(restored.iteration) == 2
    # Starting a fresh run over an existing checkpoint is refused, so nothing is lost.
    with pytest.raises(checkpoint.CheckpointError, match="--resume"):
        train.train(cfg, "small", run, resume=False, seed=0, p=params, max_iterations=1, show_progress=False)


def test_init_from_carries_the_networks_into_a_new_run_and_widens_narrower_ones(params, tmp_path):
    cfg = configs.TrainConfig(**{**smoke_cfg().__dict__, "imitation": None})  # 32 x 32; a warm start would refit them
    train.train(cfg, "small", tmp_path / "a", resume=False, seed=0, p=params, max_iterations=1, show_progress=False)
    _, _, source = runs.load_run(tmp_path / "a" / train.CHECKPOINT_NAME, params)
    b = train.train(cfg, "small", tmp_path / "b", resume=False, seed=5, p=params, max_iterations=0,
                    show_progress=False, init_from=tmp_path / "a" / train.CHECKPOINT_NAME)
    for x, y in zip(jax.tree_util.tree_leaves(b.params), jax.tree_util.tree_leaves(source.params), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert int(b.iteration) == 0
    for hidden in ((16, 16), (64, 64, 64)):  # narrower, or deeper: refused
        other = configs.TrainConfig(**{**cfg.__dict__, "ppo": cfg.ppo.replace(hidden=hidden)})
        with pytest.raises(checkpoint.CheckpointError, match="cannot start"):
            train.train(other, "small", tmp_path / "c", resume=False, seed=0, p=params, max_iterations=0,
                        show_progress=False, init_from=tmp_path / "a" / train.CHECKPOINT_NAME)
    # Wider layers of the same depth: the same functions (ppo.widen).
    wide_cfg = configs.TrainConfig(**{**cfg.__dict__, "ppo": cfg.ppo.replace(hidden=(48, 64))})
    wide = train.train(wide_cfg, "small", tmp_path / "d", resume=False, seed=5, p=params, max_iterations=0,
                       show_progress=False, init_from=tmp_path / "a" / train.CHECKPOINT_NAME)
    obs = jax.random.normal(jax.random.PRNGKey(3), (256, task.OBS_SIZE))
    crit = jax.random.normal(jax.random.PRNGKey(4), (256, source.params["critic"]["params"]["Dense_0"]["kernel"]
                                                     .shape[-2]))
    for agent in range(2):
        def pick(tree: typing.Any, i: int = agent) -> typing.Any:
            return jax.tree_util.tree_map(lambda x: x[i], tree)

        for net, inputs, narrow_net, wide_net in (
                ("actor", obs, ppo.Actor(cfg.ppo.hidden), ppo.Actor(wide_cfg.ppo.hidden)),
                ("critic", crit, ppo.Critic(cfg.ppo.hidden), ppo.Critic(wide_cfg.ppo.hidden))):
            expected = narrow_net.apply(pick(source.params[net]), inputs)
            got = wide_net.apply(pick(wide.params[net]), inputs)
            for e, g in zip(jax.tree_util.tree_leaves(expected), jax.tree_util.tree_leaves(got), strict=True):
                np.testing.assert_allclose(np.asarray(g), np.asarray(e), rtol=1e-5, atol=1e-6)
    # The new units have fresh incoming weights (they can learn), and Adam's moments for every new weight are zero.
    kernel = np.asarray(wide.params["actor"]["params"]["Dense_0"]["kernel"])
    assert kernel.shape[-1] == 48 and np.abs(kernel[..., 32:]).max() > 0
    np.testing.assert_array_equal(np.asarray(wide.params["actor"]["params"]["Dense_1"]["kernel"])[:, 32:, :], 0.0)
    adam = [leaf for leaf in jax.tree_util.tree_leaves(wide.opt_state) if leaf.ndim == 3 and leaf.shape[-1] == 64]
    assert adam and all(np.all(np.asarray(m)[:, 32:, :] == 0) and np.all(np.asarray(m)[:, :, 32:] == 0) for m in adam)


def test_broken_checkpoints_name_the_problem(params, smoke_run, tmp_path):
    cfg = smoke_cfg()
    good = (smoke_run / train.CHECKPOINT_NAME).read_bytes()
    bad = tmp_path / "bad.ckpt"
    for data, message in [
        (b"hello", "not a netcatch checkpoint"),
        (good[: len(good) - 100], "truncated"),
        (good[:-10] + bytes(10), "corrupted"),
    ]:
        bad.write_bytes(data)
        with pytest.raises(checkpoint.CheckpointError, match=message):
            runs.load_run(bad, params)
    # A tree of another configuration does not fit.
    other = configs.TrainConfig(**{**cfg.__dict__, "ppo": cfg.ppo.replace(hidden=(16, 16))})
    init, _ = ppo.make_train(other.ppo, runs.make_env(params, other, "small"))
    with pytest.raises(checkpoint.CheckpointError, match="shape"):
        checkpoint.restore(smoke_run / train.CHECKPOINT_NAME, init(jax.random.PRNGKey(0)))


def test_a_stalled_run_stops_with_an_error_that_says_how_to_go_on(tmp_path):
    """The stall watchdog: with a timeout shorter than the compilation no progress arrives in time, so the run
    stops with exit code 3, naming the phase; the message says whether to --resume; a negative timeout is refused."""
    run = tmp_path / "run"
    result = run_cli("train", "--config", "smoke", "--out", str(run), "--stall-timeout-s", "0.3")
    assert result.returncode == train.StallWatchdog.EXIT_CODE, result.stderr[-2000:]
    assert "no progress for" in result.stderr and "after start-up" in result.stderr, result.stderr[-2000:]
    assert "start it again" in result.stderr and not (run / train.CHECKPOINT_NAME).exists()
    watchdog = train.StallWatchdog(60.0, run / train.CHECKPOINT_NAME)
    watchdog.progress("iteration 7")
    (run / train.CHECKPOINT_NAME).parent.mkdir(parents=True, exist_ok=True)
    (run / train.CHECKPOINT_NAME).write_bytes(b"")
    assert "after iteration 7" in watchdog.message(61.0) and "continue with --resume" in watchdog.message(61.0)
    result = run_cli("train", "--config", "smoke", "--out", str(tmp_path / "other"), "--stall-timeout-s", "-1")
    assert result.returncode == 2 and "--stall-timeout-s must be >= 0" in result.stderr


def test_eval_loads_a_trained_checkpoint(smoke_run):
    ckpt = str(smoke_run / train.CHECKPOINT_NAME)
    result = run_cli("eval", "--pursuer", ckpt, "--evader", "hover", "--episodes", "8", "--quiet")
    assert result.returncode == 0, result.stderr
    result = run_cli("eval", "--pursuer", "pp", "--evader", ckpt, "--episodes", "8", "--quiet")
    assert result.returncode == 0, result.stderr
    result = run_cli("eval", "--arena", "large", "--pursuer", ckpt, "--episodes", "8", "--quiet")
    assert result.returncode == 2 and "trained in the small arena" in result.stderr


def test_diagnose_measures_both_agents_gradients_and_the_bootstrap(params, smoke_run, tmp_path):
    from netcatch.training import diagnose

    report = diagnose.diagnose(smoke_run / train.CHECKPOINT_NAME, params, rollouts=1, shuffles=3, seed=0,
                               gae_lambda=1.0)
    cfg = smoke_cfg()
    assert (report["gamma"], report["gae_lambda"]) == (cfg.ppo.gamma, 1.0)  # the run's discount, lambda replaced
    for name in ("pursuer", "evader"):  # in the smoke config both learn in most environments
        agent = report[name]
        assert 0 < sum(agent["samples_per_half"]) <= cfg.ppo.num_envs * cfg.ppo.rollout_steps
        assert -1.0 <= agent["pg_cosine"] <= 1.0 and agent["pg_cosine_null_std"] >= 0.0
        layers = agent["pg_cosine_by_layer"]  # kernel and bias of each hidden layer and of both heads
        assert len(layers) == 2 * (len(cfg.ppo.hidden) + 2) and all(-1.0 <= c <= 1.0 for c in layers.values())
        assert set(agent["pg_cosine_null_by_layer"]) == set(layers)
        # Hover or APF flies the evader in some environments (FRPN or PP the pursuer): their action, not the learned
        # opponent's sample, is what the bootstrap now gives the critic, and the two values differ.
        assert agent["bootstrap_heuristic_rows"] > 0 and agent["bootstrap_abs_value_difference"] > 0.0
    result = run_cli("diagnose", "--checkpoint", str(tmp_path / "none.ckpt"))
    assert result.returncode == 2 and "no such checkpoint" in result.stderr


def test_plot_writes_the_learning_curves(smoke_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)  # the plots are written into the run folder
    result = run_cli("plot", str(run))
    assert result.returncode == 0, result.stderr
    for name in ("learning_curves.png", "rates.png"):
        data = (run / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    events = list((run / "tensorboard").glob("events.out.tfevents.*"))
    assert len(events) == 1
    data = events[0].read_bytes()
    assert b"train/pursuer_episode_return" in data and b"train/catch_rate" in data and b"train/steps_per_s" in data
    result = run_cli("plot", str(tmp_path / "nothing"))
    assert result.returncode == 2 and "not found" in result.stderr


def test_network_flop_count():
    from netcatch.training import bench_train

    assert bench_train.mlp_flops([24, 64, 64]) == 2 * (24 * 64 + 64 * 64)
    cfg = configs.CONFIGS["cpu"]
    actor = 2 * (24 * 64 + 64 * 64) + 2 * 2 * 64 * 4
    critic = 2 * (34 * 64 + 64 * 64 + 64)
    expected = 2 * (actor + 2 * critic + 4 * 3 * (actor + critic))
    assert bench_train.network_flops_per_env_step(cfg, 24, 34, 2) == expected


def test_snapshot_opponents_fly_frozen_and_do_not_learn(params):
    from netcatch.training import envs, task

    env = envs.PursuitEnv(params, "small", p_snapshot_evader=1.0, pool_size=1)
    state, _ = env.reset(jax.random.PRNGKey(0))
    assert int(state.mode) == envs.SNAPSHOT_EVADER
    actions = jnp.asarray([[0.1, 0.2, -0.3, 0.0], [0.5, 0.5, 0.5, 0.5]])
    frozen = jnp.asarray([[[0.9, -0.9, 0.9, -0.9], [-0.2, 0.3, -0.4, 0.1]]])
    out = env.step(state, actions, jax.random.PRNGKey(1), frozen)
    expected = task.step(params, "small", state.task_state, jnp.stack([actions[0], frozen[0, 1]]))
    np.testing.assert_array_equal(out.state.task_state.drones.position_m, expected.state.drones.position_m)
    np.testing.assert_array_equal(out.learner_mask, [1.0, 0.0])


def test_snapshot_pool_fills_with_past_actors(params):
    cfg = configs.CONFIGS["smoke"]
    env = runs.make_env(params, cfg, "small")
    init, iteration = ppo.make_train(cfg.ppo, env)
    state = init(jax.random.PRNGKey(0))
    step = jax.jit(iteration)
    actors = []
    for _ in range(3):
        actors.append(state.params["actor"])
        state, _ = step(state)
    k = cfg.ppo.snapshot_pool_size
    assert int(state.pool_filled) == 3 and k == 2
    # Slot i holds the actor of the latest iteration j with j % k == i (snapshots at the start of each one).
    for slot, it in ((0, 2), (1, 1)):
        got = jax.tree_util.tree_map(lambda p, s=slot: p[s], state.pool)
        jax.tree_util.tree_map(np.testing.assert_array_equal, got, actors[it])


def test_pp_demonstrations_where_the_pursuer_meets_a_heuristic_evader(params):
    from netcatch.training import policies, quadrotor, task

    env = envs.PursuitEnv(params, "small", p_heuristic_evader=1.0, pp_demonstrations="heuristic_evaders")
    state, obs = env.reset(jax.random.PRNGKey(3))
    actions = jnp.zeros((2, 4))
    out = env.step(state, actions, jax.random.PRNGKey(4), actions)
    pp = quadrotor.normalised_from_command(params, policies.pure_pursuit_command(params, params.arena("small"),
                                                                                 obs[task.PURSUER]))
    np.testing.assert_allclose(out.demonstration[task.PURSUER], pp, rtol=1e-6)
    np.testing.assert_array_equal(out.demonstration_weight, [1.0, 0.0])
    # Against the learned evader: no demonstration unless asked for everywhere.
    learned = envs.PursuitEnv(params, "small", pp_demonstrations="heuristic_evaders")
    state, _ = learned.reset(jax.random.PRNGKey(3))
    np.testing.assert_array_equal(learned.step(state, actions, jax.random.PRNGKey(4), actions).demonstration_weight,
                                  [0.0, 0.0])
    everywhere = envs.PursuitEnv(params, "small", pp_demonstrations="everywhere")
    np.testing.assert_array_equal(everywhere.step(state, actions, jax.random.PRNGKey(4), actions)
                                  .demonstration_weight, [1.0, 0.0])
    with pytest.raises(ValueError, match="pp_demonstrations"):
        envs.PursuitEnv(params, "small", pp_demonstrations="sometimes")
    # The teacher ppa demonstrates its own action, not PP's (its speed differs at this range).
    ppa_env = envs.PursuitEnv(params, "small", p_heuristic_evader=1.0, pp_demonstrations="heuristic_evaders",
                              demonstrator="ppa")
    state, obs = ppa_env.reset(jax.random.PRNGKey(3))
    ppa = policies.HeuristicPolicy("ppa", params, params.arena("small"))
    demo = ppa_env.step(state, actions, jax.random.PRNGKey(4), actions).demonstration[task.PURSUER]
    np.testing.assert_allclose(demo, ppa.act(ppa.init(obs[task.PURSUER]), obs[task.PURSUER], None)[1], rtol=1e-6)
    assert np.abs(np.asarray(demo) - np.asarray(pp)).max() > 1e-3
    with pytest.raises(ValueError, match="demonstrator"):
        envs.PursuitEnv(params, "small", demonstrator="frpn")


def test_imitation_loss_pulls_the_pursuer_towards_pp_during_ppo(params):
    # With a strong imitation weight and every environment a heuristic evader, PPO's iterations must bring the
    # pursuer's deterministic action closer to PP's on a fixed set of PP's states; the evader gets no demonstration.
    from netcatch.training import imitation, policies

    arena = params.arena("small")
    pp = policies.HeuristicPolicy("pp", params, arena)
    obs, pp_actions = imitation.record_role(params, "small", "pursuer", pp,
                                            [policies.HeuristicPolicy("apf", params, arena)], episodes=4, seed=1)
    env = envs.PursuitEnv(params, "small", p_heuristic_evader=1.0, pp_demonstrations="heuristic_evaders")

    def distance_after_training(imitation_coef: float) -> tuple[float, float]:
        cfg = configs.CONFIGS["smoke"].ppo.replace(imitation_coef=imitation_coef, learning_rate=1e-3, epochs=4)
        init, iteration = ppo.make_train(cfg, env)
        state = init(jax.random.PRNGKey(0))
        actor = ppo.Actor(cfg.hidden)

        def distance(s: ppo.TrainState) -> float:
            pursuer = ppo.ActorPolicy(actor, jax.tree_util.tree_map(lambda x: x[0], s.params["actor"]), "pursuer")
            return float(jnp.mean((pursuer.act(None, jnp.asarray(obs), None)[1] - pp_actions) ** 2))

        before = distance(state)
        step = jax.jit(iteration)
        for _ in range(6):
            state, m = step(state)
            assert float(m["imitation_loss"][1]) == 0.0
        return before, distance(state)

    before, pure_ppo = distance_after_training(0.0)
    _, imitating = distance_after_training(50.0)
    assert imitating < 0.7 * min(before, pure_ppo), (before, pure_ppo, imitating)


def test_where_a_heuristic_flies_the_evader_the_pursuers_update_does_not_depend_on_the_learned_evader(params):
    # Every environment's evader is Hover or APF: the learned evader acts nowhere, so nothing the pursuer learns may
    # depend on its weights. The rollout-end bootstrap once gave the pursuer's critic the learned evader's sampled
    # action instead of the heuristic's, and two evader actors then gave two different pursuer updates.
    # (the environment and settings of the imitation test above: one compiled program for both)
    env = envs.PursuitEnv(params, "small", p_heuristic_evader=1.0, pp_demonstrations="heuristic_evaders")
    cfg = configs.CONFIGS["smoke"].ppo.replace(imitation_coef=0.0, learning_rate=1e-3, epochs=4)
    init, iteration = ppo.make_train(cfg, env)
    state = init(jax.random.PRNGKey(0))
    other = state.replace(params={**state.params, "actor": jax.tree_util.tree_map(
        lambda x: x.at[task.EVADER].multiply(-3.0), state.params["actor"])})
    step = jax.jit(iteration)
    (a, _), (b, _) = step(state), step(other)
    for net in ("actor", "critic"):
        for x, y in zip(jax.tree_util.tree_leaves(a.params[net]), jax.tree_util.tree_leaves(b.params[net]),
                        strict=True):
            np.testing.assert_array_equal(np.asarray(x)[task.PURSUER], np.asarray(y)[task.PURSUER])
    # The evader's actor, which acted nowhere, stays as it was.
    for x, y in zip(jax.tree_util.tree_leaves(b.params["actor"]), jax.tree_util.tree_leaves(other.params["actor"]),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x)[task.EVADER], np.asarray(y)[task.EVADER])


def test_dagger_labels_the_students_states_with_the_teacher(params):
    from netcatch.training import imitation, policies

    arena = params.arena("small")
    obs, acts = imitation.record_role(params, "small", "pursuer", policies.HeuristicPolicy("pp", params, arena),
                                      [policies.HeuristicPolicy("hover", params, arena)], episodes=2, seed=0)
    assert obs.shape[1] == 24 and len(obs) == len(acts) > 0
    # On the teacher's own states its labels are the actions it took.
    np.testing.assert_allclose(imitation.teacher_actions(policies.HeuristicPolicy("pp", params, arena), obs), acts,
                               atol=1e-6)
    with pytest.raises(ValueError, match="spawn point"):
        imitation.teacher_actions(policies.HeuristicPolicy("hover", params, arena), obs)
    cfg = configs.CONFIGS["smoke_anchor"]
    init, _ = ppo.make_train(cfg.ppo, runs.make_env(params, cfg, "small"))
    messages: list[str] = []
    imitation.warm_start(init(jax.random.PRNGKey(0)), ppo.actor_of(cfg.ppo), params, "small", cfg.imitation, 0,
                         log=messages.append)
    # Round 0 fits the teacher's episodes, round 1 adds the student's own (against one more opponent).
    counts = [int(m.split(" on ")[1].split(" samples")[0].replace(",", "")) for m in messages]
    assert len(messages) == 4 and "DAgger round 1" in messages[1] and counts[1] > counts[0], messages


def test_csv_logs_keep_their_columns_when_a_newer_version_adds_some(tmp_path):
    log = tmp_path / "eval.csv"
    train.append_csv(log, {"iteration": 1, "a": 0.5})
    train.append_csv(log, {"a": 0.6, "iteration": 2})  # same columns, other order
    train.append_csv(log, {"iteration": 3, "b": 7, "a": 0.7})  # a new column
    train.append_csv(log, {"iteration": 4, "a": 0.8})  # and one missing
    import csv

    rows = list(csv.DictReader(log.open()))
    assert list(rows[0]) == ["iteration", "a", "b"]
    assert [(r["iteration"], r["a"], r["b"]) for r in rows] == [("1", "0.5", ""), ("2", "0.6", ""), ("3", "0.7", "7"),
                                                               ("4", "0.8", "")]


def test_an_agent_that_never_acts_stays_frozen(params):
    # Every environment puts a frozen snapshot in the evader's place: the evader has no samples, so neither its
    # networks nor its optimiser state may change (Adam's momentum from earlier updates included), while the
    # pursuer learns.
    env = envs.PursuitEnv(params, "small", p_snapshot_evader=1.0, pool_size=1)
    cfg = configs.CONFIGS["smoke"].ppo.replace(snapshot_pool_size=1, snapshot_every_iterations=1 << 30)
    init, iteration = ppo.make_train(cfg, env)
    state = init(jax.random.PRNGKey(0))
    # Give the evader's Adam a non-zero momentum, as a run continued from another (--init-from) has.
    state = state.replace(opt_state=jax.tree_util.tree_map(lambda x: x + 0.01 if x.dtype == jnp.float32 else x,
                                                           state.opt_state))
    after, _ = jax.jit(iteration)(state)
    for before_leaf, after_leaf in zip(jax.tree_util.tree_leaves((state.params, state.opt_state)),
                                       jax.tree_util.tree_leaves((after.params, after.opt_state)), strict=True):
        np.testing.assert_array_equal(np.asarray(after_leaf)[1], np.asarray(before_leaf)[1])
    pursuer_moved = [not np.array_equal(np.asarray(a)[0], np.asarray(b)[0])
                     for a, b in zip(jax.tree_util.tree_leaves(state.params), jax.tree_util.tree_leaves(after.params),
                                     strict=True)]
    assert all(pursuer_moved)


def test_a_critic_warm_up_holds_the_actors_and_their_optimiser_state(params):
    env = envs.PursuitEnv(params, "small", p_heuristic_evader=1.0)
    cfg = configs.CONFIGS["smoke"].ppo.replace(critic_warmup_iterations=2)
    init, iteration = ppo.make_train(cfg, env)
    step = jax.jit(iteration)
    states = [init(jax.random.PRNGKey(0))]
    for _ in range(3):
        states.append(step(states[-1])[0])

    def actor_part(s: ppo.TrainState) -> list:
        with_paths = jax.tree_util.tree_flatten_with_path((s.params, s.opt_state))[0]
        return [np.asarray(x)[task.PURSUER] for path, x in with_paths if jax.tree_util.DictKey("actor") in path]

    def same(a: list, b: list) -> bool:
        return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))

    assert same(actor_part(states[0]), actor_part(states[2]))  # iterations 0 and 1: the critic alone learns
    assert not np.array_equal(*(np.asarray(jax.tree_util.tree_leaves(s.params["critic"])[0])[task.PURSUER]
                                for s in (states[0], states[2])))
    assert not same(actor_part(states[2]), actor_part(states[3]))  # then the actor too
