"""The population game (training/population.py), its meta-solver, and `netcatch exploit`."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from netcatch.training import checkpoint, configs, envs, exploit, pair, population, runs, train

SMOKE_ROUND_STEPS = 64 * 16 * 2  # two smoke iterations per round
EPISODES = 16
FLOOR = 0.25  # the populations here spread a quarter of every response's opponents over all members


@pytest.mark.parametrize(("payoff", "row", "col", "value"), [
    ([[1.0, 0.0], [0.0, 1.0]], [0.5, 0.5], [0.5, 0.5], 0.5),  # matching pennies, as catch rates
    ([[0.9, 0.2], [0.4, 0.6]], [2 / 9, 7 / 9], [4 / 9, 5 / 9], 0.46 / 0.9),  # 2 x 2, fully mixed (closed form)
    ([[0.3, 0.5], [0.2, 0.1]], [1.0, 0.0], [1.0, 0.0], 0.3),  # a saddle point: pure strategies
    ([[0.5, 0.0, 1.0], [1.0, 0.5, 0.0], [0.0, 1.0, 0.5]], [1 / 3] * 3, [1 / 3] * 3, 0.5),  # rock-paper-scissors
])
def test_nash_of_known_matrix_games(payoff, row, col, value):
    x, y, v = population.nash(np.asarray(payoff))
    np.testing.assert_allclose(x, row, atol=1e-9)
    np.testing.assert_allclose(y, col, atol=1e-9)
    assert v == pytest.approx(value, abs=1e-9)


def test_most_secure_single_policies():
    payoff = np.asarray([[0.9, 0.2, 0.6], [0.5, 0.4, 0.45], [0.1, 0.95, 0.3]])
    # Row 1's worst (0.4) beats rows 0 (0.2) and 2 (0.1); column 2 concedes at most 0.6 (columns 0, 1: 0.9, 0.95).
    assert population.most_secure(payoff) == (1, 2)


def test_the_training_mixture_keeps_a_floor_on_every_member():
    np.testing.assert_allclose(population.training_mixture(np.asarray([1.0, 0.0, 0.0, 0.0]), 0.2),
                               [0.85, 0.05, 0.05, 0.05])
    np.testing.assert_array_equal(population.training_mixture(np.asarray([0.3, 0.7]), 0.0), [0.3, 0.7])
    with pytest.raises(ValueError, match="floor"):
        population.training_mixture(np.asarray([0.5, 0.5]), 1.5)


def test_nash_mixtures_are_mutual_best_responses_on_random_games():
    rng = np.random.default_rng(0)
    for shape in ((6, 4), (3, 7), (1, 5), (5, 5)):
        a = rng.uniform(size=shape)
        x, y, v = population.nash(a)
        assert np.all(x >= 0) and np.all(y >= 0) and x.sum() == pytest.approx(1) and y.sum() == pytest.approx(1)
        # Neither side gains by a pure deviation: the row mixture secures v, the column mixture concedes no more.
        assert (x @ a).min() == pytest.approx(v, abs=1e-8)
        assert (a @ y).max() == pytest.approx(v, abs=1e-8)
    with pytest.raises(ValueError, match="finite"):
        population.nash(np.asarray([[0.5, np.nan]]))


def test_each_reset_draws_its_stand_in_from_the_mixture(params):
    env = envs.PursuitEnv(params, "small", p_heuristic_evader=0.4, p_snapshot_evader=0.6,
                          heuristic_weights_evader=(0.25, 0.75), snapshot_weights_evader=(0.5, 0.0, 0.5), pool_size=3)
    states, _ = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 20_000))
    mode, index = np.asarray(states.mode), np.asarray(states.heuristic)
    assert set(np.unique(mode)) == {envs.HEURISTIC_EVADER, envs.SNAPSHOT_EVADER}  # the pursuer always learns
    heuristic, snapshot = mode == envs.HEURISTIC_EVADER, mode == envs.SNAPSHOT_EVADER
    assert heuristic.mean() == pytest.approx(0.4, abs=0.015)
    assert (index[heuristic] == 1).mean() == pytest.approx(0.75, abs=0.02)  # APF
    assert not np.any(index[snapshot] == 1)  # a member of weight 0 never flies
    assert (index[snapshot] == 2).mean() == pytest.approx(0.5, abs=0.02)
    with pytest.raises(ValueError, match="more than 1"):
        envs.PursuitEnv(params, "small", p_heuristic_evader=0.7, p_heuristic_pursuer=0.5)
    with pytest.raises(ValueError, match="pool"):
        envs.PursuitEnv(params, "small", p_snapshot_evader=0.5)


def test_a_catch_can_cost_the_evader_its_crash_penalty(params):
    """caught_costs_evader_a_crash: the evader pays r_crash when caught (the payoff's loss either way); the pursuer's
    reward is the task's."""
    from netcatch.training import quadrotor, task

    single = quadrotor.make_state(params)
    drones = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (2, *x.shape)), single).replace(
        position_m=jnp.asarray([[0.0, 0.0, 2.0], [0.3, 0.0, 2.0]], jnp.float32),  # 5 cm in front of the net
        quaternion_wxyz=quadrotor.quat_from_yaw(jnp.zeros(2, jnp.float32)))
    hover = jnp.broadcast_to(quadrotor.normalised_from_command(params, quadrotor.hover_command(params)), (2, 4))
    rewards = {}
    for flag in (False, True):
        env = envs.PursuitEnv(params, "small", caught_costs_evader_a_crash=flag)
        state, _ = env.reset(jax.random.PRNGKey(0))
        state = state.replace(task_state=task.TaskState(drones=drones, step_count=jnp.zeros((), jnp.int32)))
        out = env.step(state, hover, jax.random.PRNGKey(1), jnp.zeros((1, 2, 4)))  # eager: one step, no compile
        assert bool(out.info["catch"]) and bool(out.done)
        rewards[flag] = np.asarray(out.reward)
    assert rewards[True][0] == rewards[False][0]
    assert rewards[True][1] - rewards[False][1] == pytest.approx(params.reward.catch - params.reward.crash)


