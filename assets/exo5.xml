<!--
  exo5.xml: the paper's cable-driven 5-DoF upper-limb exoskeleton (right arm), Preliminaries, Fig. 2.

  Frame of the base (body J0_base, = world here): x anterior, y left, z up; the origin is the
  glenohumeral centre of the wearer. At q = 0 the arm hangs straight down (-z), elbow extended.

  Joints (all hinges, positive sense in the comment):
    J1  shoulder abduction(+)/adduction      direct drive (RJSIIT-17), axis -x
    J2  shoulder flexion(+)/extension        direct drive (RJSIIT-17), axis -y of link 1
    J3  upper-arm internal(+)/external rot.  cable SEA (AK80-64), axis = MyoArm's shoulder_rot axis
    J4  elbow flexion(+)/extension           cable SEA (AK80-64), axis = MyoArm's elbow_flexion axis
    J5  forearm pronation(+)/supination      cable SEA (AK80-64), axis +z of the forearm
  J3 and J4 are fitted to the anatomical axes of MyoArm-24 (the paper's "four-axis alignment",
  Fig. 4): their directions are MyoArm's shoulder_rot / elbow_flexion axes at its zero pose, written
  in this base frame (atp_warp.sim.exo.kinmap checks the match at load time), and J4 sits at
  MyoArm's elbow centre. J1 and J2 intersect at the shoulder centre; the exo's own (Euler)
  singularity is J2 = +-pi/2 (humerus along the J1 axis), the MyoArm <-> exo map's is J1 = J2 = 0
  (arm down, MyoArm's plane of elevation undefined).

  J0 (passive base for the eccentric shoulder movement, i.e. the glenohumeral centre following the
  shoulder girdle) is NOT a joint of this model: it carries no actuation, and the dynamics of
  eq. (jointsys) are those of J1..J5 relative to it. It is the fixed body J0_base whose mass is
  listed for the 7.78 kg total but does not enter M(q).

  Masses (kg): J0 bracket 0.90, link1 1.60, link2 1.50, link3 2.00, link4 1.20, link5 0.58 = 7.78.
  J1/J2 armature = reflected rotor inertia of the direct-drive modules; the SEA motor inertias B,
  stiffnesses K, friction and torque limits live in configs/exo.yaml (one source of truth).
-->
<mujoco model="atp_exo5">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81" integrator="Euler">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" damping="0" frictionloss="0" armature="0" limited="true"/>
    <geom type="capsule" contype="0" conaffinity="0" rgba="0.55 0.6 0.7 1"/>
  </default>
  <worldbody>
    <body name="J0_base" pos="0 0 0">
      <inertial pos="-0.12 0.02 0.10" mass="0.90" diaginertia="0.004 0.004 0.003"/>
      <geom type="box" size="0.03 0.06 0.08" pos="-0.14 0.02 0.10"/>
      <body name="link1" pos="0 0 0">
        <joint name="J1" axis="-1 0 0" range="-0.5 2.8" armature="0.02"/>
        <inertial pos="-0.10 -0.04 0.06" mass="1.60" diaginertia="0.0060 0.0045 0.0050"/>
        <geom fromto="-0.14 0 0  -0.06 -0.09 0.06" size="0.04"/>
        <body name="link2" pos="0 0 0">
          <joint name="J2" axis="0 -1 0" range="-0.9 2.6" armature="0.02"/>
          <inertial pos="0.0 -0.10 -0.02" mass="1.50" diaginertia="0.0040 0.0030 0.0040"/>
          <geom fromto="0 -0.08 0.02  0 -0.12 -0.06" size="0.045"/>
          <body name="link3" pos="0 0 0">
            <joint name="J3" axis="0.00479995 -0.04239951 0.99908921" range="-1.5 1.9"/>
            <inertial pos="0.0 -0.06 -0.14" mass="2.00" diaginertia="0.0120 0.0120 0.0040"/>
            <geom fromto="0 -0.06 -0.04  0 -0.06 -0.26" size="0.035"/>
            <body name="link4" pos="0.0061 0.0123 -0.2904">
              <joint name="J4" axis="0.04940041 -0.99810822 0.03660031" range="0 2.3"/>
              <inertial pos="0.0 -0.03 -0.12" mass="1.20" diaginertia="0.0060 0.0060 0.0020"/>
              <geom fromto="0 -0.03 0  0 -0.03 -0.10" size="0.03"/>
              <body name="link5" pos="0 0 -0.10">
                <joint name="J5" axis="0 0 1" range="-1.4 1.4"/>
                <inertial pos="0.02 0.0 -0.14" mass="0.58" diaginertia="0.0020 0.0020 0.0015"/>
                <geom fromto="0 0 -0.04  0.02 0 -0.18" size="0.03"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
