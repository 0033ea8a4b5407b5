"""One GT-MOAC run across many devices: the agents sharded over a one-axis device mesh.

The mesh has one axis, ``"agents"``, over ``N`` devices (:func:`agent_mesh`). The training
state's agent axis is split over it with ``NamedSharding(mesh, P("agents"))``: θ ``[n, S, A]``
and λ ``[n, M]`` on their first axis, the critic ``[D, n, M]`` on its second
(:func:`state_shardings`). Every table whose first axis is the agent axis is split the same
way, the rest is held whole by every device (:func:`table_shardings`). ``jax.jit`` partitions
the iteration (GSPMD) from the shardings of its inputs and of the state it returns, and XLA
inserts the communication the code implies as collectives: the sums over agents (the Gram
matrix, λ, the team objectives) become all-reduces. Where N divides n and the config has no
split Gram and no shrunk critic (the ``plain`` preset, not ``default``), the critic fit and
the actor gradients run per shard under ``shard_map`` (:func:`split_update`): agent i's fit reads
only its own weights and samples and its neighbours' states, and left to GSPMD the critic
kernels' computed-index gathers would bring the whole critic onto every device. Sharding
never changes what is computed, only where: a run on N devices gives the one-device numbers
up to the order of float sums (docs/devices.md has the collectives found in the compiled
program, the measured tolerance and the memory per device).

JAX places an array only where the device count divides the sharded axis. When N does not
divide n the state and tables cross the program boundary whole on every device, the
one-device iteration is partitioned by GSPMD alone (XLA pads the last shard), and the memory
saving is lost; choose n divisible by N.

The same code runs on one device, on N host devices of a CPU
(``XLA_FLAGS=--xla_force_host_platform_device_count=N``, set before JAX starts), on GPUs, and
over several processes after ``jax.distributed.initialize`` (the mesh then holds every
process's devices; :func:`gather` brings a state back to each process).
"""

from __future__ import annotations

import re
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from netmorl.algos import runner
from netmorl.algos.mesh import AXIS, agent_mesh, check_devices, place
from netmorl.algos.registry import Algorithm, Update, check_int
from netmorl.envs.base import NetworkedEnv

__all__ = [
    "AXIS",
    "COLLECTIVES",
    "ShardedCompiled",
    "SplitTrain",
    "agent_mesh",
    "check_devices",
    "collectives",
    "compile_sharded",
    "compile_spec_sharded",
    "gather",
    "make_train",
    "place",
    "split_update",
    "state_shardings",
    "table_shardings",
]

Metrics = dict[str, Any]


def _split(mesh: Mesh, shape: tuple[int, ...], axis: int) -> NamedSharding:
    """``axis`` of an array of ``shape`` split over the mesh when the device count divides
    it, else the array held whole by every device."""
    if len(shape) > axis and shape[axis] % mesh.size == 0:
        return NamedSharding(mesh, P(*([None] * axis), AXIS))
    return NamedSharding(mesh, P())


def state_shardings(state: Any, mesh: Mesh) -> Any:
    """The shardings of a GT-MOAC :class:`~netmorl.algos.gtmoac.State` (arrays or shapes):
    θ ``[n, S, A]`` and λ ``[n, M]`` split on axis 0, the critic ``[D, n, M]`` on axis 1,
    the step count whole."""
    return type(state)(
        theta=_split(mesh, state.theta.shape, 0),
        critic=_split(mesh, state.critic.shape, 1),
        lam=_split(mesh, state.lam.shape, 0),
        step=NamedSharding(mesh, P()),
    )


def table_shardings(tables: Any, n: int, mesh: Mesh) -> Any:
    """Shardings of an update's tables: each leaf whose first axis has length ``n`` (the
    per-agent tables) split on it, every other leaf whole."""

    def one(leaf: Any) -> NamedSharding:
        shape = np.shape(leaf)
        if shape and shape[0] == n:
            return _split(mesh, shape, 0)
        return NamedSharding(mesh, P())

    return jax.tree_util.tree_map(one, tables)


