"""Model-based whole-body execution of a reference in MuJoCo physics, no learning.

Each control tick (500 Hz) a task-space inverse-dynamics QP on the same MuJoCo model
the tracking env simulates chooses joint accelerations and contact forces under the
floating-base dynamics, the planned contacts (no slip, friction cones), and the motor
torque limits; the torques go to the robot through its motors. The contact schedule
comes from the reference's task spec; where the reference's own centre of mass cannot be
balanced, the CoM target comes from a balance planner over the planned footholds.

- :mod:`.plant`     the torque-driven scene and the controller's dynamics snapshot
- :mod:`.tasks`     weighted tasks (CoM, orientation, frame, posture), one class each
- :mod:`.contacts`  planar foot and point contacts with friction cones and force ramps
- :mod:`.qp`        the inverse-dynamics QP that composes what it is given
- :mod:`.planner`   contact schedule and the LIPM balance planner
- :mod:`.executor`  the closed loop, failure diagnosis, the execution artifact
"""
