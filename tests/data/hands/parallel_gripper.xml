<!-- A two-finger parallel gripper: a palm box and two fingers on slide joints that close
towards the palm's centre line; each finger's inner face carries a contact site (z axis out of
the pad). At full close the fingers overlap (a pair in contact in part of the range). -->
<mujoco model="parallel_gripper">
  <compiler autolimits="true"/>
  <default>
    <geom contype="1" conaffinity="1" rgba="0.7 0.7 0.75 1"/>
    <site size="0.002"/>
    <default class="finger">
      <joint type="slide" range="0 0.03" damping="1"/>
      <geom type="box" size="0.005 0.012 0.03" pos="0 0 0.035" rgba="0.3 0.3 0.35 1"/>
    </default>
  </default>
  <worldbody>
    <body name="palm">
      <freejoint name="wrist"/>
      <geom name="palm" type="box" size="0.045 0.02 0.01" pos="0 0 -0.01"/>
      <site name="contact_palm" pos="0 0 0"/>
      <body name="left" pos="-0.03 0 0" childclass="finger">
        <joint name="left_slide" axis="1 0 0"/>
        <geom name="left"/>
        <site name="contact_left" pos="0.005 0 0.045" zaxis="1 0 0"/>
      </body>
      <body name="right" pos="0.03 0 0" childclass="finger">
        <joint name="right_slide" axis="-1 0 0"/>
        <geom name="right"/>
        <site name="contact_right" pos="-0.005 0 0.045" zaxis="-1 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
