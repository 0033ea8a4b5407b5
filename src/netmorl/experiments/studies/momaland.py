"""MOMAland's own learner on MOMAland's own problems, beside the neural GT-MOAC.

``netmorl reproduce momaland [--quick] --out DIR`` trains, on surround, escort and
multiwalker stability (stepped in host workers, docs/envs/host.md), at equal agent-steps:

* **MOMAPPO**: MOMAland's ``continuous_momappo.train`` (its networks, rollout loop, GAE,
  clipped losses, its supersuit and reward wrappers, unchanged), once per weight vector of
  morl-baselines' ``equally_spaced_weights`` for two objectives (the ``uniform`` weight
  generation of its script), each weight with ``1/K`` of the budget;
* **neural GT-MOAC** (κ = 1, central min-norm λ), its **independent** variant (κ = κ_r = 0)
  and its **centralized** one (κ = κ_r = n − 1), each one run of the whole budget through
  :func:`netmorl.experiments.run_store.run` (a run directory per variant under ``runs/``).

Beside them, two policies that learn nothing, for scale: the **uniform random** policy on
the action box and the **zero action** (the point of the box nearest 0, held every step).

Every policy is scored the same way: the team's discounted return vector
``V^m = Σ_t γ^t Σ_i r_i^m(t)`` (MOMAland's ``eval_mo`` sums over agents), γ = 0.99
(MOMAPPO's default), averaged over the held-out episodes of
:mod:`netmorl.algos.host_runner` (the same episode seeds for every method). A method's points
give its hypervolume, with MOMAland's reference point where its scripts state one, and its
expected utility (EUM, morl-baselines' definition, ``n_sample_weights = 10`` as MOMAPPO's
script; :func:`netmorl.mo.expected_utility`). Written: ``DIR/momaland.json``,
``DIR/report.md`` and ``DIR/runs/``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

import netmorl
from netmorl.algos import host_runner
from netmorl.mo import expected_utility, hypervolume, utility_weights
from netmorl.rollout import discounted_returns

__all__ = ["DRONE_SETTING", "NEURAL_OVERRIDES", "OBSERVATION_BOUNDS", "PROBLEMS",
           "BoundedObservations", "Budget", "budget_of", "momappo_adapter", "momappo_inputs",
           "momappo_policy", "reproduce_momaland", "team_values", "zero_action_policy"]

GAMMA = 0.99
_CONTINUOUS = "momaland.learning.cooperative_momappo.continuous_momappo"

#: Problem name → (env id, its arguments, MOMAland's hypervolume reference point or None,
#: where that point comes from). Multiwalker's is that of MOMAland's
#: ``learning/morl/train_mw_PCN.py`` and ``train_mw_GPILS.py``; MOMAland ships none for the
#: CrazyRL problems (its MOMAPPO script takes ``--ref-point`` from the command line).
PROBLEMS: dict[str, tuple[str, dict[str, Any], tuple[float, ...] | None, str]] = {
    "multiwalker": ("momaland:momultiwalker_stability_v0", {}, (-300.0, -300.0),
                    "momaland/learning/morl/train_mw_PCN.py"),
    "surround": ("momaland:surround_v0", {}, None, "none shipped"),
    "escort": ("momaland:escort_v0", {}, None, "none shipped"),
}

#: Problem name → the bound ``b`` of :class:`BoundedObservations` for MOMAPPO, where the
#: problem's observation box is unbounded. Multiwalker declares every one of its 31 entries
#: in ``(−inf, inf)``; in ten episodes of random actions every entry stays inside ±5
#: (``tests/test_study_momaland.py``), so the clip changes nothing a walker sees there and leaves
#: normalised inputs ``o / 5`` inside ``[−1, 1]``.
OBSERVATION_BOUNDS: dict[str, float] = {"multiwalker": 5.0}

#: Problem name → neural config fields its neural rows set beyond the budget's (κ, κ_r, B,
#: width). The drones' two objectives have returns about 100-fold apart (a point like
#: (−2.5, 743)), so their rows learn with the factors of ``reward_scale="auto"``
#: (docs/neural.md (N.0a)). A drone that drifts crashes (into the ground, the target or
#: another drone) and ends the episode, so holding still (the zero action) beats the
#: uniform policy and the default unit-scale Gaussian start (clipped to the box, it moves
#: more than the uniform policy) scores below both; the drones' rows start at
#: ``init_log_std = −1.5`` (σ₀ ≈ 0.22, docs/neural.md (N.0g)) and take plain gradient steps
#: of the clipped min-norm direction (``actor_optimizer="sgd"``, step 0.01), since Adam's
#: per-coordinate steps of full size turn the first noisy directions into a drift of the
#: mean action. ``benchmarks/momaland_diagnosis.py`` compares these settings (docs/study.md).
#: Multiwalker's rows keep the defaults.
DRONE_SETTING: dict[str, Any] = {"reward_scale": "auto", "init_log_std": -1.5,
                                 "actor_optimizer": "sgd", "actor_lr": 0.01}
NEURAL_OVERRIDES: dict[str, dict[str, Any]] = {"surround": DRONE_SETTING,
                                                "escort": DRONE_SETTING}


@dataclass(frozen=True)
class Budget:
    """The study's sizes: ``iterations`` × ``batch_size`` episodes of ``horizon`` steps per
    neural run (CrazyRL's episodes are 200 steps long whatever ``horizon``; multiwalker's
    ``max_cycles`` is set to it), ``weights`` MOMAPPO weight vectors, ``hidden`` width; every
    method is run once per seed of ``seeds``."""

    iterations: int
    batch_size: int
    multiwalker_horizon: int
    weights: int
    steps_per_update: int
    hidden: int
    seeds: tuple[int, ...] = (0,)


def budget_of(quick: bool) -> Budget:
    """The full study's budget (17 min of wall time on two loaded cores, docs/study.md), or
    the ``--quick`` one (minutes)."""
    if quick:
        return Budget(iterations=2, batch_size=2, multiwalker_horizon=50, weights=2,
                      steps_per_update=100, hidden=32)
    return Budget(iterations=4, batch_size=4, multiwalker_horizon=150, weights=2,
                  steps_per_update=200, hidden=64, seeds=(0, 1))


# ---- MOMAland's MOMAPPO ----------------------------------------------------------------------
class BoundedObservations(BaseParallelWrapper):
    """A parallel env whose observation box is ``[max(low, −b), min(high, b)]`` and whose
    observations are clipped into it: what supersuit's ``normalize_obs_v0`` (inside
    MOMAPPO's ``train``) needs to rescale an unbounded box to ``[−1, 1]``. Everything else
    is the wrapped env's (PettingZoo's wrapper passes attribute look-ups through)."""

    def __init__(self, env: Any, bound: float) -> None:
        if not (np.isfinite(bound) and bound > 0):
            raise ValueError(f"observation bound must be a finite number > 0, got {bound!r}")
        super().__init__(env)
        self.bound = float(bound)

    def observation_space(self, agent: Any) -> Any:
        from gymnasium.spaces import Box

        space = self.env.observation_space(agent)
        low = np.maximum(space.low, -self.bound).astype(space.dtype)
        high = np.minimum(space.high, self.bound).astype(space.dtype)
        return Box(low, high, dtype=space.dtype)

    def _clipped(self, observations: dict[Any, Any]) -> dict[Any, Any]:
        return {agent: np.clip(obs, -self.bound, self.bound).astype(np.asarray(obs).dtype)
                for agent, obs in observations.items()}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        observations, infos = self.env.reset(seed=seed, options=options)
        return self._clipped(observations), infos

    def step(self, actions: dict[Any, Any]) -> Any:
        observations, *rest = self.env.step(actions)
        return (self._clipped(observations), *rest)


def bounded_factory(factory: Any, bound: float | None) -> Any:
    """``factory`` itself where ``bound`` is None, else one that wraps each of its envs in
    :class:`BoundedObservations` (``bound``)."""
    if bound is None:
        return factory
    return lambda: BoundedObservations(factory(), bound)


def _load_continuous() -> Any:
    """MOMAland's ``continuous_momappo`` module (morl-baselines' names its script part
    imports bound to stand-ins where morl-baselines, which needs torch, is not installed)."""
    from netmorl.algos import momappo_bridge

    with momappo_bridge._script_only_modules():
        return importlib.import_module(_CONTINUOUS)


def momappo_policy(factory: Any, weights: np.ndarray, seed: int, timesteps: int,
                   steps_per_update: int) -> tuple[Any, Any]:
    """MOMAland's ``train(args, env, weights, key)`` on a fresh ``factory()`` env with the
    module globals its script's ``__main__`` sets; ``(actor module, actor params)``.

    ``timesteps`` joint steps (each is ``n`` agent-steps), ``steps_per_update`` per update;
    every other argument is the script's default, but γ = :data:`GAMMA`.
    """
    module = _load_continuous()
    env = factory()
    args = argparse.Namespace(
        seed=seed, num_steps_per_epoch=steps_per_update, timesteps_per_weight=timesteps,
        update_epochs=2, num_minibatches=2, gamma=GAMMA, lr=1e-3, gae_lambda=0.99,
        clip_eps=0.2, ent_coef=0.0, vf_coef=0.8, max_grad_norm=0.5,
        actor_net_arch=[256, 256], critic_net_arch=[256, 256], activation="tanh",
        anneal_lr=True, debug=False, track=False)
    action_space = env.action_space(env.possible_agents[0])
    actor = module.Actor(action_space.shape[0], net_arch=args.actor_net_arch,
                         activation=args.activation)
    critic = module.Critic(net_arch=args.critic_net_arch, activation=args.activation)
    values = {"args": args, "env": env, "actor": actor, "critic": critic,
              "vmapped_get_value": jax.vmap(critic.apply, in_axes=(None, 0)),
              "single_action_space": action_space, "current_timestep": 0,
              "start_time": time.time()}
    critic.apply = jax.jit(critic.apply)  # as the script does
    for name, value in values.items():
        setattr(module, name, value)
    for program in (module._ma_get_pi, module._ma_sample_and_log_prob_from_pi):
        program.clear_cache()  # they read the globals when traced: of this env and actor
    out = module.train(args, env, np.asarray(weights, np.float64), jax.random.PRNGKey(seed))
    env.close()
    return actor, out["runner_state"][0].params


def momappo_adapter(factory: Any, actor: Any, params: Any) -> Any:
    """MOMAPPO's actor as a host policy: each raw observation ``obs [B, n, d]`` rescaled to
    ``[−1, 1]`` from its box (supersuit's ``normalize_obs_v0``), the agent's one-hot id
    appended (``agent_indicator_v0``), then a draw of the actor's Gaussian. A
    :class:`BoundedObservations` factory's clipping is applied first, as in training."""
    env = factory()
    bound = env.bound if isinstance(env, BoundedObservations) else None
    space = env.observation_space(env.possible_agents[0])
    low = np.asarray(space.low, np.float32).reshape(-1)
    high = np.asarray(space.high, np.float32).reshape(-1)
    env.close()
    # Sampled inside the compiled function: a distrax distribution cannot leave jit.
    draw = jax.jit(lambda p, x, k: actor.apply(p, x).sample(seed=k))

    def policy(obs: np.ndarray, key: jax.Array) -> np.ndarray:
        if bound is not None:
            obs = np.clip(obs, -bound, bound)
        inputs = momappo_inputs(obs, low, high)
        return np.asarray(draw(params, jnp.asarray(inputs), key), np.float32)

    return policy


def momappo_inputs(obs: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``obs [..., n, d]`` → ``[..., n, d + n]``: ``2 (o − low) / (high − low) − 1`` and the
    agent's one-hot id, what MOMAPPO's wrapped env gives its actor."""
    n = obs.shape[-2]
    scaled = (np.asarray(obs, np.float32) - low) / (high - low) * 2.0 - 1.0
    ids = np.broadcast_to(np.eye(n, dtype=np.float32), (*obs.shape[:-2], n, n))
    return np.concatenate([scaled, ids], axis=-1)


# ---- the common score ------------------------------------------------------------------------
def team_values(env: Any, policy: Any, key: jax.Array,
                episodes: int = host_runner.HELDOUT_EPISODES) -> np.ndarray:
    """``[M]`` mean over ``episodes`` of ``V^m = Σ_t γ^t Σ_i r_i^m(t)`` (module docstring)."""
    batch = env.collect(policy, key, episodes)
    gamma = jnp.asarray(env.observed_spec.gamma, jnp.float32)
    returns = discounted_returns(jnp.asarray(batch.rewards).sum(axis=-2), gamma)
    return np.asarray(returns, np.float64).mean(axis=0)


def zero_action_policy(spec: Any) -> Any:
    """The policy that sends every agent, every step, ``clip(0, low, high)`` of the action
    box (``[B, n, k]``)."""
    space = spec.action_space
    if space.is_discrete:
        raise ValueError(f"the zero action needs a box action space, got {space.kind!r}")
    point = np.clip(0.0, np.asarray(space.low, np.float32), np.asarray(space.high, np.float32))

    def policy(obs: np.ndarray, key: jax.Array) -> np.ndarray:
        return np.broadcast_to(point, (*obs.shape[:2], space.size)).astype(np.float32)

    return policy


def heldout_key(seed: int) -> jax.Array:
    """The held-out evaluation key of seed ``seed`` (that of :mod:`host_runner`'s runs)."""
    _, loop_key = jax.random.split(jax.random.PRNGKey(seed))
    return jax.random.fold_in(loop_key, host_runner.HELDOUT_STREAM)


# ---- the study -------------------------------------------------------------------------------
def _env_kwargs(name: str, budget: Budget) -> dict[str, Any]:
    env_id, kwargs, _, _ = PROBLEMS[name]
    extra = {"max_cycles": budget.multiwalker_horizon} if name == "multiwalker" else {}
    return {**kwargs, **extra, "gamma": GAMMA}


def _neural_variants(n: int, diameter: int) -> list[tuple[str, int]]:
    """``(name, κ)`` of the three variants; the centralized one is dropped where
    ``n − 1``-hop balls are the 1-hop ones (a complete graph: the same run as κ = 1)."""
    variants = [("neural GT-MOAC (κ=1)", 1), ("independent (κ=0)", 0)]
    if diameter > 1:
        variants.append((f"centralized (κ={n - 1})", n - 1))
    return variants


def _neural_row(name: str, label: str, kappa: int, budget: Budget, seed: int, out: Path,
                log: Any) -> dict[str, Any]:
    from netmorl.experiments.run_store.run import run
    from netmorl.experiments.run_store.spec import RunSpec

    env_id = PROBLEMS[name][0]
    overrides = {"kappa": kappa, "reward_hop": kappa, "batch_size": budget.batch_size,
                 "hidden": budget.hidden, **NEURAL_OVERRIDES.get(name, {})}
    spec = RunSpec(env_id=env_id, env_kwargs=_env_kwargs(name, budget), algo="neural",
                   overrides=overrides, iterations=budget.iterations, seed=seed)
    started = time.perf_counter()
    target = out / "runs" / name / f"kappa{kappa}-s{seed}"
    # A study run again picks up its finished (or killed) runs instead of training anew.
    summary = run(spec, target, resume=target.is_dir(), progress=False)
    n = summary["n_agents"]
    log(f"{name} {label} seed {seed}: J {summary['J']} ({time.perf_counter() - started:.0f} s)")
    return {"problem": name, "method": label, "seed": seed,
            "points": [[n * v for v in summary["J"]]],
            "agent_steps": summary["agent_steps"], "run": spec.run_name(),
            "wall_s": time.perf_counter() - started}


def _momappo_row(name: str, agent_steps: int, budget: Budget, seed: int,
                 log: Any) -> dict[str, Any]:
    env_id, _, _, _ = PROBLEMS[name]
    kwargs = _env_kwargs(name, budget)
    env: Any = netmorl.make(env_id, **kwargs)
    # The problem's own ParallelEnv, as the workers build it, bounded where it must be.
    factory = bounded_factory(env.factory, OBSERVATION_BOUNDS.get(name))
    n = env.observed_spec.n
    grid = np.linspace(0.0, 1.0, budget.weights)
    weights = np.stack([grid, 1.0 - grid], axis=1)
    timesteps = agent_steps // (n * budget.weights)
    started = time.perf_counter()
    row: dict[str, Any] = {"problem": name, "method": "MOMAland MOMAPPO", "seed": seed,
                           "weights": weights.tolist()}
    try:
        points = []
        for w in weights:
            actor, params = momappo_policy(factory, w, seed, timesteps,
                                           budget.steps_per_update)
            points.append(team_values(env, momappo_adapter(factory, actor, params),
                                      heldout_key(seed)).tolist())
        updates = timesteps // budget.steps_per_update
        row.update(points=points, agent_steps=budget.weights * updates *
                   budget.steps_per_update * n)
    except (AssertionError, ImportError, ValueError, RuntimeError, TypeError) as err:
        # MOMAland's code refusing the problem (or absent): one line in the row, not a crash.
        row.update(points=[], agent_steps=0,
                   failure=f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}")
    finally:
        env.close()
    row["wall_s"] = time.perf_counter() - started
    log(f"{name} MOMAPPO seed {seed}: {row.get('failure') or row['points']}")
    return row


def _reference_rows(name: str, budget: Budget, seed: int, log: Any) -> list[dict[str, Any]]:
    """The uniform random and zero-action rows of ``name`` on seed ``seed``'s held-out
    episodes (no training: 0 agent-steps)."""
    from netmorl.envs.host import uniform_policy

    env: Any = netmorl.make(PROBLEMS[name][0], **_env_kwargs(name, budget))
    rows = []
    try:
        for label, make_policy in (("uniform random (reference)", uniform_policy),
                                   ("zero action (reference)", zero_action_policy)):
            point = team_values(env, make_policy(env.observed_spec), heldout_key(seed))
            rows.append({"problem": name, "method": label, "seed": seed,
                         "points": [point.tolist()], "agent_steps": 0})
            log(f"{name} {label} seed {seed}: {point.tolist()}")
    finally:
        env.close()
    return rows


def _scores(row: dict[str, Any], ref: tuple[float, ...] | None) -> dict[str, Any]:
    points = np.asarray(row["points"], np.float64)
    if not len(points):
        return {"hypervolume": None, "expected_utility": None}
    return {"hypervolume": None if ref is None else hypervolume(points, np.asarray(ref)),
            "expected_utility": expected_utility(points, utility_weights(points.shape[1], 10))}


def reproduce_momaland(out: Path | str, *, quick: bool = False, log: Any = print) -> Path:
    """Run the study into ``out`` and return the path of its ``report.md``. Seed after seed,
    each problem in turn: both files are rewritten after every (seed, problem), so a run
    stopped early has every problem at its first seed before any at its second, and says
    (``finished`` false) that it stopped."""
    out = Path(out)
    budget = budget_of(quick)
    begin = time.perf_counter()
    rows: list[dict[str, Any]] = []
    report = out / "report.md"
    last = (budget.seeds[-1], list(PROBLEMS)[-1])
    for seed in budget.seeds:
        for name, (env_id, _, ref, _) in PROBLEMS.items():
            env: Any = netmorl.make(env_id, **_env_kwargs(name, budget))
            spec = env.observed_spec
            env.close()
            neural_rows = [_neural_row(name, label, kappa, budget, seed, out, log)
                           for label, kappa in _neural_variants(spec.n, spec.graph.diameter())]
            problem_rows = [_momappo_row(name, neural_rows[0]["agent_steps"], budget, seed, log),
                            *neural_rows, *_reference_rows(name, budget, seed, log)]
            rows += [{**row, **_scores(row, ref)} for row in problem_rows]
            payload = {"budget": asdict(budget), "quick": quick, "gamma": GAMMA, "rows": rows,
                       "summary": summarize(rows), "finished": (seed, name) == last,
                       "reference_points": {k: v[2] for k, v in PROBLEMS.items()},
                       "neural_overrides": {k: NEURAL_OVERRIDES.get(k, {}) for k in PROBLEMS},
                       "wall_time_s": time.perf_counter() - begin}
            _write(out / "momaland.json", json.dumps(payload, indent=1))
            _write(report, report_text(payload))
    return report


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (problem, method), in first-seen order: the seeds, and the mean and sample
    standard deviation over seeds of HV and EUM (None where a seed has none)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["problem"], row["method"]), []).append(row)
    summary = []
    for (problem, method), group in groups.items():
        entry: dict[str, Any] = {"problem": problem, "method": method,
                                 "seeds": [row.get("seed", 0) for row in group],
                                 "agent_steps": group[0]["agent_steps"]}
        for measure in ("hypervolume", "expected_utility"):
            values = [row[measure] for row in group]
            missing = None in values
            entry[f"{measure}_mean"] = None if missing else float(np.mean(values))
            entry[f"{measure}_std"] = (None if missing or len(values) < 2
                                       else float(np.std(values, ddof=1)))
        summary.append(entry)
    return summary


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _number(value: Any) -> str:
    return "–" if value is None else f"{value:.4g}"


def _mean_std(entry: dict[str, Any], measure: str) -> str:
    mean, std = entry[f"{measure}_mean"], entry[f"{measure}_std"]
    if mean is None:
        return "–"
    return f"{mean:.4g}" if std is None else f"{mean:.4g} ± {std:.2g}"


def summary_table(payload: dict[str, Any]) -> list[str]:
    """The markdown table of :func:`summarize`'s entries (the README's and the report's)."""
    lines = ["| problem | method | seeds | agent-steps per seed | HV | EUM |",
             "|---|---|---|---|---|---|"]
    for entry in payload["summary"]:
        lines.append(f"| {entry['problem']} | {entry['method']} | {len(entry['seeds'])} | "
                     f"{entry['agent_steps']} | {_mean_std(entry, 'hypervolume')} | "
                     f"{_mean_std(entry, 'expected_utility')} |")
    return lines


def report_text(payload: dict[str, Any]) -> str:
    """``report.md`` from the study's JSON payload."""
    # As the JSON holds it (a tuple there is a list), so the report written during a run is
    # the one written from its JSON.
    budget = {k: list(v) if isinstance(v, tuple) else v for k, v in payload["budget"].items()}
    lines = [
        "# MOMAland's MOMAPPO beside the neural GT-MOAC",
        "",
        f"{'Quick' if payload['quick'] else 'Full'} budget: {budget}; γ = {payload['gamma']}; "
        f"{payload['wall_time_s']:.0f} s in all.",
        "" if payload.get("finished", True) else
        "\n**Stopped before the end**: the rows below are those of the (seed, problem) pairs "
        "that had finished; the seeds column says how many each mean is over.\n",
        "Points are team discounted returns `V = Σ_t γ^t Σ_i r_i` on the same held-out "
        "episodes for every method; HV uses MOMAland's reference point where it ships one, "
        "EUM averages over 10 weights. Mean ± sample standard deviation over seeds:",
        "",
        *summary_table(payload),
        "",
        "Every run:",
        "",
        "| problem | method | seed | points | agent-steps | HV | EUM | note |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in payload["rows"]:
        points = "; ".join("(" + ", ".join(f"{v:.3g}" for v in p) + ")" for p in row["points"])
        lines.append(f"| {row['problem']} | {row['method']} | {row.get('seed', 0)} | "
                     f"{points or '–'} | {row['agent_steps']} | "
                     f"{_number(row['hypervolume'])} | {_number(row['expected_utility'])} | "
                     f"{row.get('failure', '')} |")
    bounds = ", ".join(f"{k}: ±{v}" for k, v in OBSERVATION_BOUNDS.items())
    lines += [
        "", "Reference points: " + ", ".join(
            f"{k}: {v} ({PROBLEMS[k][3]})" for k, v in payload["reference_points"].items()),
        "where none is shipped the HV column is empty (EUM needs no reference point).",
        "Neural config beyond the budget: " + "; ".join(
            f"{k}: " + (", ".join(f"{f}={v}" for f, v in fields.items()) or "defaults")
            for k, fields in payload.get("neural_overrides", {}).items()) + ".",
        "On a complete graph (surround, escort: 4 drones) the κ = n − 1 ball is the κ = 1 "
        "ball, so the centralized variant is that run and is not listed twice.",
        "The two reference rows learn nothing (0 agent-steps): the uniform random policy on "
        "the action box, and the zero action held every step.",
        f"MOMAPPO sees unbounded observation boxes clipped to a fixed bound ({bounds}) so "
        "that supersuit's `normalize_obs_v0` can rescale them; the other methods see the raw "
        "observations.",
        PUBLISHED_NOTE, ""]
    return "\n".join(lines)


#: What MOMAland publishes for these settings (the report's last line).
PUBLISHED_NOTE = ("MOMAland's published figures (those of its paper) are not put beside these "
                  "numbers: the installed momaland 0.2.0 ships no results or figures (only its "
                  "problems' assets and road networks), and this machine reaches no network "
                  "beyond package registries.")