def gather(tree: Any) -> Any:
    """``tree`` as NumPy arrays, whole, in every process (an all-gather across processes
    where the arrays span several)."""
    from jax.experimental import multihost_utils

    def one(leaf: Any) -> np.ndarray:
        if isinstance(leaf, jax.Array) and not leaf.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(leaf, tiled=True))
        return np.asarray(leaf)

    return jax.tree_util.tree_map(one, tree)


def _layout(algorithm: Algorithm, env: NetworkedEnv, cfg: Any, mesh: Mesh) -> tuple[Any, Any]:
    """``(boundary, inside)``: the state's shardings at the program boundary
    (:func:`state_shardings`) and inside the iteration (the agent axis split even where N
    does not divide n: XLA then pads the last shard)."""
    if algorithm.name != "gtmoac":
        raise ValueError(f"--devices splits GT-MOAC's and neural GT-MOAC's agents; "
                         f"{algorithm.title} runs on one device (--devices 1)")
    shapes = jax.eval_shape(lambda: algorithm.init(jax.random.PRNGKey(0), env, cfg))
    inside = type(shapes)(
        theta=NamedSharding(mesh, P(AXIS)),
        critic=NamedSharding(mesh, P(None, AXIS)),
        lam=NamedSharding(mesh, P(AXIS)),
        step=NamedSharding(mesh, P()),
    )
    return state_shardings(shapes, mesh), inside


def _iteration(algorithm: Algorithm, env: NetworkedEnv, cfg: Any, mesh: Mesh) -> Update:
    """The iteration to partition: :func:`split_update` (the critic and the actor per
    shard) where N divides n and the config fits per shard, else the one-device iteration,
    left to GSPMD whole. The split Gram (G.12s) and the shrunk critics (C.1)–(C.3), the
    ``default`` preset's, read every agent's halves and both critics, so they take the
    whole iteration."""
    per_shard = not cfg.split_gram and cfg.shrink == "off"
    if mesh.size > 1 and env.spec.n % mesh.size == 0 and per_shard:
        return split_update(env, cfg, mesh)
    return algorithm.bind(env, cfg)


def _sharded_update(update: Update, inside: Any, tables: Any) -> Update:
    """``update`` whose iteration holds its state to ``inside`` on entry and exit (so a loop
    of iterations keeps the agents split), reading ``tables`` (already placed)."""

    def apply(tabs: Any, state: Any, key: jax.Array) -> tuple[Any, Metrics]:
        state = jax.lax.with_sharding_constraint(state, inside)
        state, metrics = update.apply(tabs, state, key)
        return jax.lax.with_sharding_constraint(state, inside), metrics

    return Update(apply=apply, tables=tables, constants=update.constants)


class ShardedCompiled(runner.Compiled):
    """:class:`~netmorl.algos.runner.Compiled` with the agents split over ``mesh``: the
    tables are placed once, :meth:`own` places the state, and every compiled program
    (``jax.jit`` of the unchanged iteration) is partitioned from those placements, so
    :func:`~netmorl.algos.runner.train_loop` (and ``netmorl train --devices N``) runs it as
    it runs one device.

    Attributes:
        mesh: the one-axis ``("agents",)`` mesh.
        state_sharding: the state's shardings (:func:`state_shardings`).
    """

    def __init__(self, algorithm: Algorithm, env: NetworkedEnv, cfg: Any, mesh: Mesh) -> None:
        super().__init__(algorithm, env, cfg)
        self.mesh = mesh
        self.state_sharding, inside = _layout(algorithm, env, cfg, mesh)
        update = _iteration(algorithm, env, cfg, mesh)
        tables = place(update.tables, table_shardings(update.tables, env.spec.n, mesh))
        self.update = _sharded_update(update, inside, tables)

    def own(self, state: Any) -> Any:
        """A copy of ``state`` laid out over the mesh, for the programs to consume."""
        return place(state, self.state_sharding)


