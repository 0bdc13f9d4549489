"""Talking to running edges over zenoh: the client, the operator's commands, streaming a
reference, the network experiment and the demo.

``client`` is the one place that speaks the protocol of ``shared/protocol.py``; ``motion``
makes anything that sets a device in motion stop it on Ctrl-C, SIGTERM or a lost host;
``cli`` and ``operate`` register the sub-commands.
"""
