"""Network tools of ``prc-host``: devices, record, foxglove, router, fake edges.

Each module has ``add_parser(sub)`` that registers its sub-command(s) with the
``prc-host`` parser (``host/cli.py``). They talk to edges only through zenoh, with the
messages of ``shared/protocol.py`` (documented in ``docs/protocol.md``), and never run a
Python callback thread: subscribers deliver into zenoh ``RingChannel`` s drained by the
main thread.
"""
