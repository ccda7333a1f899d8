"""Register the ODIN MAVLink dialect in any Python process that has this folder on PYTHONPATH.

Lets separate tools decode ODIN messages, e.g.::

    PYTHONPATH=$(python -m odin_fc.protocol.mavlink.site_dir) mavlogdump.py --dialect odin flight.tlog
    PYTHONPATH=$(python -m odin_fc.protocol.mavlink.site_dir) mavproxy.py --dialect odin --master ...

It appends the generated folder to ``pymavlink.dialects.v20.__path__`` (those package
``__init__`` files are empty, so importing them is cheap) and sets MAVLINK20=1. It does not
import odin_fc.
"""

import os

os.environ.setdefault("MAVLINK20", "1")
try:
    import pymavlink.dialects.v20 as _v20
except ImportError:  # pymavlink not installed in this interpreter: nothing to register
    pass
else:
    _generated = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "generated")
    if _generated not in _v20.__path__:
        _v20.__path__.append(_generated)
