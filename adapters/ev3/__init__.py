"""The pusher of Maye & Engel (ICRA 2011, III-B) on a LEGO Mindstorms EV3 brick.

The brick runs LEGO's stock firmware; the adapter runs on the PC and drives it with direct
commands (``ev3-dc``, the optional extra ``sensorimotor[ev3]``):

* :mod:`sensorimotor.adapters.ev3.config`: the robot file (ports, geometry, speeds, thresholds) and
  the commented file ``sct ev3 init`` writes;
* :mod:`sensorimotor.adapters.ev3.transport`: the frames, over USB, Bluetooth, WiFi or TCP (the only
  module that imports ``ev3_dc``, and only its public API);
* :mod:`sensorimotor.adapters.ev3.robot`: :class:`~sensorimotor.adapters.ev3.robot.EV3PusherWorld`,
  the ``World`` (the task itself, actions, arm states, mask and rules, is
  :mod:`sensorimotor.adapters.pusher_task`);
* :mod:`sensorimotor.adapters.ev3.check`: the first-contact check of ``sct ev3 check``;
* :mod:`sensorimotor.adapters.ev3.trace`: brick traces, recorded and replayed;
* :mod:`sensorimotor.adapters.ev3.fake`: a fake brick on 127.0.0.1 (WiFi handshake and direct
  commands), whose motors and sensor are the simulated pusher's physics
  (:mod:`sensorimotor.adapters.ev3.physics`, :mod:`sensorimotor.adapters.ev3.vm`,
  :mod:`sensorimotor.adapters.ev3.bytecodes`), and one that answers from a trace;
  :mod:`sensorimotor.adapters.ev3.synthetic` records the trace shipped with the package from it.

The adapter's modules never import the simulator; only the fake brick does.

Importing this package imports nothing of ``ev3_dc``; the transport loads it when used.
"""
