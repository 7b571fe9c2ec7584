"""Wire-level drivers: protocol codecs (pure bytes <-> values) and thin device
classes on an injected transport (a python-can bus, a pyserial port).

This package imports none of ``rig``, ``controller`` or ``identification``.
"""
