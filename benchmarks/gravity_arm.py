"""A user's MuJoCo robot as a plant file: a two-link arm swinging under gravity.

    flinn collect --model RUN --plant benchmarks/gravity_arm.py:GravityArm ...

Two 0.5 m links of 1 kg (capsules) on hinges about the same horizontal axis, hanging down at
``q = 0``: the shoulder ``q1`` (range +-1.5 rad) and the elbow ``q2`` relative to it (+-2.5
rad), each with damping 0.3 N m s and a motor, the shoulder's geared 40 N m and the elbow's
10 N m per unit action, actions in +-1. MuJoCo integrates it with RK4 at 2 ms, ten steps
per 0.02 s sampling period. Unlike gymnasium's Reacher (whose armature swamps the links,
so that it is nearly linear), its inertia matrix changes by a factor of 3 over the elbow's
range (the shoulder's 0.67 to 0.22 kg m^2) and gravity needs up to 9.8 N m at the shoulder:
a plant whose nonlinearity a law must cancel.

State ``x = (q1, q2, q1dot, q2dot)``, rad and rad/s; input the two actions.
"""

from __future__ import annotations

import numpy as np

ARM_XML = """
<mujoco model="gravity-arm">
  <compiler angle="radian"/>
  <option timestep="0.002" integrator="RK4" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="upper">
      <joint name="shoulder" type="hinge" axis="0 1 0" damping="0.3" limited="true"
             range="-1.5 1.5"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.03" mass="1"/>
      <body name="fore" pos="0 0 -0.5">
        <joint name="elbow" type="hinge" axis="0 1 0" damping="0.3" limited="true"
               range="-2.5 2.5"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.03" mass="1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="shoulder" gear="40" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="elbow" gear="10" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""
SUBSTEPS = 10  # MuJoCo steps of 2 ms per sampling period


class GravityArm:
    """One loop of the arm (flinn's ``LoopPlant``: ``reset(x0 (4,))``, ``step(u (2,))``).

    ``model`` and ``data`` are MuJoCo's own, for a model-based law to read."""

    name = "gravity-arm"
    dt = 0.02
    state_names = ("q1", "q2", "q1dot", "q2dot")
    input_range = ([-1.0, -1.0], [1.0, 1.0])

    def __init__(self) -> None:
        import mujoco

        self._mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_string(ARM_XML)
        self.data = mujoco.MjData(self.model)
        low, high = self.model.jnt_range[:, 0], self.model.jnt_range[:, 1]
        # The joints' ranges, and +-5 rad/s: where loops start and what "settled" scales by.
        self.state_box = (np.r_[low, -5.0, -5.0], np.r_[high, 5.0, 5.0])

    def reset(self, x0: np.ndarray) -> np.ndarray:
        """Put the arm at ``x0`` ``(4,)``; the state it is at."""
        x0 = np.asarray(x0, dtype=np.float64)
        self._mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:], self.data.qvel[:] = x0[:2], x0[2:]
        self._mujoco.mj_forward(self.model, self.data)
        return self._state()

    def step(self, u: np.ndarray) -> np.ndarray:
        """Hold the actions ``u`` ``(2,)`` (clipped to +-1) for one 0.02 s period."""
        self.data.ctrl[:] = np.clip(np.asarray(u, dtype=np.float64), -1.0, 1.0)
        self._mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)
        return self._state()

    def _state(self) -> np.ndarray:
        return np.r_[self.data.qpos, self.data.qvel].astype(np.float64)
