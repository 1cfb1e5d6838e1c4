<!-- The paper's 2-link arm (ALGORITHM.md section 2) as a MuJoCo model: two rigid links
     of m = 1 kg, l = 1 m, centre of mass at lc = 0.5 m, I = 0.5 kg m^2 about it, in the
     vertical x-z plane (joints about -y: q = 0 points along +x, q > 0 lifts; gravity -z).
     The rigid-body dynamics of these links differ from the paper's model in one term:
     M11 here is m lc^2 + I = 0.75 kg m^2 larger (the paper's M leaves out link 1's own
     inertia about joint 1); C q' + G are the same. No contacts, no joint limits (the
     agent's safety stop is the limit), MuJoCo's recommended integrator implicitfast
     (with RK4, as the paper's simulation, an agent-step costs 1.3x more and the
     learning is the same to three digits: docs/benchmarks.md). dilic sets the
     timestep to the experiment's dt. -->
<mujoco model="two_link">
  <compiler angle="radian"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="link1">
      <joint name="joint1" type="hinge" axis="0 -1 0"/>
      <inertial pos="0.5 0 0" mass="1" diaginertia="0.01 0.5 0.5"/>
      <body name="link2" pos="1 0 0">
        <joint name="joint2" type="hinge" axis="0 -1 0"/>
        <inertial pos="0.5 0 0" mass="1" diaginertia="0.01 0.5 0.5"/>
      </body>
    </body>
  </worldbody>
</mujoco>
