<!-- A three-finger gripper: the quick-test fixture of atr_jax.model.mjcf_hand.

The palm is a cylinder whose pad is the plane z = 0 (approach +z); three fingers stand on its
rim at 120 degrees, each a proximal and a distal capsule on a flexion hinge ("*_prox",
"*_dist") that curls the finger towards the palm axis. Contact sites ("contact*") sit on the
pads with their z axis pointing out of the pad. A box knuckle, a sphere fingertip, a mesh back
plate, an ellipsoid wrist bump and one visual-only geom exercise every geom type that
from_mjcf fills with spheres. -->
<mujoco model="three_finger_gripper">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <joint damping="0.05" armature="0.0001"/>
    <geom contype="1" conaffinity="1" rgba="0.8 0.6 0.4 1"/>
    <site size="0.002" rgba="0.1 0.4 0.9 1"/>
  </default>
  <asset>
    <mesh name="back_plate" vertex="-0.02 -0.02 -0.024  0.02 -0.02 -0.024  0.02 0.02 -0.024  -0.02 0.02 -0.024
                                    -0.012 -0.012 -0.036  0.012 -0.012 -0.036  0.012 0.012 -0.036  -0.012 0.012 -0.036"/>
  </asset>
  <worldbody>
    <body name="palm">
      <freejoint name="wrist"/>
      <geom name="palm" type="cylinder" size="0.04 0.012" pos="0 0 -0.012" rgba="0.55 0.55 0.6 1"/>
      <geom name="plate" type="mesh" mesh="back_plate"/>
      <geom name="bump" type="ellipsoid" size="0.012 0.008 0.004" pos="0 0 -0.042"/>
      <geom name="palm_visual" type="sphere" size="0.03" pos="0 0 -0.01" contype="0" conaffinity="0" group="1"/>
      <site name="contact_palm" pos="0 0 0"/>
      <site name="grasp_centre" pos="0 0 0.05"/>

      <body name="f0_base" pos="0.032 0 0">
        <geom name="f0_knuckle" type="box" size="0.008 0.01 0.006" pos="0 0 0.004"/>
        <body name="f0_proximal" pos="0 0 0.01">
          <joint name="f0_prox" type="hinge" axis="0 -1 0" range="-0.3 1.4"/>
          <geom name="f0_proximal" type="capsule" fromto="0 0 0 0 0 0.05" size="0.008"/>
          <site name="contact_f0_proximal" pos="-0.008 0 0.03" zaxis="-1 0 0"/>
          <body name="f0_distal" pos="0 0 0.05">
            <joint name="f0_dist" type="hinge" axis="0 -1 0" range="0 1.5"/>
            <geom name="f0_distal" type="capsule" fromto="0 0 0 0 0 0.035" size="0.007"/>
            <geom name="f0_tip" type="sphere" size="0.0075" pos="0 0 0.035"/>
            <site name="contact_f0_distal" pos="-0.007 0 0.025" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>

      <body name="f1_base" pos="-0.016 0.0277128 0" euler="0 0 2.0943951">
        <geom name="f1_knuckle" type="box" size="0.008 0.01 0.006" pos="0 0 0.004"/>
        <body name="f1_proximal" pos="0 0 0.01">
          <joint name="f1_prox" type="hinge" axis="0 -1 0" range="-0.3 1.4"/>
          <geom name="f1_proximal" type="capsule" fromto="0 0 0 0 0 0.05" size="0.008"/>
          <site name="contact_f1_proximal" pos="-0.008 0 0.03" zaxis="-1 0 0"/>
          <body name="f1_distal" pos="0 0 0.05">
            <joint name="f1_dist" type="hinge" axis="0 -1 0" range="0 1.5"/>
            <geom name="f1_distal" type="capsule" fromto="0 0 0 0 0 0.035" size="0.007"/>
            <geom name="f1_tip" type="sphere" size="0.0075" pos="0 0 0.035"/>
            <site name="contact_f1_distal" pos="-0.007 0 0.025" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>

      <body name="f2_base" pos="-0.016 -0.0277128 0" euler="0 0 -2.0943951">
        <geom name="f2_knuckle" type="box" size="0.008 0.01 0.006" pos="0 0 0.004"/>
        <body name="f2_proximal" pos="0 0 0.01">
          <joint name="f2_prox" type="hinge" axis="0 -1 0" range="-0.3 1.4"/>
          <geom name="f2_proximal" type="capsule" fromto="0 0 0 0 0 0.05" size="0.008"/>
          <site name="contact_f2_proximal" pos="-0.008 0 0.03" zaxis="-1 0 0"/>
          <body name="f2_distal" pos="0 0 0.05">
            <joint name="f2_dist" type="hinge" axis="0 -1 0" range="0 1.5"/>
            <geom name="f2_distal" type="capsule" fromto="0 0 0 0 0 0.035" size="0.007"/>
            <geom name="f2_tip" type="sphere" size="0.0075" pos="0 0 0.035"/>
            <site name="contact_f2_distal" pos="-0.007 0 0.025" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <keyframe>
    <key name="preshape" qpos="0 0 0 1 0 0 0  0.1 0.2  0.1 0.2  0.1 0.2"/>
  </keyframe>
</mujoco>
