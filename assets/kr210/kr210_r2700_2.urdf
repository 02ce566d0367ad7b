<?xml version="1.0"?>
<!--
  KUKA KR 210 R2700-2 (KR QUANTEC), the resdock project's own robot description.

  Kinematics, joint limits, efforts, velocities, masses and inertias follow KUKA's public
  ROS 2 description (kuka_quantec_support, Apache-2.0); link and joint names and the
  `flange` / `tool0` frames are the same so that poses can be compared one to one.
  Collision geometry is the project's own: boxes, cylinders and spheres that roughly
  enclose each link (no meshes). A URDF cylinder's axis is the z-axis of its <origin>.
  Units: metres, radians, kilograms, kg·m², N·m, rad/s.

  Home pose q = (0, -pi/2, pi/2, 0, 0, 0): flange at (1.765, 0, 1.910) m in base_link,
  identity orientation.
-->
<robot name="kr210_r2700_2">
  <!-- Base frame: floor plate, z up. -->
  <link name="base_link">
    <inertial>
      <origin xyz="-0.0594893 0.002156 0.2032507" rpy="-0.050860639732366764 -0.0019879300180215415 1.5231488382154512"/>
      <mass value="225.96"/>
      <inertia ixx="12.8309" ixy="0.0" ixz="0.0" iyy="9.012" iyz="0.0" izz="14.2959"/>
    </inertial>
    <collision name="base_plate">
      <origin xyz="-0.05 0.0 0.15" rpy="0 0 0"/>
      <geometry><box size="0.84 0.76 0.30"/></geometry>
    </collision>
  </link>

  <!-- Rotating column (carousel); its frame is flipped (z down), joint_2 sits 0.645 m up. -->
  <link name="link_1">
    <inertial>
      <origin xyz="0.0287871760266615 0.011875249400942 -0.23402828104773202" rpy="1.8661968490595335 0.10258164628689437 -0.21632411420056308"/>
      <mass value="363.07"/>
      <inertia ixx="13.2088588047575" ixy="0.0" ixz="0.0" iyy="31.4949853249961" iyz="0.0" izz="33.8838908182464"/>
    </inertial>
    <collision name="column">
      <origin xyz="0.05 0.0 -0.46" rpy="0 0 0"/>
      <geometry><cylinder radius="0.42" length="0.32"/></geometry>
    </collision>
    <collision name="shoulder_housing">
      <origin xyz="0.33 0.0 -0.645" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.25" length="0.70"/></geometry>
    </collision>
  </link>

  <!-- Lower arm: x from the shoulder (joint_2) to the elbow (joint_3), 1.15 m. -->
  <link name="link_2">
    <inertial>
      <origin xyz="0.486870981642679 -0.00190295613203482 -0.11763677497199" rpy="-2.820395530490072 -1.218114484700482 1.2776348095029473"/>
      <mass value="232.06"/>
      <inertia ixx="57.7957098112911" ixy="0.0" ixz="0.0" iyy="5.63272995683345" iyz="0.0" izz="58.559845591006"/>
    </inertial>
    <collision name="lower_arm">
      <origin xyz="0.575 0.0 -0.12" rpy="0 0 0"/>
      <geometry><box size="1.45 0.36 0.30"/></geometry>
    </collision>
  </link>

  <!-- Elbow housing with the axis-4 drive; the forearm leaves along +y of this frame. -->
  <link name="link_3">
    <inertial>
      <origin xyz="0.17377229023275398 -0.07596253874848949 0.136185412704251" rpy="2.182263605188562 -0.06560775132626494 -0.05349640342552061"/>
      <mass value="190.33"/>
      <inertia ixx="3.46995402943128" ixy="0.0" ixz="0.0" iyy="21.1713007283949" iyz="0.0" izz="22.2067749058774"/>
    </inertial>
    <collision name="elbow_housing">
      <origin xyz="0.09 -0.10 0.06" rpy="0 0 0"/>
      <geometry><box size="0.50 0.70 0.42"/></geometry>
    </collision>
  </link>

  <!-- Forearm: from joint_4 along -z to the wrist centre (joint_5) at z = -1.22 m. -->
  <link name="link_4">
    <inertial>
      <origin xyz="-7.5764465140740704E-6 0.0192023882938968 -0.197888748752496" rpy="1.5711454552070345 -1.4368320268822927 -1.5712071247684845"/>
      <mass value="42.411794929"/>
      <inertia ixx="0.161324366141546" ixy="0.0" ixz="0.0" iyy="1.3645139545175" iyz="0.0" izz="1.39158127634524"/>
    </inertial>
    <collision name="forearm">
      <origin xyz="0.0 0.0 -0.58" rpy="0 0 0"/>
      <geometry><cylinder radius="0.16" length="1.00"/></geometry>
    </collision>
  </link>

  <!-- Wrist (axis-5 yoke) around the wrist centre. -->
  <link name="link_5">
    <inertial>
      <origin xyz="0.062235569792816796 3.0314811620972E-4 -0.0657532427101687" rpy="1.5704759351872302 -0.8762558401259876 -0.0022796281329216955"/>
      <mass value="16.991732133"/>
      <inertia ixx="0.200111908543801" ixy="0.0" ixz="0.0" iyy="0.120553626775201" iyz="0.0" izz="0.220956494925724"/>
    </inertial>
    <collision name="wrist">
      <origin xyz="0.0 0.0 0.0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </collision>
  </link>

  <!-- Flange carrier: along -z of this frame to the flange face at z = -0.215 m. -->
  <link name="link_6">
    <inertial>
      <origin xyz="0.0 0.0 -0.0065" rpy="0 0 0"/>
      <mass value="6.6"/>
      <inertia ixx="0.0114565" ixy="0.0" ixz="0.0" iyy="0.0114565" iyz="0.0" izz="0.014535"/>
    </inertial>
    <collision name="flange_carrier">
      <origin xyz="0.0 0.0 -0.1625" rpy="0 0 0"/>
      <geometry><cylinder radius="0.11" length="0.105"/></geometry>
    </collision>
  </link>

  <link name="base"/>
  <link name="flange"/>
  <link name="tool0"/>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0" rpy="-3.141592653589793 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.2288591161895095" upper="3.2288591161895095" effort="7290" velocity="2.0384"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.33 0 -0.645" rpy="1.5707963267948963 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.443460952792061" upper="-0.08726646259971647" effort="8910" velocity="1.9451"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="1.15 0 0" rpy="0 0 -1.5707963267948963"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0943951023931953" upper="2.9321531433504737" effort="6988.84717" velocity="1.9547687622336491"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0.115 0 0" rpy="1.5707963267948963 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.1086523819801535" upper="6.1086523819801535" effort="2274.29199" velocity="3.12413936106985"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0 0 -1.22" rpy="-1.5707963267948963 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.181661564992912" upper="2.181661564992912" effort="1398.30298" velocity="3.001966313430247"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948963 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.1086523819801535" upper="6.1086523819801535" effort="781.554626" velocity="3.839724354387525"/>
  </joint>
  <joint name="base_link-base" type="fixed">
    <parent link="base_link"/>
    <child link="base"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="link6-flange" type="fixed">
    <parent link="link_6"/>
    <child link="flange"/>
    <origin xyz="0 0 -0.215" rpy="0 1.5707963267948966 0"/>
  </joint>
  <joint name="link6-tool0" type="fixed">
    <parent link="link_6"/>
    <child link="tool0"/>
    <origin xyz="0 0 -0.215" rpy="0 3.141592653589793 0"/>
  </joint>
</robot>
