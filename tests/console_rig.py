"""A simulated rig for the console's browser tests: rig-sim's UdpRig with a 5 s watchdog.

The browser, the console and the rig share a small, loaded machine in these tests; the
rig's 40 ms watchdog would end streams before the test presses STOP. The watchdog itself
is tested in test_rig_logic.py and test_rig.py. It runs at normal priority: at real-time
priority its 1 kHz loop took so much of the 2 cores that the browser under test answered
the console's pings more than 3 s apart while a stream ran (the rig's timing is measured
in benchmarks/rig_timing.py, not here). Usage: python console_rig.py KEY_FILE.
"""

import signal
import sys

from bio2haptic.knob import load_knob
from bio2haptic.rig.protocol import load_key
from bio2haptic.rig.simulator import UdpRig

WATCHDOG_S = 5.0

if __name__ == "__main__":
    knob = load_knob()
    rig = UdpRig(load_key(sys.argv[1]), knob.controller("hhc"), knob.plant, watchdog_s=WATCHDOG_S)
    stopping = []
    signal.signal(signal.SIGINT, lambda *_: stopping.append(True))
    print(f"rig listening on udp://127.0.0.1:{rig.address[1]}", flush=True)
    rig.run(should_stop=lambda: bool(stopping), realtime=False)
    rig.close()
