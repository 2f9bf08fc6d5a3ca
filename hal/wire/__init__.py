"""Link plumbing that is no backend plugin: byte transports and MAVLink signing.

transport.py is the byte-counting transport base (errors latched, never raised; the counters are
the lockstep barrier) and the serial port; mavlink_transport.py opens UDP / TCP / serial links from
pymavlink-style URLs; mavlink_signing.py verifies MAVLink 2 signatures. The protocol backends and
the ground-station link both use them, so nothing here imports a plugin package.
"""
