"""`netcatch population`: competitive training as a population game (PSRO, Lanctot et al. 2017).

Each side keeps a population of frozen policies; the heuristics (pursuers PP and FRPN, evaders Hover
and APF) are members from the start. The meta-game is the matrix of the pursuer's wins of every
pursuer against every evader (seeded episodes, the same for every pairing): an episode is the
pursuer's when it ends with the evader out of the air, caught or crashed (were an evader's crash its
own win, crashing on purpose would be an evader's best response; it was one, docs/training.md). Its
Nash equilibrium, by linear programming (the game is zero-sum: the pursuer's payoff is its win rate,
the evader's the complement), gives each side's mixture. Round r trains a best response of one side
(pursuers in odd rounds, evaders in even ones) against the other side's mixture: every environment
draws its opponent from the mixture at each reset, the opponent flies deterministically (tanh of its
mean, as deployed and as evaluated) and never learns. `--opponent-floor` spreads a share of that mixture
evenly over all of the other side's members, so that a response does not forget the opponents the Nash
mixture leaves out (with the Nash mixture alone the rounds came to a pure saddle point and each response
lost to the heuristics it no longer met, docs/training.md). The new policy joins its population, its row
or column of the matrix is played, and the next round solves the larger game.

`--member SIDE=CKPT` adds a learned policy to a side from the start (e.g. the shipped pair, to see
whether and where the loop beats it); its checkpoint is copied into OUT/members/, so the folder
stays what it was when the original changes. A side's first best response starts from its last
given member, or where it has none from the configuration's warm start (behaviour cloning of PP or
APF; no anchor or demonstration is used afterwards), each later one from that side's previous best
response; a response started from a policy gets the configuration's initial exploration noise
back (PPO shrinks the std as it trains; continued as it was, the next response hardly explored).
OUT/population.json holds the members, every pairing's outcome counts, each round's mixtures and
wall time, written atomically after every round; OUT/round_RR_SIDE/ is that round's
`netcatch train` run. `--resume` continues where a stopped run was, within a round bit for bit like
`netcatch train --resume`; `--rounds` may then be raised. `netcatch plot OUT` draws the matrix as a
heatmap and the mixtures over rounds.
"""

from __future__ import annotations

# scipy (the meta-solver, about 1 s to import) and the modules that train (optax) are imported inside the functions
# that use them: reading a population.json (`netcatch plot`) loads neither.
import argparse
import dataclasses
import json
import sys
import time
import typing
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from netcatch import params as params_mod
from netcatch.layout import write_atomic
from netcatch.training import checkpoint, evaluate, policies, task

FILE_NAME = "population.json"
MEMBERS_DIR = "members"  # OUT's copies of the members given at the start
SIDES = ("pursuer", "evader")
HEURISTICS = {"pursuer": ("pp", "frpn"), "evader": ("hover", "apf")}  # the order of envs' heuristic index
OPPONENT_FLOOR = 0.25  # DEFAULT share of every response's opponents spread over all members (training_mixture)
PURSUER_WINS = ("catch", "evader_crash")  # the outcomes (task.DONE_REASONS) that are the pursuer's payoff


class PopulationError(ValueError):
    """A population folder that cannot be used as asked; the message names the problem."""


# ----------------------------------------------------------------------------------------------
# The meta-solver
# ----------------------------------------------------------------------------------------------


