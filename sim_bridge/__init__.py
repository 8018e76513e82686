"""sim_bridge: a simulated PX4-like vehicle endpoint over MAVLink 2 / UDP (docs/sim-bridge.md).

In-process use::

    from sim_bridge import SimBridge, SimConfig
    cfg = SimConfig.load("config/sim.yaml")
    with SimBridge(cfg) as bridge:
        bridge.serve(stop_event)          # blocks until stop_event (threading.Event) is set
"""
from sim_bridge.config import SimConfig
from sim_bridge.endpoint import SimBridge

__all__ = ["SimBridge", "SimConfig"]
