"""The worlds the SMC model acts in (Maye & Engel, ICRA 2011, section III).

:mod:`sensorimotor.adapters.world` holds the ``reset/step`` contract and
:func:`~sensorimotor.adapters.world.check_world`; :mod:`sensorimotor.adapters.profile` the
footnote-1 profile classifier; :mod:`sensorimotor.adapters.sim` the simulated arena (III-A) and
pusher (III-B).
"""
