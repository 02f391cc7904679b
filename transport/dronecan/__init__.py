"""The DroneCAN profile of the CAN link (``--can-profile dronecan``, docs/dronecan.md).

* :mod:`transport.dronecan.wire`: transfers as frames (29-bit IDs, tail bytes, the transfer CRC)
  and back;
* :mod:`transport.dronecan.dsdl`: payload layouts generated from the DSDL (the standard types
  ``dronecan`` ships, our vendor types in ``dsdl/hil/``), packed bit for bit as ``dronecan`` does;
* :mod:`transport.dronecan.profile`: the mapping of State / Command onto transfers, one node per
  process (:class:`~transport.dronecan.profile.DroneCanEnd`), and a capture's accounting.

Tools decode a run's bus with ``dronecan`` once it knows our vendor types:
``transport.dronecan.dsdl.load_dsdl()``, i.e. ``dronecan.load_dsdl(".../transport/dronecan/dsdl/hil")``.
"""

from transport.dronecan.dsdl import DSDL_DIR, VENDOR_NAMESPACE, load_dsdl

__all__ = ["DSDL_DIR", "VENDOR_NAMESPACE", "load_dsdl"]
