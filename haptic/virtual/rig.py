"""The virtual rig: one process that serves every virtual device over its real transport.

(Skeleton: the servo-bus issue fills this in. See the module contract in the brief for
helpers: ``serve()`` builds the plant and the devices, prints one JSON line of endpoints,
and runs until SIGINT/SIGTERM.)
"""