def nash(payoff: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """A Nash equilibrium of the zero-sum matrix game in which the row player receives payoff[i, j] and the column
    player pays it: (row mixture, column mixture, value), each mixture the solution of its linear programme (the
    row player maximises the payoff it is sure of, the column player minimises the one it may concede)."""
    from scipy.optimize import linprog

    a = np.asarray(payoff, np.float64)
    if a.ndim != 2 or 0 in a.shape or not np.all(np.isfinite(a)):
        raise ValueError(f"a payoff matrix needs finite entries and at least one row and column, not {a.shape}")
    m, n = a.shape
    # Row: maximise v s.t. (x^T A)_j >= v for every column j, sum x = 1, x >= 0. Variables (x, v).
    row = linprog(c=np.r_[np.zeros(m), -1.0], A_ub=np.c_[-a.T, np.ones(n)], b_ub=np.zeros(n),
                  A_eq=np.r_[np.ones(m), 0.0][None], b_eq=[1.0], bounds=[(0, None)] * m + [(None, None)],
                  method="highs")
    # Column: minimise w s.t. (A y)_i <= w for every row i, sum y = 1, y >= 0. Variables (y, w).
    col = linprog(c=np.r_[np.zeros(n), 1.0], A_ub=np.c_[a, -np.ones(m)], b_ub=np.zeros(m),
                  A_eq=np.r_[np.ones(n), 0.0][None], b_eq=[1.0], bounds=[(0, None)] * n + [(None, None)],
                  method="highs")
    if not (row.success and col.success):
        raise RuntimeError(f"linear programming failed: {row.message} / {col.message}")

    def mixture(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 0.0, None)
        return x / x.sum()

    return mixture(row.x[:m]), mixture(col.x[:n]), float(-row.fun)


def training_mixture(nash_mixture: np.ndarray, floor: float) -> np.ndarray:
    """The mixture a best response trains against: `floor` of the weight spread evenly over all of the other
    side's members, the rest as the Nash mixture has it. A response trained against the Nash mixture alone
    forgets what that mixture leaves out (a pure saddle point: one policy), and the next round exploits that."""
    if not 0.0 <= floor <= 1.0:
        raise ValueError(f"the opponent floor must be in [0, 1], not {floor}")
    return (1.0 - floor) * np.asarray(nash_mixture, float) + floor / len(nash_mixture)


def most_secure(payoff: np.ndarray) -> tuple[int, int]:
    """(row, column) of the pure strategies with the best guarantee: the row whose worst payoff is highest, the
    column whose worst (highest) payoff conceded is lowest; a population's single policy per side to ship."""
    a = np.asarray(payoff, np.float64)
    return int(np.argmax(a.min(axis=1))), int(np.argmin(a.max(axis=0)))


# ----------------------------------------------------------------------------------------------
# Best responses
# ----------------------------------------------------------------------------------------------


def override_ppo(base: typing.Any, settings: typing.Sequence[str]) -> typing.Any:
    """`base` (a TrainConfig) with PPOConfig fields set from KEY=VALUE strings (`--ppo learning_rate=5e-5`), each
    value parsed as the field's type; the name gains the settings, so runs of different settings are not
    mistaken for each other on --resume."""
    from netcatch.training import ppo

    fields = {f.name: f for f in dataclasses.fields(ppo.PPOConfig)}
    changes: dict[str, typing.Any] = {}
    for setting in settings:
        key, sep, text = setting.partition("=")
        if not sep or key not in fields or key == "hidden":
            raise PopulationError(f"--ppo {setting}: expected KEY=VALUE with KEY one of "
                                  f"{sorted(k for k in fields if k != 'hidden')}")
        kind = type(getattr(base.ppo, key))
        try:
            changes[key] = {"True": True, "False": False}[text] if kind is bool else kind(float(text)) \
                if kind is int else kind(text)
        except (KeyError, ValueError):
            raise PopulationError(f"--ppo {setting}: {text!r} is not a {kind.__name__}") from None
    if not changes:
        return base
    name = base.name + "".join(f"+{k}={v}" for k, v in changes.items())
    return dataclasses.replace(base, name=name, ppo=base.ppo.replace(**changes))


def other(side: str) -> str:
    return SIDES[1 - SIDES.index(side)]


def best_response_config(base: typing.Any, side: str, opponents: typing.Sequence[tuple[str, float]], steps: int,
                         hidden: tuple[int, ...], warm_start: bool, name: str) -> typing.Any:
    """The TrainConfig of `side`'s best response to a mixture of the other side's `opponents` ((heuristic name or
    checkpoint path, weight)): every environment's opponent a stand-in drawn from the mixture, the learned ones
    from a fixed pool in the order given, PPO alone (no demonstrations, no imitation loss) for `steps` steps, the
    warm start of `base` for `side` only when `warm_start`; a response started from a policy (not warm-started)
    explores as a warm start does (its log std back to log_std_init: the previous response's std had shrunk)."""
    foe = other(side)
    total = sum(w for _, w in opponents)
    if total <= 0 or any(w < 0 for _, w in opponents):
        raise ValueError(f"a mixture needs weights >= 0 that add up to more than 0, not {opponents}")
    heuristic = tuple(sum(w for s, w in opponents if s == h) / total for h in HEURISTICS[foe])
    learned = tuple(w / total for s, w in opponents if s not in HEURISTICS[foe])
    p_heuristic = sum(heuristic)
    imitation = None
    if warm_start and base.imitation is not None:
        teachers = {"pursuer_teacher": None, "evader_teacher": None}
        teachers[f"{side}_teacher"] = getattr(base.imitation, f"{side}_teacher")
        imitation = dataclasses.replace(base.imitation, **teachers)
    ppo_cfg = base.ppo.replace(total_env_steps=steps, hidden=hidden, imitation_coef=0.0,
                               snapshot_pool_size=len(learned), snapshot_every_iterations=0,
                               deterministic_snapshots=True)
    return dataclasses.replace(
        base, name=name, ppo=ppo_cfg, imitation=imitation, pp_demonstrations="none", eval_every_iterations=0,
        reset_log_std_on_init=True,
        **{f"p_heuristic_{foe}": p_heuristic, f"p_snapshot_{foe}": 1.0 - p_heuristic if learned else 0.0,
           f"heuristic_weights_{foe}": tuple(w / p_heuristic for w in heuristic) if p_heuristic else (0.5, 0.5),
           f"snapshot_weights_{foe}": tuple(w / sum(learned) for w in learned) if learned else (),
           f"p_heuristic_{side}": 0.0, f"p_snapshot_{side}": 0.0,
           f"heuristic_weights_{side}": (0.5, 0.5), f"snapshot_weights_{side}": ()})


def train_best_response(base: typing.Any, side: str, arena: str, run_dir: Path,
                        opponents: typing.Sequence[tuple[str, float]], steps: int, seed: int, p: params_mod.Params,
                        init_from: Path | None = None, show_progress: bool = True,
                        stall_timeout_s: float | None = 900.0, max_iterations: int | None = None
                        ) -> tuple[Path, int, bool]:
    """Train (or, where run_dir holds its checkpoint, continue) `side`'s best response to the mixture of
    `opponents` (heuristic names of the other side, or checkpoint paths, with weights > 0), at most
    `max_iterations` more. Returns (the checkpoint, the iterations done, whether the response is complete). The
    response has the learned opponents' networks (or base's), and starts from `init_from` or base's warm start."""
    from netcatch.training import runs, train

    checkpoints = [Path(s) for s, _ in opponents if s not in HEURISTICS[other(side)]]
    for path in checkpoints:
        if not path.is_file():
            raise PopulationError(f"{other(side)} '{path}' is neither a heuristic {HEURISTICS[other(side)]} nor a "
                                  "checkpoint")
    runs = [runs.load_run(path, p) for path in checkpoints]
    for path, (meta, _, _) in zip(checkpoints, runs, strict=True):
        if meta["arena"] != arena:
            raise PopulationError(f"{path}: trained in the {meta['arena']} arena, not {arena}")
    widths = {run_cfg.ppo.hidden for _, run_cfg, _ in runs}  # the pool holds one kind of network
    if len(widths) > 1:
        raise PopulationError(f"the learned opponents have different networks {sorted(widths)}; a pool holds one kind")
    cfg = best_response_config(base, side, opponents, steps, widths.pop() if widths else base.ppo.hidden,
                               warm_start=init_from is None, name=f"{base.name}_{side}_response")
    pool = None
    if runs:
        pool = jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]),
                                      *(state.params["actor"] for _, _, state in runs))
    ckpt = run_dir / train.CHECKPOINT_NAME
    start = checkpoint.read(ckpt)[0]["iteration"] if ckpt.exists() else 0
    state = train.train(cfg, arena, run_dir, resume=ckpt.exists(), seed=seed, p=p, max_iterations=max_iterations,
                        show_progress=show_progress, init_from=None if ckpt.exists() else init_from,
                        stall_timeout_s=stall_timeout_s, pool=pool)
    done = int(state.iteration)
    return ckpt, done - start, done >= cfg.ppo.iterations


