"""pyserial URL handler module for ``faulty://`` (found through ``serial.protocol_handler_packages``).

pyserial imports ``<package>.protocol_<scheme>`` and instantiates its ``Serial``; the implementation and the URL
options are in ``rt_pipeline.faults.serial``.
"""

from rt_pipeline.faults.serial import FaultySerial as Serial

__all__ = ["Serial"]
