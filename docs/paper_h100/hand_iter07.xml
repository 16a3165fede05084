<mujoco model="hand_iter07">
  <compiler angle="radian" />

  <option gravity="0 0 0" />

  <size nkey="1" />

  <asset>
    <mesh name="palm_mesh" vertex="0.0441353 0.00877906 0 0.0374161 0.0250007 0 0.0250007 0.0374161 0 0.00877906 0.0441353 0 -0.00877906 0.0441353 0 -0.0250007 0.0374161 0 -0.0374161 0.0250007 0 -0.0441353 0.00877906 0 -0.0441353 -0.00877906 0 -0.0374161 -0.0250007 0 -0.0250007 -0.0374161 0 -0.00877906 -0.0441353 0 0.00877906 -0.0441353 0 0.0250007 -0.0374161 0 0.0374161 -0.0250007 0 0.0441353 -0.00877906 0 0.0441353 0.00877906 -0.02 0.0374161 0.0250007 -0.02 0.0250007 0.0374161 -0.02 0.00877906 0.0441353 -0.02 -0.00877906 0.0441353 -0.02 -0.0250007 0.0374161 -0.02 -0.0374161 0.0250007 -0.02 -0.0441353 0.00877906 -0.02 -0.0441353 -0.00877906 -0.02 -0.0374161 -0.0250007 -0.02 -0.0250007 -0.0374161 -0.02 -0.00877906 -0.0441353 -0.02 0.00877906 -0.0441353 -0.02 0.0250007 -0.0374161 -0.02 0.0374161 -0.0250007 -0.02 0.0441353 -0.00877906 -0.02" />
  </asset>

  <worldbody>
    <body name="palm">
      <joint name="wrist" type="free" />
      <geom name="palm" quat="1 0 0 0" type="mesh" conaffinity="0" rgba="0.55 0.55 0.6 1" mass="0.3" mesh="palm_mesh" />
      <site name="palm/c0" size="0.002" rgba="0.1 0.4 0.9 1" />
      <site name="palm/c1" size="0.002" pos="0.0125 0.0216506 0" rgba="0.1 0.4 0.9 1" />
      <site name="palm/c2" size="0.002" pos="-0.025 0 0" rgba="0.1 0.4 0.9 1" />
      <site name="palm/c3" size="0.002" pos="0.0125 -0.0216506 0" rgba="0.1 0.4 0.9 1" />
      <body name="left/abduction" pos="0 0 -0.01">
        <joint name="left/abduction" range="-2.107633590698242 -1.0604360103607178" armature="0.0001" damping="0.05" limited="true" />
        <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
        <body name="left/base_rotation" pos="0.045 0 0">
          <joint name="left/base_rotation" range="-0.10994784533977509 0.4136509299278259" armature="0.0001" damping="0.05" limited="true" />
          <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
          <body name="left/proximal_flexion">
            <joint name="left/proximal_flexion" range="1.0453190803527832 1.5689178705215454" armature="0.0001" damping="0.05" axis="0 -1 0" limited="true" />
            <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
            <body name="left/proximal_twist">
              <joint name="left/proximal_twist" range="-0.2242962270975113 0.2993025779724121" armature="0.0001" damping="0.05" axis="1 0 0" limited="true" />
              <geom name="left/proximal" size="0.01 0.025" pos="0.025 0 0" quat="0.707107 0 -0.707107 0" type="capsule" conaffinity="0" rgba="0.85 0.65 0.45 1" mass="0.03" />
              <site name="left/proximal/c0" size="0.002" pos="0.0125 0 0.01" rgba="0.1 0.4 0.9 1" />
              <site name="left/proximal/c1" size="0.002" pos="0.0275 0 0.01" rgba="0.1 0.4 0.9 1" />
              <site name="left/proximal/c2" size="0.002" pos="0.0425 0 0.01" rgba="0.1 0.4 0.9 1" />
              <body name="left/distal_flexion" pos="0.05 0 0">
                <joint name="left/distal_flexion" range="0.30633533000946045 0.8299341201782227" armature="0.0001" damping="0.05" axis="0 -1 0" limited="true" />
                <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
                <body name="left/distal_twist">
                  <joint name="left/distal_twist" range="0.01736049378120899 0.017362493781208993" armature="0.0001" damping="0.05" axis="1 0 0" limited="true" />
                  <geom name="left/distal" size="0.01 0.02" pos="0.02 0 0" quat="0.707107 0 -0.707107 0" type="capsule" conaffinity="0" rgba="0.85 0.65 0.45 1" mass="0.03" />
                  <site name="left/distal/c0" size="0.002" pos="0.01 0 0.01" rgba="0.1 0.4 0.9 1" />
                  <site name="left/distal/c1" size="0.002" pos="0.022 0 0.01" rgba="0.1 0.4 0.9 1" />
                  <site name="left/distal/c2" size="0.002" pos="0.034 0 0.01" rgba="0.1 0.4 0.9 1" />
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="middle/abduction" pos="0 0 -0.01">
        <joint name="middle/abduction" range="-1e-06 1e-06" armature="0.0001" damping="0.05" limited="true" />
        <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
        <body name="middle/base_rotation" pos="0.045 0 0">
          <joint name="middle/base_rotation" range="-0.7158324718475342 -0.19223368167877197" armature="0.0001" damping="0.05" limited="true" />
          <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
          <body name="middle/proximal_flexion">
            <joint name="middle/proximal_flexion" range="0.6461920738220215 1.693389654159546" armature="0.0001" damping="0.05" axis="0 -1 0" limited="true" />
            <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
            <body name="middle/proximal_twist">
              <joint name="middle/proximal_twist" range="-0.0018290433723703026 -0.0018270433723703028" armature="0.0001" damping="0.05" axis="1 0 0" limited="true" />
              <geom name="middle/proximal" size="0.01 0.025" pos="0.025 0 0" quat="0.707107 0 -0.707107 0" type="capsule" conaffinity="0" rgba="0.85 0.65 0.45 1" mass="0.03" />
              <site name="middle/proximal/c0" size="0.002" pos="0.0125 0 0.01" rgba="0.1 0.4 0.9 1" />
              <site name="middle/proximal/c1" size="0.002" pos="0.0275 0 0.01" rgba="0.1 0.4 0.9 1" />
              <site name="middle/proximal/c2" size="0.002" pos="0.0425 0 0.01" rgba="0.1 0.4 0.9 1" />
              <body name="middle/distal_flexion" pos="0.05 0 0">
                <joint name="middle/distal_flexion" range="0.27379894256591797 0.7973977327346802" armature="0.0001" damping="0.05" axis="0 -1 0" limited="true" />
                <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
                <body name="middle/distal_twist">
                  <joint name="middle/distal_twist" range="-0.01806379830634594 -0.01806179830634594" armature="0.0001" damping="0.05" axis="1 0 0" limited="true" />
                  <geom name="middle/distal" size="0.01 0.02" pos="0.02 0 0" quat="0.707107 0 -0.707107 0" type="capsule" conaffinity="0" rgba="0.85 0.65 0.45 1" mass="0.03" />
                  <site name="middle/distal/c0" size="0.002" pos="0.01 0 0.01" rgba="0.1 0.4 0.9 1" />
                  <site name="middle/distal/c1" size="0.002" pos="0.022 0 0.01" rgba="0.1 0.4 0.9 1" />
                  <site name="middle/distal/c2" size="0.002" pos="0.034 0 0.01" rgba="0.1 0.4 0.9 1" />
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="right/abduction" pos="0 0 -0.01">
        <joint name="right/abduction" range="1.584221435951233 1.5842234359512328" armature="0.0001" damping="0.05" limited="true" />
        <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
        <body name="right/base_rotation" pos="0.045 0 0">
          <joint name="right/base_rotation" range="0.14282259345054626 0.6664214134216309" armature="0.0001" damping="0.05" limited="true" />
          <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
          <body name="right/proximal_flexion">
            <joint name="right/proximal_flexion" range="0.9227407574653625 1.4463396072387695" armature="0.0001" damping="0.05" axis="0 -1 0" limited="true" />
            <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
            <body name="right/proximal_twist">
              <joint name="right/proximal_twist" range="-0.006638036800384522 -0.006636036800384521" armature="0.0001" damping="0.05" axis="1 0 0" limited="true" />
              <geom name="right/proximal" size="0.01 0.025" pos="0.025 0 0" quat="0.707107 0 -0.707107 0" type="capsule" conaffinity="0" rgba="0.85 0.65 0.45 1" mass="0.03" />
              <site name="right/proximal/c0" size="0.002" pos="0.0125 0 0.01" rgba="0.1 0.4 0.9 1" />
              <site name="right/proximal/c1" size="0.002" pos="0.0275 0 0.01" rgba="0.1 0.4 0.9 1" />
              <site name="right/proximal/c2" size="0.002" pos="0.0425 0 0.01" rgba="0.1 0.4 0.9 1" />
              <body name="right/distal_flexion" pos="0.05 0 0">
                <joint name="right/distal_flexion" range="0.4499567151069641 0.9735555052757263" armature="0.0001" damping="0.05" axis="0 -1 0" limited="true" />
                <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
                <body name="right/distal_twist">
                  <joint name="right/distal_twist" range="-0.012584047151565551 -0.012582047151565552" armature="0.0001" damping="0.05" axis="1 0 0" limited="true" />
                  <geom name="right/distal" size="0.01 0.02" pos="0.02 0 0" quat="0.707107 0 -0.707107 0" type="capsule" conaffinity="0" rgba="0.85 0.65 0.45 1" mass="0.03" />
                  <site name="right/distal/c0" size="0.002" pos="0.01 0 0.01" rgba="0.1 0.4 0.9 1" />
                  <site name="right/distal/c1" size="0.002" pos="0.022 0 0.01" rgba="0.1 0.4 0.9 1" />
                  <site name="right/distal/c2" size="0.002" pos="0.034 0 0.01" rgba="0.1 0.4 0.9 1" />
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="opposing/abduction" pos="0 0 -0.01">
        <joint name="opposing/abduction" range="2.6894893646240234 3.213088035583496" armature="0.0001" damping="0.05" limited="true" />
        <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
        <body name="opposing/base_rotation" pos="0.045 0 0">
          <joint name="opposing/base_rotation" range="-0.6555097699165344 -0.13191097974777222" armature="0.0001" damping="0.05" limited="true" />
          <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
          <body name="opposing/proximal_flexion">
            <joint name="opposing/proximal_flexion" range="0.8472084403038025 1.37080717086792" armature="0.0001" damping="0.05" axis="0 -1 0" limited="true" />
            <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
            <body name="opposing/proximal_twist">
              <joint name="opposing/proximal_twist" range="-0.17413675785064697 0.34946203231811523" armature="0.0001" damping="0.05" axis="1 0 0" limited="true" />
              <geom name="opposing/proximal" size="0.01 0.025" pos="0.025 0 0" quat="0.707107 0 -0.707107 0" type="capsule" conaffinity="0" rgba="0.85 0.65 0.45 1" mass="0.03" />
              <site name="opposing/proximal/c0" size="0.002" pos="0.0125 0 0.01" rgba="0.1 0.4 0.9 1" />
              <site name="opposing/proximal/c1" size="0.002" pos="0.0275 0 0.01" rgba="0.1 0.4 0.9 1" />
              <site name="opposing/proximal/c2" size="0.002" pos="0.0425 0 0.01" rgba="0.1 0.4 0.9 1" />
              <body name="opposing/distal_flexion" pos="0.05 0 0">
                <joint name="opposing/distal_flexion" range="0.4095391631126404 0.9331379532814026" armature="0.0001" damping="0.05" axis="0 -1 0" limited="true" />
                <geom size="0.002" contype="0" conaffinity="0" group="3" rgba="0 0 0 0" mass="0.001" />
                <body name="opposing/distal_twist">
                  <joint name="opposing/distal_twist" range="-0.026717126129031182 -0.02671512612903118" armature="0.0001" damping="0.05" axis="1 0 0" limited="true" />
                  <geom name="opposing/distal" size="0.01 0.02" pos="0.02 0 0" quat="0.707107 0 -0.707107 0" type="capsule" conaffinity="0" rgba="0.85 0.65 0.45 1" mass="0.03" />
                  <site name="opposing/distal/c0" size="0.002" pos="0.01 0 0.01" rgba="0.1 0.4 0.9 1" />
                  <site name="opposing/distal/c1" size="0.002" pos="0.022 0 0.01" rgba="0.1 0.4 0.9 1" />
                  <site name="opposing/distal/c2" size="0.002" pos="0.034 0 0.01" rgba="0.1 0.4 0.9 1" />
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <key name="init" qpos="0 0 0 1 0 0 0 -1.58403480052948 0.15185154974460602 1.3071184158325195 0.037503164261579514 0.5681347250938416 0.017361493781208992 0.0 -0.45403310656547546 1.1697908639907837 -0.0018280433723703027 0.5355983376502991 -0.01806279830634594 1.584222435951233 0.40462198853492737 1.1845401525497437 -0.0066370368003845215 0.7117561101913452 -0.012583047151565552 2.9512887001037598 -0.3937103748321533 1.1090078353881836 0.08766263723373413 0.6713385581970215 -0.02671612612903118" />
  </keyframe>
</mujoco>