def load_member(spec: str, role: str, p: params_mod.Params, arena: str) -> typing.Any:
    from netcatch.training import runs

    return runs.load_policy(spec, typing.cast(typing.Literal["pursuer", "evader"], role), p, arena)


def outcomes(p: params_mod.Params, arena: str, pursuer: typing.Any, evader: typing.Any, episodes: int,
             seed: int) -> dict[str, int]:
    """How many of the seeded episodes ended each way (task.DONE_REASONS)."""
    reasons, _ = evaluate.run_episodes(p, arena, pursuer, evader, episodes, seed, min(episodes, 500))
    return {name: int(np.sum(reasons == i)) for i, name in enumerate(task.DONE_REASONS) if name != "running"}


def pursuer_win_rate(counts: dict[str, int]) -> float:
    return sum(counts[k] for k in PURSUER_WINS) / sum(counts.values())


# ----------------------------------------------------------------------------------------------
# The population loop
# ----------------------------------------------------------------------------------------------


@dataclass
class Population:
    settings: dict[str, typing.Any]  # config, arena, seed, steps_per_round, episodes: fixed for the folder
    members: dict[str, list[dict[str, typing.Any]]]  # side -> [{"name", "spec"}] (spec: heuristic or path in OUT)
    outcomes: list[list[dict[str, int]]]  # [pursuer][evader] episodes ended by each done reason
    rounds: list[dict[str, typing.Any]]

    def rate(self, reasons: typing.Sequence[str] = PURSUER_WINS) -> np.ndarray:
        """(pursuers, evaders): the share of each pairing's episodes that ended by one of `reasons`."""
        return np.asarray([[sum(c[k] for k in reasons) / sum(c.values()) for c in row] for row in self.outcomes])

    def payoff(self) -> np.ndarray:
        """The pursuer's win rate (PURSUER_WINS), the meta-game's payoff."""
        return self.rate()

    def to_json(self) -> str:
        return json.dumps({"kind": "netcatch-population", **dataclasses.asdict(self)}, indent=1) + "\n"

    @classmethod
    def read(cls, path: Path) -> Population:
        try:
            data = json.loads(path.read_text())
            if data.pop("kind", None) != "netcatch-population":
                raise PopulationError(f"{path}: not a netcatch population file")
            data["settings"].setdefault("members", [])  # folders from before --member
            data["settings"].setdefault("opponent_floor", 0.0)  # folders from before --opponent-floor
            return cls(**data)
        except (OSError, json.JSONDecodeError, TypeError) as err:
            raise PopulationError(f"{path}: cannot be read as a population ({err})") from None


