"""The live rig: the UDP protocol (docs/rig-protocol.md), its rig and host sides as state machines on an
injected clock, a simulated rig on the knob's actuator model, and the streaming client.

- :mod:`.protocol` framing, keys, replay window; :mod:`.core` the rig's logic (``RigCore``);
- :mod:`.host` one stream's host logic (``HostSession``); :mod:`.client` ``stream()`` over UDP;
- :mod:`.simulator` ``SimulatedRig`` (any clock) and ``UdpRig`` (wall clock, ``rig-sim``), on either engine;
- :mod:`.c_engine` the C rig library of rig_c/ behind ``RigCore``'s interface, built by :mod:`.c_build`;
- :mod:`.memory` an in-memory network and virtual clock for deterministic tests.
"""

from .core import RigCore
from .host import HostSession, StreamResult
from .memory import MemoryNetwork, VirtualClock, VirtualLink

__all__ = ["HostSession", "MemoryNetwork", "RigCore", "StreamResult", "VirtualClock", "VirtualLink"]
