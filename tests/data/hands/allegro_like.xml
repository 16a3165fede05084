<!-- A 16-DOF four-finger hand in the style of the Allegro hand: a palm box and four fingers
(index, middle, ring and an opposed thumb), each a 2-DOF knuckle (spread and flexion: two
joints in one body), a medial and a distal hinge, all in radians; geoms and joints take their
settings from <default> classes. The palm has no free joint (welded to the world in the file;
the wrist pose moves it). -->
<mujoco model="allegro_like">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <geom contype="1" conaffinity="1" rgba="0.2 0.2 0.2 1"/>
    <site size="0.002"/>
    <default class="finger">
      <joint damping="0.05" armature="0.001"/>
      <geom type="capsule" rgba="0.9 0.9 0.9 1"/>
      <default class="spread">
        <joint axis="1 0 0" range="-0.47 0.47"/>
      </default>
      <default class="flex">
        <joint axis="0 -1 0" range="-0.2 1.6"/>
      </default>
    </default>
  </default>
  <worldbody>
    <body name="palm">
      <geom name="palm" type="box" size="0.05 0.05 0.01" pos="0 0 -0.01"/>
      <site name="contact_palm" pos="0 0 0"/>
      <body name="ff_proximal" pos="0.035 0.035 0.012" euler="0 0 0" childclass="finger">
        <joint name="ff_spread" class="spread"/>
        <joint name="ff_flex" class="flex"/>
        <geom name="ff_proximal" fromto="0 0 0 0 0 0.045" size="0.009"/>
        <site name="contact_ff_proximal" pos="-0.009 0 0.025" zaxis="-1 0 0"/>
        <body name="ff_medial" pos="0 0 0.045">
          <joint name="ff_medial" class="flex"/>
          <geom name="ff_medial" fromto="0 0 0 0 0 0.035" size="0.0085"/>
          <site name="contact_ff_medial" pos="-0.0085 0 0.02" zaxis="-1 0 0"/>
          <body name="ff_distal" pos="0 0 0.035">
            <joint name="ff_distal" class="flex"/>
            <geom name="ff_distal" fromto="0 0 0 0 0 0.028" size="0.008"/>
            <geom name="ff_tip" type="sphere" pos="0 0 0.028" size="0.0085"/>
            <site name="contact_ff_distal" pos="-0.008 0 0.02" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>
      <body name="mf_proximal" pos="0.035 0.0 0.012" euler="0 0 0" childclass="finger">
        <joint name="mf_spread" class="spread"/>
        <joint name="mf_flex" class="flex"/>
        <geom name="mf_proximal" fromto="0 0 0 0 0 0.045" size="0.009"/>
        <site name="contact_mf_proximal" pos="-0.009 0 0.025" zaxis="-1 0 0"/>
        <body name="mf_medial" pos="0 0 0.045">
          <joint name="mf_medial" class="flex"/>
          <geom name="mf_medial" fromto="0 0 0 0 0 0.035" size="0.0085"/>
          <site name="contact_mf_medial" pos="-0.0085 0 0.02" zaxis="-1 0 0"/>
          <body name="mf_distal" pos="0 0 0.035">
            <joint name="mf_distal" class="flex"/>
            <geom name="mf_distal" fromto="0 0 0 0 0 0.028" size="0.008"/>
            <geom name="mf_tip" type="sphere" pos="0 0 0.028" size="0.0085"/>
            <site name="contact_mf_distal" pos="-0.008 0 0.02" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>
      <body name="rf_proximal" pos="0.035 -0.035 0.012" euler="0 0 0" childclass="finger">
        <joint name="rf_spread" class="spread"/>
        <joint name="rf_flex" class="flex"/>
        <geom name="rf_proximal" fromto="0 0 0 0 0 0.045" size="0.009"/>
        <site name="contact_rf_proximal" pos="-0.009 0 0.025" zaxis="-1 0 0"/>
        <body name="rf_medial" pos="0 0 0.045">
          <joint name="rf_medial" class="flex"/>
          <geom name="rf_medial" fromto="0 0 0 0 0 0.035" size="0.0085"/>
          <site name="contact_rf_medial" pos="-0.0085 0 0.02" zaxis="-1 0 0"/>
          <body name="rf_distal" pos="0 0 0.035">
            <joint name="rf_distal" class="flex"/>
            <geom name="rf_distal" fromto="0 0 0 0 0 0.028" size="0.008"/>
            <geom name="rf_tip" type="sphere" pos="0 0 0.028" size="0.0085"/>
            <site name="contact_rf_distal" pos="-0.008 0 0.02" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>
      <body name="th_proximal" pos="-0.045 0.0 0.012" euler="0 0 180" childclass="finger">
        <joint name="th_spread" class="spread"/>
        <joint name="th_flex" class="flex"/>
        <geom name="th_proximal" fromto="0 0 0 0 0 0.045" size="0.009"/>
        <site name="contact_th_proximal" pos="-0.009 0 0.025" zaxis="-1 0 0"/>
        <body name="th_medial" pos="0 0 0.045">
          <joint name="th_medial" class="flex"/>
          <geom name="th_medial" fromto="0 0 0 0 0 0.035" size="0.0085"/>
          <site name="contact_th_medial" pos="-0.0085 0 0.02" zaxis="-1 0 0"/>
          <body name="th_distal" pos="0 0 0.035">
            <joint name="th_distal" class="flex"/>
            <geom name="th_distal" fromto="0 0 0 0 0 0.028" size="0.008"/>
            <geom name="th_tip" type="sphere" pos="0 0 0.028" size="0.0085"/>
            <site name="contact_th_distal" pos="-0.008 0 0.02" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
