"""mavgen output for the ODIN dialect (do not edit; regenerate with ``python -m odin_fc.protocol.mavlink.regenerate``).

The module ``odin.py`` is loaded as ``pymavlink.dialects.v20.odin`` (see ``odin_fc.protocol.mavlink``),
so pymavlink, MAVProxy and mavlogdump all see the same classes.
"""