def compile_sharded(algorithm: Algorithm, env: NetworkedEnv, cfg: Any,
                    devices: int) -> runner.Compiled:
    """``algorithm`` on ``env`` under ``cfg`` for ``devices`` devices: the plain
    :class:`~netmorl.algos.runner.Compiled` on one (its numbers untouched), else a
    :class:`ShardedCompiled` (neural GT-MOAC: a
    :class:`~netmorl.algos.neural_sharding.NeuralShardedCompiled`) over :func:`agent_mesh`."""
    if check_devices(devices) == 1:
        return runner.Compiled(algorithm, env, cfg)
    if algorithm.name == "neural":
        from netmorl.algos.neural_sharding import NeuralShardedCompiled

        return NeuralShardedCompiled(algorithm, env, cfg, agent_mesh(devices))
    return ShardedCompiled(algorithm, env, cfg, agent_mesh(devices))


class SplitTrain:
    """:func:`netmorl.algos.runner.make_train` with the agents split over a mesh: call it
    as ``train(key) -> (state, metrics)``, with the keys of a one-device run; the state is
    left spread over the mesh (:func:`gather` brings it back), the metrics
    ``[iterations, ...]`` are whole on every device. In a multi-process mesh every process
    calls it alike, with the same key.

    Attributes:
        mesh: the one-axis ``("agents",)`` mesh.
    """

    def __init__(self, algorithm: Algorithm, env: NetworkedEnv, cfg: Any, iterations: int,
                 mesh: Mesh) -> None:
        check_int("iterations", iterations, minimum=0)
        boundary, inside = _layout(algorithm, env, cfg, mesh)
        update = _iteration(algorithm, env, cfg, mesh)
        self.mesh = mesh
        self._tables = place(update.tables, table_shardings(update.tables, env.spec.n, mesh))
        sharded = _sharded_update(update, inside, self._tables)
        self._whole = NamedSharding(mesh, P())

        def run(tables: Any, key: jax.Array) -> tuple[Any, Metrics]:
            init_key, loop_key = jax.random.split(key)
            state = jax.lax.with_sharding_constraint(algorithm.init(init_key, env, cfg), inside)
            return runner.iterate(sharded, tables, state, loop_key, 0, iterations, iterations)

        self._program = jax.jit(run, out_shardings=(boundary, self._whole))
        self._compiled: Any = None

    def compile(self) -> Any:
        """The compiled program (``jax.stages.Compiled``: ``as_text()`` is its partitioned
        HLO, ``memory_analysis()`` its memory per device), compiled on the first call."""
        if self._compiled is None:
            key = place(jax.random.PRNGKey(0), self._whole)
            self._compiled = self._program.lower(self._tables, key).compile()
        return self._compiled

    def __call__(self, key: jax.Array) -> tuple[Any, Metrics]:
        return self.compile()(self._tables, place(key, self._whole))  # type: ignore[no-any-return]


def make_train(algorithm: Algorithm, env: NetworkedEnv, cfg: Any, iterations: int,
               mesh: Mesh) -> SplitTrain:
    """``train(key) -> (state, metrics)`` of ``iterations`` iterations with the agents split
    over ``mesh`` (:class:`SplitTrain`)."""
    return SplitTrain(algorithm, env, cfg, iterations, mesh)


def compile_spec_sharded(spec: Any, devices: int) -> runner.Compiled:
    """:func:`compile_sharded` for a run spec (``netmorl train --devices N``)."""
    from netmorl import algos

    check_devices(devices)
    env, cfg = spec.validate()
    return compile_sharded(algos.get(spec.algo), env, cfg, devices)


#: The HLO operations that move data between devices.
COLLECTIVES: tuple[str, ...] = ("all-reduce", "all-gather", "reduce-scatter",
                                "collective-permute", "all-to-all")
#: ``= TYPE op(`` with TYPE one shape or a tuple of shapes.
_COLLECTIVE = re.compile(r"=\s*(?:\([^()]*\)|\S+)\s+(" + "|".join(COLLECTIVES)
                         + r")(?:-start)?\(")


