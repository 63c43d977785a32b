"""A scripted fake truck and tracker for controller tests (no MuJoCo, no point clouds).

A 1-D caricature of unloading that keeps the paper's failure modes. The pallet first
touches the surface when the fork reaches ``h_touch``; past that the fork has descended
``delta = h_touch - h + withdrawn * tan(surface_pitch)`` relative to the pallet's resting
line (backing out along a sloped surface changes it too). The pallet pivots on its first
contact: its pitch relative to the fork moves from 0 towards ``surface_pitch - tilt`` by
``atan(delta / L)``, but the tine must fit the pocket, so it never exceeds
``atan(room / L)`` (about 2.9 deg for a 45 mm tine in a 100 mm opening):

- "up" surface (negative pitch) with a horizontal fork: the far end touches first, the heel
  keeps bearing (limit switch on) and, if the mismatch exceeds the pocket, the fork wedges
  and cannot go further down (the chain cannot push);
- "down" surface: the near end touches first, the heel frees at once (switch off) while the
  tip still carries the far end;
- once the pallet lies flat, further descent opens a gap at heel and tip.

The tilt follows its reference through a first-order lag with a dead band, like imprecise
hydraulics; odometry integrates the drive command. The fake tracker reports the world's
truth (``relative_tilt``, ``height_offset``, the pallet's pose in o) with seeded noise.
The chassis travel ``chassis`` is the truth; the odometry the truck reports can be scaled
(``odometry_scale``) or frozen (``odometry_frozen``). While the fork backs out with the
pallet still bearing on it, the pallet moves with the chassis (``dragged``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from palletrack.kinematics import ForkState, se3
from palletrack.tracking import Frame, TrackingEstimate

PALLET_X = 1.2  # m: the pallet's centre ahead of the chassis origin at the start


@dataclass
class FakeWorld:
    surface_pitch: float  # rad, tilt convention (an "up" surface is negative)
    h_touch: float = 1.0
    h0: float = 1.15
    tilt0: float = 0.0
    L: float = 1.07
    room: float = 0.055
    tilt_tau: float = 0.4  # s
    tilt_deadband: float = math.radians(0.05)
    roll: float = 0.0
    eps: float = 1e-3  # contact tolerance (m)
    odometry_scale: float = 1.0
    odometry_frozen: bool = False
    stuck_to_fork: bool = False  # the pallet follows the fork whatever the contact says
    h: float = field(init=False)
    tilt: float = field(init=False)
    chassis: float = field(init=False, default=0.0)  # true chassis travel (m, forward +)
    odometry: float = field(init=False, default=0.0)  # what the truck reports
    pallet_x: float = field(init=False, default=0.0)  # pallet travel on the surface (m)
    dragged: float = field(init=False, default=0.0)  # distance backed out while in contact

    def __post_init__(self):
        self.h = self.h0
        self.tilt = self.tilt0

    # --- geometry --------------------------------------------------------------------
    @property
    def delta(self) -> float:
        return self.h_touch - self.h - self.chassis * math.tan(self.surface_pitch)

    @property
    def target(self) -> float:
        return self.surface_pitch - self.tilt

    @property
    def theta_max(self) -> float:
        return math.atan(self.room / self.L)

    @property
    def pivot(self) -> float:
        """|relative pitch| reached by pivoting on the first contact."""
        return min(abs(self.target), math.atan(max(self.delta, 0.0) / self.L), self.theta_max)

    @property
    def relative_tilt(self) -> float:
        return math.copysign(self.pivot, self.target) if self.delta > 0 else 0.0

    @property
    def flat(self) -> bool:
        return self.delta > 0 and abs(self.target) <= self.theta_max and self.pivot >= abs(self.target) - 1e-12

    @property
    def gap(self) -> float:
        """Uniform clearance once the pallet lies flat."""
        return self.delta - self.L * math.tan(abs(self.target)) if self.flat else 0.0

    @property
    def wedged(self) -> bool:
        return self.delta > 0 and not self.flat and self.pivot >= self.theta_max - 1e-12

    @property
    def limit_switch(self) -> bool:
        if self.delta <= self.eps:
            return True
        if self.target > 0:  # "down": the near end rests, the heel is free
            return False
        return self.gap <= self.eps

    @property
    def tip_bears(self) -> bool:
        if self.delta <= self.eps:
            return True
        if self.target > 0:
            return self.gap <= self.eps
        return self.wedged

    def state(self, stamp=None) -> ForkState:
        return ForkState(
            reach=0.0, fork_height=self.h, tilt=self.tilt, limit_switch=self.limit_switch, odometry=self.odometry, stamp=stamp
        )

    def advance(self, cmd, dt: float) -> None:
        h_prev = self.h
        self.h += cmd.lift_velocity * dt
        if cmd.lift_velocity < 0 and (self.wedged or (self.flat and self.gap > self.room)):
            self.h = h_prev  # the chain cannot push the fork down through the pallet
        err = cmd.tilt_reference - self.tilt
        if abs(err) > self.tilt_deadband:
            self.tilt += err * (1.0 - math.exp(-dt / self.tilt_tau))
        if cmd.drive_velocity < 0 and (self.limit_switch or self.tip_bears or self.stuck_to_fork):
            self.dragged += -cmd.drive_velocity * dt
            self.pallet_x += cmd.drive_velocity * dt
        self.chassis += cmd.drive_velocity * dt
        if not self.odometry_frozen:
            self.odometry += cmd.drive_velocity * dt * self.odometry_scale

    def T_o_pallet(self) -> np.ndarray:
        """The pallet's true pose in o (the chassis frame moves with the chassis)."""
        return se3.translation(PALLET_X + self.pallet_x - self.chassis, 0.0, self.h)


