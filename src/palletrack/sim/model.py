"""The MuJoCo scene, generated from the config: reach truck, pallet, load, target surface.

:func:`build_scene` lays the scene out (:mod:`.layout`), writes it as MJCF
(:mod:`.mjcf`), sizes the bed's suspension (:mod:`.suspension`) and compiles it.

World frame ``W``: on the ground, axes like ``o``; ``o`` coincides with ``W`` when the
chassis joint is 0 and ``sim.initial.chassis_x_m`` is 0. Bodies (joint in brackets)::

    chassis [slide x, velocity servo]                  frame o
      reach [slide x, PD]                              frame rch
        inner_mast [slide z, equality to f(lift)]      frame inr, camera "rgbd" at T_inr_C
        carriage [slide z "lift", PD through a chain]  frame hgt (tilt hinge)
          fork [hinge y "tilt", PD]                    frame tilt; tines, backrest, site "fork"
    pallet [free]                                      frame pallet: centre of the top surface
    cabbage_<i> [free]                                 (cabbage cage load only)
    bed [hinge y, spring + damper]                     (surface kind "bed"), else a fixed slab

Geom groups: 0 scene (surface, pallet, load), 1 tines, 2 truck structure. The camera sees
groups 0 and 1 only (the mast, carriage and backrest would otherwise fill the view).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco

from ..config import Config, ConfigError
from ..kinematics import ForkState, TruckKinematics, se3
from .layout import SceneLayout, initial_fork_height, pallet_mass_and_com, pallet_on_fork, world_config
from .mjcf import MjcfBuilder, mjcf_values
from .suspension import bed_damping

__all__ = ["Scene", "build_scene"]


@dataclass
class Scene:
    """A compiled scene: the MJCF text, the model, the layout it was built from.

    ``cfg`` and ``kin`` describe the world as built (:func:`~.layout.world_config`: the
    calibration faults made real), which is what the physics, the camera and the truth
    follow; the controller's config keeps the nominal values.
    """

    xml: str
    model: mujoco.MjModel
    layout: SceneLayout
    cfg: Config
    kin: TruckKinematics


def build_scene(cfg: Config, seed: int = 0) -> Scene:
    """Compile the MuJoCo scene for ``cfg`` (``seed`` decides the cabbages' sizes and layout),
    with the calibration faults of ``cfg.sim.faults`` built into the world."""
    cfg = world_config(cfg)
    b = MjcfBuilder(cfg, seed)
    s = cfg.sim
    b.header()
    ini = s.initial
    tilt0 = math.radians(ini.tilt_deg)
    kin = b.kin
    T_fork_pallet0 = pallet_on_fork(kin, cfg)
    T_W_o0 = se3.translation(ini.chassis_x_m)
    # where the pallet's centre is at the start (it lands about there)
    probe = ForkState(reach=ini.reach_m, fork_height=1.0, tilt=tilt0, limit_switch=True)
    landing_x = float((T_W_o0 @ kin.T_o_fork(probe) @ T_fork_pallet0)[0, 3])
    pallet_mass, pallet_com = pallet_mass_and_com(cfg)
    if s.surface.kind == "floor":
        surface = b.floor_surface()
    else:
        surface = b.bed_surface(landing_x, pallet_mass, pallet_com)
    h0 = initial_fork_height(kin, T_fork_pallet0, surface, ini.chassis_x_m, ini.reach_m, tilt0,
                             ini.pallet_clearance_m, cfg.pallet.height_m)
    lo, hi = cfg.truck.fork_height_range_m
    if not lo <= h0 <= hi:
        raise ConfigError([f"sim.initial.pallet_clearance_m: needs fork height {h0:.3f} m outside "
                           f"truck.fork_height_range_m {lo}..{hi}"])
    state0 = ForkState(reach=ini.reach_m, fork_height=h0, tilt=tilt0, limit_switch=True, odometry=0.0, stamp=0.0)
    T_W_pallet0 = T_W_o0 @ kin.T_o_fork(state0) @ T_fork_pallet0
    b.truck(ini.chassis_x_m, state0)
    b.pallet(T_W_pallet0)
    cab_poses, cab_axes = b.cabbages(T_W_pallet0)
    b.actuators()
    xml = ET.tostring(b.root, encoding="unicode")
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:  # a config that MuJoCo refuses is a config error, but say it loudly
        raise RuntimeError(f"generated MJCF does not compile: {exc}") from exc
    if s.surface.kind == "bed":
        # the damper needs the compiled inertia: write it into the MJCF and compile again,
        # so that `xml` is exactly the model
        damping = bed_damping(model, surface, s.bed.damping_ratio)
        b.root.find(".//joint[@name='bed']").set("damping", mjcf_values(damping))
        xml = ET.tostring(b.root, encoding="unicode")
        model = mujoco.MjModel.from_xml_string(xml)
    layout = SceneLayout(
        T_W_o0=T_W_o0,
        state0=state0,
        T_W_pallet0=T_W_pallet0,
        cabbage_poses0=cab_poses,
        cabbage_semi_axes=cab_axes,
        surface=surface,
        landing_x_W=landing_x,
        carried_mass=pallet_mass,
        T_fork_pallet0=T_fork_pallet0,
    )
    return Scene(xml=xml, model=model, layout=layout, cfg=cfg, kin=kin)