def spec_path(out: Path, spec: str) -> str:
    """A member's spec as load_policy takes it: a heuristic's name, or its checkpoint's path (kept relative to OUT
    in the file, so that the folder can move)."""
    return spec if spec in HEURISTICS["pursuer"] + HEURISTICS["evader"] else str(out / spec)


def play(pop: Population, out: Path, p: params_mod.Params, rows: typing.Iterable[int], cols: typing.Iterable[int],
         log: typing.Callable[[str], None]) -> None:
    """Play the matrix's pairings (rows x cols) on seeded episodes (the same seeds for every pairing)."""
    s = pop.settings
    arena, episodes = s["arena"], s["episodes"]
    for i in rows:
        pursuer = pop.members["pursuer"][i]
        for j in cols:
            evader = pop.members["evader"][j]
            c = outcomes(p, arena, load_member(spec_path(out, pursuer["spec"]), "pursuer", p, arena),
                         load_member(spec_path(out, evader["spec"]), "evader", p, arena), episodes,
                         1_000_000 + s["seed"])
            pop.outcomes[i][j] = c
            log(f"  {pursuer['name']} vs {evader['name']}: pursuer wins {pursuer_win_rate(c):.1%} (caught "
                f"{c['catch'] / episodes:.1%}) of {episodes} episodes")


def given_members(members: typing.Sequence[tuple[str, Path]], arena: str) -> list[tuple[str, str, Path]]:
    """(side, member name, checkpoint) of each given member, checked: a side, a readable checkpoint of `arena`."""
    given: list[tuple[str, str, Path]] = []
    for side, source in members:
        if side not in SIDES:
            raise PopulationError(f"a member's side is one of {SIDES}, not '{side}' (--member SIDE=CKPT)")
        meta = checkpoint.read(source)[0]
        if meta.get("arena") != arena:
            raise PopulationError(f"{source}: trained in the {meta.get('arena')} arena, not {arena}")
        name, k = f"{side}_{source.stem}", 1
        while any(n == name for _, n, _ in given):
            k += 1
            name = f"{side}_{source.stem}_{k}"
        given.append((side, name, source))
    return given


