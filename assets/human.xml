<!-- Kinematic capsule human, about 1.75 m tall. Every body is a mocap body driven by
     safety_sim.human; no geom takes part in contact (contype/conaffinity 0), so the human never
     pushes the robot: contact is detected geometrically instead (mj_geomDistance).
     Frames: the root body sits on the floor below the pelvis, x forward, z up.
     Arm segments hang along their body's -z axis from the shoulder/elbow. -->
<mujoco model="human">
  <default>
    <default class="human">
      <geom type="capsule" contype="0" conaffinity="0" group="1" rgba="0.85 0.55 0.4 1"/>
    </default>
  </default>
  <worldbody>
    <body name="human_root" mocap="true" pos="3 0 0">
      <geom name="human_shin_l" class="human" fromto="0 0.10 0.08 0 0.10 0.50" size="0.06"/>
      <geom name="human_shin_r" class="human" fromto="0 -0.10 0.08 0 -0.10 0.50" size="0.06"/>
      <geom name="human_thigh_l" class="human" fromto="0 0.10 0.50 0 0.10 0.90" size="0.075"/>
      <geom name="human_thigh_r" class="human" fromto="0 -0.10 0.50 0 -0.10 0.90" size="0.075"/>
      <geom name="human_pelvis" class="human" fromto="0 -0.10 0.95 0 0.10 0.95" size="0.11"/>
      <geom name="human_torso" class="human" fromto="0 0 1.05 0 0 1.33" size="0.15"/>
      <geom name="human_head" class="human" fromto="0 0 1.56 0 0 1.64" size="0.105"/>
    </body>
    <body name="human_upper_arm_l" mocap="true" pos="3 0.21 1.42">
      <geom name="human_upper_arm_l" class="human" fromto="0 0 0 0 0 -0.30" size="0.05"/>
    </body>
    <body name="human_lower_arm_l" mocap="true" pos="3 0.21 1.12">
      <geom name="human_lower_arm_l" class="human" fromto="0 0 0 0 0 -0.38" size="0.045"/>
    </body>
    <body name="human_upper_arm_r" mocap="true" pos="3 -0.21 1.42">
      <geom name="human_upper_arm_r" class="human" fromto="0 0 0 0 0 -0.30" size="0.05"/>
    </body>
    <body name="human_lower_arm_r" mocap="true" pos="3 -0.21 1.12">
      <geom name="human_lower_arm_r" class="human" fromto="0 0 0 0 0 -0.38" size="0.045"/>
    </body>
  </worldbody>
</mujoco>