def play(params, out: Path, rounds: int, resume: bool = False, max_iterations: int | None = None):
    return population.run(configs.CONFIGS["smoke"], "small", out, rounds, SMOKE_ROUND_STEPS, EPISODES, 0, params,
                          resume, show_progress=False, max_iterations=max_iterations, opponent_floor=FLOOR)


@pytest.fixture(scope="module")
def two_rounds(params, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("population") / "pop"
    play(params, out, 2)
    return out


def without_times(pop: population.Population) -> dict:
    data = json.loads(pop.to_json())
    for r in data["rounds"]:
        del r["wall_s"]
    return data


def test_a_population_stopped_mid_round_resumes_bit_for_bit(params, two_rounds, tmp_path):
    out = tmp_path / "pop"
    stopped = play(params, out, 1, max_iterations=1)  # one of round 1's two iterations
    assert not stopped.rounds
    assert checkpoint.read(out / "round_01_pursuer" / train.CHECKPOINT_NAME)[0]["iteration"] == 1
    with pytest.raises(population.PopulationError, match="--resume"):
        play(params, out, 1)
    with pytest.raises(population.PopulationError, match="other settings"):
        population.run(configs.CONFIGS["smoke"], "small", out, 1, SMOKE_ROUND_STEPS, EPISODES + 1, 0, params, True,
                       show_progress=False)
    resumed = without_times(play(params, out, 1, resume=True))
    # The population played straight through, as it stood after its first round.
    straight = without_times(population.Population.read(two_rounds / population.FILE_NAME))
    straight["members"]["evader"].pop()
    straight["outcomes"] = [row[:-1] for row in straight["outcomes"]]
    straight["rounds"] = straight["rounds"][:1]
    assert resumed == straight
    _, _, a = runs.load_run(out / "round_01_pursuer" / train.CHECKPOINT_NAME, params)
    _, _, b = runs.load_run(two_rounds / "round_01_pursuer" / train.CHECKPOINT_NAME, params)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_each_round_answers_the_other_sides_nash_mixture_and_joins_the_matrix(params, two_rounds):
    pop = population.Population.read(two_rounds / population.FILE_NAME)
    assert [m["name"] for m in pop.members["pursuer"]] == ["pp", "frpn", "pursuer_r01"]
    assert [m["name"] for m in pop.members["evader"]] == ["hover", "apf", "evader_r02"]
    payoff = pop.payoff()
    assert payoff.shape == (3, 3) and np.all((payoff >= 0) & (payoff <= 1))
    # Round 1 answered the evaders' Nash mixture of the heuristics' game, round 2 the pursuers' of the 3 x 2 game,
    # each with the floor spread over every member.
    _, y, _ = population.nash(payoff[:2, :2])
    x, _, _ = population.nash(payoff[:, :2])
    y, x = population.training_mixture(y, FLOOR), population.training_mixture(x, FLOOR)
    assert pop.settings["opponent_floor"] == FLOOR
    np.testing.assert_allclose(pop.rounds[0]["opponent_mixture"], y)
    np.testing.assert_allclose(pop.rounds[1]["opponent_mixture"], x)
    cfg = configs.config_from_meta(checkpoint.read(two_rounds / "round_01_pursuer" / train.CHECKPOINT_NAME)[0])
    assert cfg.p_heuristic_evader == pytest.approx(1.0) and cfg.p_heuristic_pursuer == 0 and cfg.ppo.imitation_coef == 0
    assert cfg.heuristic_weights_evader == pytest.approx(tuple(y)) and cfg.pp_demonstrations == "none"
    # The evader's round met the learned pursuer, whatever its Nash weight: it flies from the pool.
    cfg2 = configs.config_from_meta(checkpoint.read(two_rounds / "round_02_evader" / train.CHECKPOINT_NAME)[0])
    assert cfg2.p_snapshot_pursuer == pytest.approx(x[2]) and cfg2.ppo.snapshot_pool_size == 1
    # The matrix's rows are the members' catch rates on the same seeded episodes, played again here.
    again = population.outcomes(params, "small", population.load_member("frpn", "pursuer", params, "small"),
                                population.load_member(str(two_rounds / "round_02_evader" / "checkpoint.ckpt"),
                                                       "evader", params, "small"), EPISODES, 1_000_000)
    assert again == pop.outcomes[1][2] and sum(again.values()) == EPISODES
    assert payoff[1, 2] == (again["catch"] + again["evader_crash"]) / EPISODES


def test_given_members_fly_from_the_folders_own_copies(params, two_rounds, tmp_path):
    pursuer = two_rounds / "round_01_pursuer" / train.CHECKPOINT_NAME
    evader = tmp_path / "evader.ckpt"
    evader.write_bytes((two_rounds / "round_02_evader" / train.CHECKPOINT_NAME).read_bytes())
    out = tmp_path / "pop"
    members = [("pursuer", pursuer), ("evader", evader)]
    pop = population.run(configs.CONFIGS["smoke"], "small", out, 0, SMOKE_ROUND_STEPS, EPISODES, 0, params, False,
                         show_progress=False, members=members)
    assert [m["name"] for m in pop.members["evader"]] == ["hover", "apf", "evader_evader"]
    assert pop.members["pursuer"][2] == {"name": "pursuer_checkpoint", "spec": "members/pursuer_checkpoint.ckpt"}
    assert (out / "members" / "evader_evader.ckpt").read_bytes() == evader.read_bytes()
    # The same policies on the same seeds: the matrix the population of two rounds played, pairing for pairing.
    straight = population.Population.read(two_rounds / population.FILE_NAME)
    assert pop.outcomes == straight.outcomes
    evader.unlink()  # the folder flies its own copy from now on
    again = population.run(configs.CONFIGS["smoke"], "small", out, 0, SMOKE_ROUND_STEPS, EPISODES, 0, params, True,
                           show_progress=False, members=members)
    assert again.outcomes == pop.outcomes
    with pytest.raises(population.PopulationError, match="other settings"):
        population.run(configs.CONFIGS["smoke"], "small", out, 0, SMOKE_ROUND_STEPS, EPISODES, 0, params, True,
                       show_progress=False)
    with pytest.raises(population.PopulationError, match="side"):
        population.run(configs.CONFIGS["smoke"], "small", tmp_path / "other", 0, SMOKE_ROUND_STEPS, EPISODES, 0,
                       params, False, show_progress=False, members=[("target", pursuer)])
    with pytest.raises(checkpoint.CheckpointError):
        population.run(configs.CONFIGS["smoke"], "small", tmp_path / "other", 0, SMOKE_ROUND_STEPS, EPISODES, 0,
                       params, False, show_progress=False, members=[("evader", tmp_path / "missing.ckpt")])
    assert not (tmp_path / "other").exists()


def test_the_command_prints_the_matrix_and_the_most_secure_policies(two_rounds, capsys):
    before = (two_rounds / population.FILE_NAME).read_bytes()
    assert population.main(["--config", "smoke", "--out", str(two_rounds), "--rounds", "2", "--steps-per-round",
                            str(SMOKE_ROUND_STEPS), "--episodes", str(EPISODES), "--resume",
                            "--opponent-floor", str(FLOOR)]) == 0
    assert (two_rounds / population.FILE_NAME).read_bytes() == before  # nothing left to play: nothing written
    out = capsys.readouterr().out
    pop = population.Population.read(two_rounds / population.FILE_NAME)
    i, j = population.most_secure(pop.payoff())
    assert f"pursuer {pop.members['pursuer'][i]['name']} (wins at least {pop.payoff()[i].min():.3f}" in out
    assert f"evader {pop.members['evader'][j]['name']} (no pursuer wins more than" in out
    assert all(m["name"] in out for side in population.SIDES for m in pop.members[side])
    with pytest.raises(SystemExit) as exit_info:  # argparse's error: a member without its checkpoint
        population.main(["--out", str(two_rounds), "--rounds", "2", "--steps-per-round", "1", "--member", "evader"])
    assert exit_info.value.code == 2 and "SIDE=CKPT" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        population.main(["--out", str(two_rounds), "--rounds", "2", "--steps-per-round", "1", "--opponent-floor", "2"])
    assert exit_info.value.code == 2 and "--opponent-floor" in capsys.readouterr().err


def test_a_pair_flies_the_pursuer_of_one_run_and_the_evader_of_another(params, two_rounds, tmp_path, capsys):
    pursuer = two_rounds / "round_01_pursuer" / train.CHECKPOINT_NAME
    evader = two_rounds / "round_02_evader" / train.CHECKPOINT_NAME
    out = tmp_path / "pair.ckpt"
    assert pair.main(["--pursuer", str(pursuer), "--evader", str(evader), "--out", str(out)]) == 0
    for role, source, left_out in (("pursuer", pursuer, evader), ("evader", evader, pursuer)):
        got = jax.tree_util.tree_leaves(runs.LearnedPolicy(out, role, params, "small").actor_params)
        want = jax.tree_util.tree_leaves(runs.LearnedPolicy(source, role, params, "small").actor_params)
        other = jax.tree_util.tree_leaves(runs.LearnedPolicy(left_out, role, params, "small").actor_params)
        assert all(np.array_equal(a, b) for a, b in zip(got, want, strict=True))
        assert not all(np.array_equal(a, b) for a, b in zip(got, other, strict=True))
    # The same pair on the same seeds as the matrix played it.
    pop = population.Population.read(two_rounds / population.FILE_NAME)
    flown = population.outcomes(params, "small", population.load_member(str(out), "pursuer", params, "small"),
                                population.load_member(str(out), "evader", params, "small"), EPISODES, 1_000_000)
    assert flown == pop.outcomes[2][2]
    meta, _ = checkpoint.read(out)
    assert meta["paired_from"]["evader"]["path"] == str(evader) and meta["arena"] == "small"
    before = out.read_bytes()
    capsys.readouterr()
    assert pair.main(["--pursuer", str(evader), "--evader", str(pursuer), "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err and out.read_bytes() == before
    assert pair.main(["--pursuer", str(out), "--evader", str(evader), "--out", str(out), "--force"]) == 2
    assert "one of the sources" in capsys.readouterr().err and out.read_bytes() == before
    assert pair.main(["--pursuer", str(tmp_path / "missing.ckpt"), "--evader", str(evader), "--out",
                      str(tmp_path / "b.ckpt")]) == 2
    assert "cannot read" in capsys.readouterr().err and not (tmp_path / "b.ckpt").exists()


def test_a_response_continuing_a_policy_explores_as_a_warm_start_does(params, two_rounds, tmp_path):
    """best_response_config resets the log std of a policy it continues (ppo.reset_log_std); the mean is kept."""
    from netcatch.training import ppo, task

    source = two_rounds / "round_01_pursuer" / train.CHECKPOINT_NAME
    _, src_cfg, src = runs.load_run(source, params)
    shrunk = {**src.params, "actor": jax.tree_util.tree_map_with_path(  # a source whose std PPO had shrunk
        lambda path, x: x - 2.0 if "Dense_3']['bias" in jax.tree_util.keystr(path) else x, src.params["actor"])}
    shrunk_ckpt = tmp_path / "shrunk" / train.CHECKPOINT_NAME
    checkpoint.save(shrunk_ckpt, src.replace(params=shrunk), checkpoint.read(source)[0])
    cfg = population.best_response_config(configs.CONFIGS["smoke"], "pursuer", [("apf", 1.0)], SMOKE_ROUND_STEPS,
                                          src_cfg.ppo.hidden, warm_start=False, name="response")
    assert cfg.reset_log_std_on_init
    state = train.train(cfg, "small", tmp_path / "run", resume=False, seed=0, p=params, max_iterations=0,
                        show_progress=False, init_from=shrunk_ckpt)
    _, obs = jax.vmap(lambda k: task.reset(params, "small", k))(jax.random.split(jax.random.PRNGKey(0), 64))
    actor = ppo.actor_of(cfg.ppo)
    for agent in range(2):
        def one(params_actor, agent=agent):
            return actor.apply(jax.tree_util.tree_map(lambda x: x[agent], params_actor), obs[:, agent])

        (mean, log_std), (mean_src, log_std_src) = one(state.params["actor"]), one(shrunk["actor"])
        np.testing.assert_array_equal(np.asarray(mean), np.asarray(mean_src))
        np.testing.assert_array_equal(np.asarray(log_std), cfg.ppo.log_std_init)
        assert np.all(np.asarray(log_std_src) < cfg.ppo.log_std_init - 1.5)


def test_plot_draws_the_matrix_and_the_mixtures(two_rounds, tmp_path):
    from netcatch.training import plot_run

    assert plot_run.main([str(two_rounds), "--out", str(tmp_path)]) == 0
    for name in ("payoff.png", "mixtures.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_exploit_trains_a_response_to_a_checkpoint_that_flies_it_unchanged(params, two_rounds, tmp_path, capsys):
    target = two_rounds / "round_01_pursuer" / train.CHECKPOINT_NAME
    out = tmp_path / "exploit"
    args = ["--config", "smoke", "--steps", str(SMOKE_ROUND_STEPS), "--pursuer", str(target), "--episodes",
            str(EPISODES), "--out", str(out)]
    assert exploit.main(args) == 0
    report = json.loads((out / "exploit.json").read_text())["pursuer"]
    assert set(report["against"]) == {"best_response", "hover", "apf"}
    escapes = {name: 1 - m["pursuer_win_rate"] for name, m in report["against"].items()}
    assert report["exploitability"] == max(escapes.values()) and report["response_payoff"] == escapes["best_response"]
    assert "exploitability" in capsys.readouterr().out
    # The response's opponent was the target's actor itself, in the pool, and the evader side alone learned.
    _, cfg, state = runs.load_run(out / "evader_response" / train.CHECKPOINT_NAME, params)
    _, _, target_state = runs.load_run(target, params)
    assert cfg.p_snapshot_pursuer == 1.0 and cfg.ppo.deterministic_snapshots
    target_actor = target_state.params["actor"]
    for pooled, actor in zip(jax.tree_util.tree_leaves(state.pool), jax.tree_util.tree_leaves(target_actor),
                             strict=True):
        np.testing.assert_array_equal(np.asarray(pooled)[0], np.asarray(actor))
    # Nothing is overwritten without --resume; a heuristic of the wrong side is named.
    before = (out / "exploit.json").read_bytes()
    assert exploit.main(args) == 2 and "--resume" in capsys.readouterr().err
    assert (out / "exploit.json").read_bytes() == before
    assert exploit.main([*args[:4], "--pursuer", "apf", "--out", str(tmp_path / "other")]) == 2
    assert "neither a heuristic" in capsys.readouterr().err


def test_diagnose_step_plays_a_change_beside_its_reverse_and_random_ones_of_its_size(params, two_rounds):
    from netcatch.training import step_probe

    trained = two_rounds / "round_01_pursuer" / train.CHECKPOINT_NAME
    untrained = two_rounds / "round_02_evader" / train.CHECKPOINT_NAME  # its pursuer is the random initialisation
    report = step_probe.probe(untrained, trained, "pursuer", "apf", params, EPISODES, 1, 0)
    assert set(report["rows"]) == {"before", "after", "reversed", "random_0"}
    assert all(v > 0 for v in report["mean_abs_change"].values())
    direct = exploit.measure(params, "small", population.load_member(str(trained), "pursuer", params, "small"),
                             population.load_member("apf", "evader", params, "small"), EPISODES,
                             step_probe.EPISODE_SEED)
    assert report["rows"]["after"]["deterministic"]["pursuer_win_rate"] == direct["pursuer_win_rate"]
    # Without a change the reverse and the random changes are the policy itself, deterministic and sampled alike.
    same = step_probe.probe(trained, trained, "pursuer", "apf", params, EPISODES, 1, 0)
    assert all(row == same["rows"]["before"] for row in same["rows"].values())
    assert same["rows"]["before"] == {**report["rows"]["after"]}
