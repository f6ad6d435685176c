"""A gymnasium environment with a continuous action space as a plant, through a state map.

flinn learns from *states*, and a gymnasium observation is not always one: Pendulum-v1
observes ``(cos theta, sin theta, theta_dot)``. A :class:`StateMap` says how to read the
state and how to put the environment at a given state (the loops start where flinn asks):

* ``Pendulum-v1`` (:data:`PENDULUM`): ``x = (theta, theta_dot)``, ``theta = atan2(sin, cos)``
  in ``(-pi, pi]`` (0 upright), rad and rad/s; set through ``env.unwrapped.state``. theta
  is ``periodic``: a swing over the top jumps by ``2 pi``, and logs are cut there.
* MuJoCo environments (:class:`MujocoStateMap`, chosen for any env with ``data.qpos``):
  ``x = (qpos, qvel)`` of ``env.unwrapped.data``, set with ``env.unwrapped.set_state``; the
  box of a limited joint is its ``jnt_range``, else unknown (``+-inf``). ``Reacher-v5``
  (and v4): the arm's two joints only, ``x = (q1, q2, q1dot, q2dot)``
  (:data:`MUJOCO_JOINTS`); its target is not state.

Another environment needs a state map of its own: write a plant file
(``--plant file.py:NAME``) whose ``NAME()`` returns ``GymnasiumLoop(env, your_map)``.

flinn steps the raw environment (``env.unwrapped``): no time limit, and termination is
ignored, so a loop runs for as long as flinn asks. The action is clipped to the action space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..errors import PlantError
from .base import require_period

__all__ = [
    "PENDULUM",
    "GymnasiumLoop",
    "MujocoStateMap",
    "PendulumStateMap",
    "StateMap",
    "gymnasium_plant",
    "state_map_for",
]


class StateMap(Protocol):
    """How to read an environment's state and put it at one (``env`` is ``env.unwrapped``)."""

    state_names: tuple[str, ...]

    def box(self, env: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` of the state, ``(n,)`` each (``+-inf`` where unknown)."""
        ...

    def observe(self, env: Any, observation: Any) -> np.ndarray:
        """The state ``(n,)`` after a reset or a step that returned ``observation``."""
        ...

    def restore(self, env: Any, x: np.ndarray) -> Any:
        """Put ``env`` at state ``x`` ``(n,)``; return its observation there."""
        ...


@dataclass(frozen=True)
class PendulumStateMap:
    """Pendulum-v1: observation ``(cos theta, sin theta, theta_dot)`` -> ``(theta, theta_dot)``.

    The environment integrates ``theta_ddot = 3 g / (2 l) sin(theta) + 3 / (m l^2) u`` by
    semi-implicit Euler at ``dt = 0.05`` s, with ``theta_dot`` clipped to +-8 rad/s and
    ``u`` to +-2 N m; ``theta = 0`` is upright."""

    state_names: tuple[str, ...] = ("theta", "theta_dot")
    #: theta wraps at +-pi: logs are cut there (:func:`~flinn.plants.wraps.split_at_wraps`).
    periodic: tuple[int, ...] = (0,)

    def box(self, env: Any) -> tuple[np.ndarray, np.ndarray]:
        speed = float(getattr(env, "max_speed", 8.0))
        return np.array([-math.pi, -speed]), np.array([math.pi, speed])

    def observe(self, env: Any, observation: Any) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float64)
        return np.array([math.atan2(obs[1], obs[0]), obs[2]])

    def restore(self, env: Any, x: np.ndarray) -> Any:
        env.state = np.asarray(x, dtype=np.float64).copy()
        return env._get_obs()


#: The state map of Pendulum-v1.
PENDULUM = PendulumStateMap()


@dataclass(frozen=True)
class MujocoStateMap:
    """A MuJoCo environment: ``x = (qpos, qvel)`` of ``env.data`` (``nq + nv`` states), or
    of the coordinates ``qpos_index`` and ``qvel_index`` alone.

    Names: ``q<i>`` and ``q<i>dot`` by (chosen) coordinate. The restore goes through
    ``env.set_state`` (which runs ``mj_forward``); coordinates left out of the state keep the
    values they have, so they must not act on the chosen ones (Reacher's target: a marker the
    arm never touches). An environment with actuator activations (``model.na > 0``) has more
    state than that and is refused."""

    nq: int
    nv: int
    #: the ``qpos`` and ``qvel`` addresses in the state, in order (None: all of them).
    qpos_index: tuple[int, ...] | None = None
    qvel_index: tuple[int, ...] | None = None

    @classmethod
    def of_joints(cls, model: Any, joints: tuple[str, ...]) -> MujocoStateMap:
        """The map onto the hinge or slide ``joints`` (names in ``model``, a ``MjModel``)."""
        import mujoco

        qpos, qvel = [], []
        for name in joints:
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j < 0 or int(model.jnt_type[j]) not in (2, 3):  # mjJNT_SLIDE, mjJNT_HINGE
                raise PlantError(f"the MuJoCo model has no hinge or slide joint {name!r}")
            qpos.append(int(model.jnt_qposadr[j]))
            qvel.append(int(model.jnt_dofadr[j]))
        return cls(int(model.nq), int(model.nv), tuple(qpos), tuple(qvel))

    @property
    def _qpos(self) -> list[int]:
        return list(range(self.nq) if self.qpos_index is None else self.qpos_index)

    @property
    def _qvel(self) -> list[int]:
        return list(range(self.nv) if self.qvel_index is None else self.qvel_index)

    @property
    def state_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(f"q{i + 1}" for i in range(len(self._qpos))) + tuple(
            f"q{i + 1}dot" for i in range(len(self._qvel))
        )

    def box(self, env: Any) -> tuple[np.ndarray, np.ndarray]:
        qpos = self._qpos
        size = len(qpos) + len(self._qvel)
        low, high = np.full(size, -np.inf), np.full(size, np.inf)
        if self.nq == self.nv:  # hinge and slide joints: one qpos per joint coordinate
            model = env.model
            for j in range(model.njnt):
                adr = int(model.jnt_qposadr[j])
                if model.jnt_limited[j] and adr in qpos:
                    low[qpos.index(adr)], high[qpos.index(adr)] = model.jnt_range[j]
        return low, high

    def observe(self, env: Any, observation: Any) -> np.ndarray:
        data = env.data
        return np.concatenate([data.qpos[self._qpos], data.qvel[self._qvel]]).astype(np.float64)

    def restore(self, env: Any, x: np.ndarray) -> Any:
        x = np.asarray(x, dtype=np.float64)
        qpos, qvel = env.data.qpos.copy(), env.data.qvel.copy()
        k = len(self._qpos)
        qpos[self._qpos], qvel[self._qvel] = x[:k], x[k:]
        env.set_state(qpos, qvel)
        return env._get_obs()


#: State maps by environment id (MuJoCo environments are recognised without one).
STATE_MAPS: dict[str, StateMap] = {"Pendulum-v1": PENDULUM}

#: MuJoCo environments whose state is some joints only, by name without the version: the
#: Reacher's arm (``joint0`` the shoulder, unlimited; ``joint1`` the elbow, +-3 rad), not
#: its target, a marker on two slide joints that the arm never moves.
MUJOCO_JOINTS: dict[str, tuple[str, ...]] = {"Reacher": ("joint0", "joint1")}


def state_map_for(env_id: str, env: Any) -> StateMap:
    """The state map of ``env_id`` (``env``: its ``env.unwrapped``), or a one-line refusal."""
    if env_id in STATE_MAPS:
        return STATE_MAPS[env_id]
    data, model = getattr(env, "data", None), getattr(env, "model", None)
    if data is not None and hasattr(data, "qpos") and hasattr(env, "set_state"):
        if int(getattr(model, "na", 0)) > 0:
            raise PlantError(
                f"gymnasium:{env_id} has actuator activations beyond qpos/qvel: write a plant "
                "file with its own state map (see flinn.plants.gymnasium)"
            )
        joints = MUJOCO_JOINTS.get(env_id.split("-v")[0])
        if joints is not None:
            return MujocoStateMap.of_joints(model, joints)
        return MujocoStateMap(int(model.nq), int(model.nv))
    known = ", ".join(sorted(STATE_MAPS))
    raise PlantError(
        f"gymnasium:{env_id}: flinn has no state map for it (it knows {known} and MuJoCo "
        "envs); write a plant file whose NAME() returns GymnasiumLoop(env, your_state_map)"
    )


class GymnasiumLoop:
    """One gymnasium environment as a :class:`~flinn.plants.base.LoopPlant`.

    Args:
        env: a gymnasium environment (``gym.make(...)``) with a ``Box`` action space.
        state_map: how to read and set its state (:class:`StateMap`).
        name: a label (default the env's id).
        seed: the seed of the environment's own generator (its first reset).
    """

    def __init__(self, env: Any, state_map: StateMap, name: str = "", seed: int = 0) -> None:
        space = env.action_space
        label = name or getattr(getattr(env, "spec", None), "id", "") or type(env).__name__
        _require_box(space, label)
        self.name = f"gymnasium:{label}"
        self.env = env.unwrapped
        self.state_map = state_map
        self.dt = float(self.env.dt)
        self.input_range = (
            np.asarray(space.low, dtype=np.float64),
            np.asarray(space.high, dtype=np.float64),
        )
        self._dtype = space.dtype
        self.state_names = tuple(state_map.state_names)
        self.periodic = tuple(getattr(state_map, "periodic", ()))
        self.env.reset(seed=seed)
        self.state_box = state_map.box(self.env)

    def reset(self, x0: np.ndarray) -> np.ndarray:
        """Put the environment at ``x0`` ``(n,)``; the state it reads back."""
        return self.state_map.observe(self.env, self.state_map.restore(self.env, x0))

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply ``u`` ``(m,)`` (clipped to the action space) for one ``env.dt``."""
        action = np.clip(np.asarray(u, dtype=np.float64), *self.input_range).astype(self._dtype)
        observation = self.env.step(action)[0]
        return self.state_map.observe(self.env, observation)

    def __repr__(self) -> str:
        return f"GymnasiumLoop({self.name!r}, dt={self.dt:g})"


def gymnasium_plant(env_id: str, dt: float | None = None, seed: int = 0) -> Any:
    """``gymnasium:ENV_ID`` as a batched plant: a :class:`~flinn.plants.batch.LoopBatch` of
    :class:`GymnasiumLoop` copies (copy ``i`` seeded ``seed + i``).

    Args:
        env_id: a registered environment with a continuous action space and a state map.
        dt: the model's sampling period, s: refused unless it is the environment's.

    Raises:
        PlantError: gymnasium missing, an unknown id, a discrete action space, no state
            map, or another sampling period (one line each).
    """
    from .batch import LoopBatch

    try:
        import gymnasium as gym
    except ImportError:
        raise PlantError(
            f"--plant gymnasium:{env_id}: gymnasium is not installed "
            "(pip install 'flinn[gymnasium]')"
        ) from None
    try:
        probe = gym.make(env_id)
    except Exception as exc:  # gymnasium raises its own Error, or ImportError for an extra
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise PlantError(f"--plant gymnasium:{env_id}: {reason}") from None
    _require_box(probe.action_space, env_id)
    state_map = state_map_for(env_id, probe.unwrapped)
    made = [0]

    def make() -> GymnasiumLoop:
        i, made[0] = made[0], made[0] + 1
        env = probe if i == 0 else gym.make(env_id)
        return GymnasiumLoop(env, state_map, env_id, seed=seed + i)

    plant = LoopBatch(make, name=f"gymnasium:{env_id}")
    require_period(plant, dt)
    return plant


def _require_box(space: Any, label: str) -> None:
    """Refuse (one line) an action space that is not a continuous ``Box`` of shape ``(m,)``."""
    if type(space).__name__ != "Box" or len(getattr(space, "shape", ())) != 1:
        raise PlantError(
            f"gymnasium:{label} has a {type(space).__name__} action space; flinn needs a "
            "continuous (Box) one of shape (m,)"
        )
