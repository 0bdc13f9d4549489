"""``prc-host bench ...``: measurements that print figures (JSON).

One module per kind (latency, cost, stop, fuzz, soak and endurance, recorder); ``cli``
creates the ``bench`` group and registers each kind through its ``add_parser``.
"""