class FakeTracker:
    def __init__(self, world: FakeWorld, noise_deg: float = 0.02, seed: int = 0):
        self.world = world
        self.rng = np.random.default_rng(seed)
        self.noise = math.radians(noise_deg)
        self.started = False
        self.start_calls = 0
        self.update_calls = 0
        self.override: list[TrackingEstimate] = []  # queued estimates to return instead
        self.fail_start: str | None = None
        self.priors: list = []

    def start(self, points_C, state):
        self.start_calls += 1
        if self.fail_start:
            raise ValueError(self.fail_start)
        self.started = True

    def update(self, points_C, state, *, prior_T_o_pallet=None) -> TrackingEstimate:
        self.update_calls += 1
        self.priors.append(prior_T_o_pallet)
        if self.override:
            return self.override.pop(0)
        w = self.world
        T = w.T_o_pallet()
        T[0, 3] += self.rng.normal(0.0, 0.0005)
        return TrackingEstimate(
            valid=True,
            relative_tilt=w.relative_tilt + self.rng.normal(0.0, self.noise),
            pallet_tilt_change=w.relative_tilt + w.tilt - w.tilt0,
            height_offset=max(w.delta, 0.0),
            relative_roll=w.roll,
            converged=True,
            fitness=1.0,
            T_o_pallet=T,
        )


@dataclass
class Run:
    phases: list
    commands: list
    states: list
    times: list


class Camera:
    """Distinct fake frames (a frozen camera would repeat one), stamped as asked."""

    def __init__(self):
        self.seq = 0

    def __call__(self, stamp: float) -> Frame:
        self.seq += 1
        return Frame(np.array([[0.0, 0.0, float(self.seq)]]), stamp=stamp, seq=self.seq)


def run(controller, world: FakeWorld, t_end: float = 60.0, dt: float = 0.02, camera_every: int = 10,
        drop_state_after: float | None = None, drop_camera_after: float | None = None,
        frame_delay: float = 0.0, tail: float = 0.0, on_step=None) -> Run:
    """Drive ``controller`` against ``world`` at 50 Hz with a camera at 50/``camera_every`` Hz
    (each frame stamped ``frame_delay`` before the step that delivers it). After DONE or
    HALTED the loop goes on for ``tail`` s, so that the commands after the end are recorded.
    ``on_step(t, world)`` runs before each step (to inject faults)."""
    out = Run([], [], [], [])
    camera = Camera()
    t = 0.0
    t_stop = None
    for k in range(int(t_end / dt)):
        if on_step is not None:
            on_step(t, world)
        state = world.state(stamp=t)
        if drop_state_after is not None and t > drop_state_after:
            state = None
        frame = camera(t - frame_delay) if k % camera_every == 0 and k * dt >= frame_delay else None
        if drop_camera_after is not None and t > drop_camera_after:
            frame = None
        cmd = controller.step(t, state, frame)
        out.phases.append(cmd.phase)
        out.commands.append(cmd)
        out.states.append(world.state())
        out.times.append(t)
        if cmd.phase.value in ("done", "halted"):
            t_stop = t if t_stop is None else t_stop
            if t - t_stop >= tail - 1e-9:
                break
        world.advance(cmd, dt)
        t += dt
    return out