def run(base: typing.Any, arena: str, out: Path, rounds: int, steps_per_round: int, episodes: int, seed: int,
        p: params_mod.Params, resume: bool, show_progress: bool = True,
        stall_timeout_s: float | None = 900.0, max_iterations: int | None = None,
        members: typing.Sequence[tuple[str, Path]] = (), opponent_floor: float = OPPONENT_FLOOR) -> Population:
    """Play the population game in `out` up to `rounds` rounds (see the module docstring), stopping after
    `max_iterations` training iterations (a round left unfinished is continued by a resumed run). `members`:
    (side, checkpoint) of learned policies in the population from the start, after the heuristics;
    `opponent_floor`: the share of every response's opponents spread evenly over all members (training_mixture)."""
    def log(message: str) -> None:
        if show_progress:
            print(message, file=sys.stderr, flush=True)

    path = out / FILE_NAME
    settings = {"config": base.name, "arena": arena, "seed": seed, "steps_per_round": steps_per_round,
                "episodes": episodes, "members": [f"{side}={source}" for side, source in members],
                "opponent_floor": opponent_floor}
    if resume:
        if not path.exists():
            raise PopulationError(f"{path} not found: nothing to --resume (leave --resume out to start)")
        pop = Population.read(path)
        if pop.settings != settings:
            changed = {k: (pop.settings.get(k), v) for k, v in settings.items() if pop.settings.get(k) != v}
            raise PopulationError(f"{path}: was started with other settings (was, asked): {changed}")
    else:
        if out.exists() and any(out.iterdir()):
            raise PopulationError(f"{out} exists and is not empty: pass --resume to continue it, or another --out")
        given = given_members(members, arena)
        pop = Population(settings, {side: [{"name": h, "spec": h} for h in HEURISTICS[side]]
                                    + [{"name": name, "spec": str(source.resolve())} for s, name, source in given
                                       if s == side] for side in SIDES}, [], [])
        pop.outcomes = [[{} for _ in pop.members["evader"]] for _ in pop.members["pursuer"]]
        log("population: the matrix of the members at the start")
        play(pop, out, p, range(len(pop.members["pursuer"])), range(len(pop.members["evader"])), log)
        for side, name, source in given:  # the folder keeps its own copies (checked as read)
            checkpoint.copy(source, out / MEMBERS_DIR / f"{name}.ckpt")
            next(m for m in pop.members[side] if m["name"] == name)["spec"] = f"{MEMBERS_DIR}/{name}.ckpt"
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(path, pop.to_json())
    for r in range(len(pop.rounds) + 1, rounds + 1):
        if max_iterations is not None and max_iterations <= 0:
            log(f"population: stopped before round {r} (--iterations spent); --resume continues it")
            break
        side = SIDES[(r - 1) % 2]
        t0 = time.monotonic()
        x, y, value = nash(pop.payoff())
        mixture = training_mixture({"pursuer": x, "evader": y}[other(side)], opponent_floor)
        foes = pop.members[other(side)]
        opponents = [(spec_path(out, m["spec"]), float(w)) for m, w in zip(foes, mixture, strict=True) if w > 0]
        log(f"population round {r}: the {side}'s best response to "
            + ", ".join(f"{m['name']} {w:.2f}" for m, w in zip(foes, mixture, strict=True) if w > 0)
            + f" (game value {value:.3f})")
        own = [m for m in pop.members[side] if m["spec"] not in HEURISTICS[side]]
        run_dir = out / f"round_{r:02d}_{side}"
        ckpt, done, complete = train_best_response(
            base, side, arena, run_dir, opponents, steps_per_round, seed + r, p,
            init_from=out / own[-1]["spec"] if own else None, show_progress=show_progress,
            stall_timeout_s=stall_timeout_s, max_iterations=max_iterations)
        if not complete:
            log(f"population: stopped in round {r} after {done} iterations; --resume continues it")
            break
        if max_iterations is not None:
            max_iterations -= done
        pop.members[side].append({"name": f"{side}_r{r:02d}", "spec": str(ckpt.relative_to(out))})
        if side == "pursuer":
            pop.outcomes.append([{} for _ in pop.members["evader"]])
            play(pop, out, p, [len(pop.members["pursuer"]) - 1], range(len(pop.members["evader"])), log)
        else:
            for row in pop.outcomes:
                row.append({})
            play(pop, out, p, range(len(pop.members["pursuer"])), [len(pop.members["evader"]) - 1], log)
        response = pop.payoff()[-1, :] @ y if side == "pursuer" else pop.payoff()[:, -1] @ x
        x_new, y_new, value_new = nash(pop.payoff())
        pop.rounds.append({"round": r, "side": side, "member": pop.members[side][-1]["name"],
                           "opponent_mixture": [float(w) for w in mixture],
                           "best_response_payoff": float(response), "value_before": value,
                           "pursuer_mixture": [float(w) for w in x_new], "evader_mixture": [float(w) for w in y_new],
                           "value": value_new, "env_steps": steps_per_round, "wall_s": time.monotonic() - t0})
        write_atomic(path, pop.to_json())
        log(f"population round {r}: against the mixture {pop.members[side][-1]['name']} lets the pursuer win "
            f"{response:.1%}; "
            f"game value {value:.3f} -> {value_new:.3f}")
    return pop