def collectives(hlo_text: str) -> dict[str, int]:
    """How many of each collective operation a compiled program's HLO text holds (an
    asynchronous pair ``…-start`` / ``…-done`` counts once), e.g. ``{"all-reduce": 9}``."""
    counts: dict[str, int] = {}
    for name in _COLLECTIVE.findall(hlo_text):
        counts[name] = counts.get(name, 0) + 1
    return counts


# ---- the critic and the actor per shard ------------------------------------------------------
def _local_learning(env: NetworkedEnv, cfg: Any, mesh: Mesh) -> Any:
    """GT-MOAC's critic fit and actor gradients with each device working on its own agents
    (``shard_map`` over ``"agents"``; n divisible by N).

    Agent i's TD fit and gradient read only its own weights, θ_i, rewards, actions and
    states, and its κ-hop neighbours' states (through the feature indices). So each device
    gets its agents' rows of everything and the whole ``[H, B, n]`` states (the one
    all-gather this step needs), and the critic weights never leave their device; GSPMD,
    left to itself, gathers the whole critic onto every device (docs/devices.md).

    Returns ``learn(fmap, critic, theta, states, actions, rewards_bar) -> (critic, td_rms,
    grads)`` with the shapes of :func:`netmorl.algos.gtmoac.fit_critic` and
    :func:`~netmorl.algos.gtmoac.actor_gradients`.
    """
    from netmorl.algos import gtmoac

    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    agents = P(AXIS)

    def learn_shard(fmap: Any, critic: jax.Array, theta: jax.Array, states: jax.Array,
                    own_states: jax.Array, actions: jax.Array, rewards_bar: jax.Array
                    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        # fmap: this device's rows (its ``source`` holds global ids into ``states``).
        critic, td_rms, grads = gtmoac.learn_step(fmap, critic, theta, states, actions,
                                                  rewards_bar, gamma, cfg, own_states)
        # every device holds as many agent-steps: the mean of the squares is the whole's
        return critic, jnp.sqrt(jax.lax.pmean(td_rms**2, AXIS)), grads

    def learn(fmap: Any, critic: jax.Array, theta: jax.Array, states: jax.Array,
              actions: jax.Array, rewards_bar: jax.Array) -> tuple[Any, ...]:
        rows = jax.tree_util.tree_map(lambda _: agents, fmap)
        step_agents = P(None, None, AXIS)
        split = jax.shard_map(
            learn_shard, mesh=mesh,
            in_specs=(rows, P(None, AXIS), agents, P(), step_agents, step_agents,
                      P(None, None, AXIS, None)),
            out_specs=(P(None, AXIS), P(), P(None, AXIS)),
            check_vma=False,  # the kernels' loops start from unsharded zeros
        )
        return split(fmap, critic, theta, states, states, actions, rewards_bar)  # type: ignore[no-any-return]

    return learn


def split_update(env: NetworkedEnv, cfg: Any, mesh: Mesh) -> Update:
    """GT-MOAC's iteration (:func:`netmorl.algos.gtmoac.bind`) with its critic fit and actor
    gradients per shard (:func:`_local_learning` in place of
    :func:`~netmorl.algos.gtmoac.learn_step`); sampling, the truncated rewards and the Pareto
    weights are the one-device code, partitioned by GSPMD. The same update function, so the
    numbers are ``gtmoac.bind(env, cfg)``'s up to float rounding (``tests/test_devices.py``)."""
    from netmorl.algos import gtmoac

    if env.spec.n % mesh.size:
        raise ValueError(f"the critic per shard needs n divisible by the device count; "
                         f"n = {env.spec.n}, {mesh.size} devices")
    base = gtmoac.bind(env, cfg)
    apply = gtmoac._update_fn(env, cfg, learn=_local_learning(env, cfg, mesh))
    return Update(apply=apply, tables=base.tables, constants=base.constants)
