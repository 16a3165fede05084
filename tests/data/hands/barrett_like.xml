<!-- A three-finger hand in the style of the Barrett hand: a palm box, two fingers that spread
about the palm normal and a fixed thumb, each flexing at a proximal and a distal hinge.
Ranges are in degrees. Each spread knuckle and its flexion are separate bodies (the spread
body carries no geometry), and each proximal capsule is drawn from its joint on the palm's face,
so its end cap sits inside the palm at every posture: the palm and the proximal links are in
contact always, and the file has no <exclude> saying so. -->
<mujoco model="barrett_like">
  <compiler angle="degree" autolimits="true"/>
  <default>
    <joint damping="0.1"/>
    <geom contype="1" conaffinity="1" rgba="0.75 0.75 0.8 1"/>
    <site size="0.002"/>
    <default class="proximal">
      <joint axis="0 -1 0" range="0 140"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.06" size="0.009"/>
    </default>
    <default class="distal">
      <joint axis="0 -1 0" range="0 60"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.045" size="0.008"/>
    </default>
  </default>
  <worldbody>
    <body name="palm">
      <freejoint name="wrist"/>
      <geom name="palm" type="box" size="0.045 0.045 0.015" pos="0 0 -0.015"/>
      <site name="contact_palm" pos="0 0 0"/>
      <body name="f1_knuckle" pos="0.025 0.025 0">
        <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="f1_spread" axis="0 0 1" range="0 90"/>
        <body name="f1_proximal">
          <joint name="f1_flex" class="proximal"/>
          <geom name="f1_proximal" class="proximal"/>
          <site name="contact_f1_proximal" pos="-0.009 0 0.035" zaxis="-1 0 0"/>
          <body name="f1_distal" pos="0 0 0.06">
            <joint name="f1_tip" class="distal"/>
            <geom name="f1_distal" class="distal"/>
            <site name="contact_f1_distal" pos="-0.008 0 0.03" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>
      <body name="f2_knuckle" pos="0.025 -0.025 0">
        <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="f2_spread" axis="0 0 -1" range="0 90"/>
        <body name="f2_proximal">
          <joint name="f2_flex" class="proximal"/>
          <geom name="f2_proximal" class="proximal"/>
          <site name="contact_f2_proximal" pos="-0.009 0 0.035" zaxis="-1 0 0"/>
          <body name="f2_distal" pos="0 0 0.06">
            <joint name="f2_tip" class="distal"/>
            <geom name="f2_distal" class="distal"/>
            <site name="contact_f2_distal" pos="-0.008 0 0.03" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>
      <body name="f3_knuckle" pos="-0.03 0 0" euler="0 0 180">
        <body name="f3_proximal">
          <joint name="f3_flex" class="proximal"/>
          <geom name="f3_proximal" class="proximal"/>
          <site name="contact_f3_proximal" pos="-0.009 0 0.035" zaxis="-1 0 0"/>
          <body name="f3_distal" pos="0 0 0.06">
            <joint name="f3_tip" class="distal"/>
            <geom name="f3_distal" class="distal"/>
            <site name="contact_f3_distal" pos="-0.008 0 0.03" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