def main(argv: list[str] | None = None) -> int:
    from netcatch.training import configs

    parser = argparse.ArgumentParser(prog="netcatch population", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", choices=sorted(configs.CONFIGS), default="cpu_best_response",
                        help="PPO settings and warm start of every best response (default: %(default)s)")
    parser.add_argument("--arena", choices=params_mod.ARENAS, default="small")
    parser.add_argument("--out", type=Path, required=True, help="population folder")
    parser.add_argument("--rounds", type=int, required=True, help="rounds to have played (odd: pursuer, even: evader)")
    parser.add_argument("--steps-per-round", type=float, required=True, help="environment steps of each best response")
    parser.add_argument("--episodes", type=int, default=1000, help="episodes per pairing of the matrix "
                                                                   "(default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resume", action="store_true", help="continue the population in --out")
    parser.add_argument("--iterations", type=int, default=None,
                        help="stop after this many more training iterations (--resume continues)")
    parser.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
    parser.add_argument("--stall-timeout-s", type=float, default=900.0,
                        help="as for netcatch train; 0: never (default: %(default)s)")
    parser.add_argument("--ppo", action="append", default=[], metavar="KEY=VALUE",
                        help="set a PPO setting of --config (repeatable), e.g. learning_rate=5e-5")
    parser.add_argument("--opponent-floor", type=float, default=OPPONENT_FLOOR, metavar="SHARE",
                        help="share of every response's opponents spread evenly over all of the other side's "
                             "members, the rest as the Nash mixture; 0: the Nash mixture alone (default: %(default)s)")
    parser.add_argument("--member", action="append", default=[], metavar="SIDE=CKPT",
                        help="a learned member from the start (repeatable; give the same ones with --resume), "
                             "e.g. evader=policies/small.ckpt")
    args = parser.parse_args(argv)
    members = []
    for item in args.member:
        side, sep, source = item.partition("=")
        if not sep or not source:
            parser.error(f"--member takes SIDE=CKPT, not '{item}'")
        members.append((side, Path(source)))
    if args.rounds < 0 or args.episodes < 1 or args.steps_per_round < 1:
        parser.error("--rounds must be >= 0, --episodes and --steps-per-round >= 1")
    if not 0.0 <= args.opponent_floor <= 1.0:
        parser.error(f"--opponent-floor must be in [0, 1], not {args.opponent_floor}")
    try:
        p = params_mod.load(args.params)
        base = override_ppo(configs.CONFIGS[args.config], args.ppo)
        pop = run(base, args.arena, args.out, args.rounds, int(args.steps_per_round), args.episodes, args.seed, p,
                  args.resume, stall_timeout_s=args.stall_timeout_s or None, max_iterations=args.iterations,
                  members=members, opponent_floor=args.opponent_floor)
    except (params_mod.ParamsError, checkpoint.CheckpointError, PopulationError, policies.PolicyLoadError) as err:
        print(f"netcatch population: error: {err}", file=sys.stderr)
        return 2
    x, y, value = nash(pop.payoff())
    print(format_matrix(pop, x, y, value))
    return 0


def format_matrix(pop: Population, x: np.ndarray, y: np.ndarray, value: float) -> str:
    names_e = [m["name"] for m in pop.members["evader"]]
    width = 2 + max(8, *(len(n) for n in names_e))
    lines = [f"pursuer win rate (caught or evader crashed; {pop.settings['episodes']} episodes per pairing); Nash "
             f"value {value:.3f}",
             " " * 14 + "".join(f"{n:>{width}}" for n in names_e) + f"{'mixture':>{width}}"]
    for i, member in enumerate(pop.members["pursuer"]):
        lines.append(f"{member['name']:<14}" + "".join(f"{v:>{width}.3f}" for v in pop.payoff()[i])
                     + f"{x[i]:>{width}.3f}")
    lines.append(f"{'mixture':<14}" + "".join(f"{w:>{width}.3f}" for w in y))
    i, j = most_secure(pop.payoff())
    lines.append(f"most secure single policies: pursuer {pop.members['pursuer'][i]['name']} (wins at least "
                 f"{pop.payoff()[i].min():.3f} against every evader), evader {pop.members['evader'][j]['name']} "
                 f"(no pursuer wins more than {pop.payoff()[:, j].max():.3f})")
    return "\n".join(lines)
