"""The robot-car testbed of Chapter 6, simulated (``RobotTrack-v0``).

Modules, in the order of the thesis's sections:

* :mod:`~environment.robot.arena` -- the 48 x 72 inch racetrack (Section 6.4);
* :mod:`~environment.robot.robot` -- the skid-steering robot, its 4 actions as
  motor duty cycles, bumper and colour sensor (Sections 6.2, 6.8);
* :mod:`~environment.robot.camera` -- the 64 x 64 forward camera and the
  server's grayscale conversion (Section 6.7);
* :mod:`~environment.robot.reward` -- the reward machine (Section 6.5);
* :mod:`~environment.robot.sim` -- the control loop, 5 frames per time step
  (Section 6.6);
* :mod:`~environment.robot.env` -- the Gymnasium environment;
* :mod:`~environment.robot.protocol`, :mod:`~environment.robot.robot_process`,
  :mod:`~environment.robot.link` -- the robot <-> server loop over ZeroMQ
  (Sections 6.1-6.3), with the simulated robot as its own process;
* :mod:`~environment.robot.figures` -- Figures 6.1b and 6.2 and the reward machine.

See ``environment/robot/README.md`` for the protocol a real robot must speak.
Nothing is imported here, so ``import environment`` stays cheap.
"""
