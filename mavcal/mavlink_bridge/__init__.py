"""The FC link: connect, identify, record the IMU streams, map the clocks, speak the parameter protocol.

vehicle = connect("udpin:127.0.0.1:14550")
vehicle.identity, vehicle.params.set("INS_ACCOFFS_X", 0.1)
rec = vehicle.record({"HIGHRES_IMU": 200, "ATTITUDE": 50}, tlog=Path("session.tlog"))
rec.series("acc", 0), rec.clock.fc_to_host(t_fc), rec.stop(); vehicle.close()
"""

from mavcal.mavlink_bridge.clock import ClockMap, fit_clock
from mavcal.mavlink_bridge.connection import Endpoint, parse_connection
from mavcal.mavlink_bridge.identity import Identity
from mavcal.mavlink_bridge.params import ParamClient, decode_value, encode_value
from mavcal.mavlink_bridge.recorder import Recorder, StreamStatus
from mavcal.mavlink_bridge.replay import Replay, replay
from mavcal.mavlink_bridge.tlog import TlogWriter
from mavcal.mavlink_bridge.vehicle import Vehicle, connect, load_signing_key

__all__ = [
    "ClockMap",
    "Endpoint",
    "Identity",
    "ParamClient",
    "Recorder",
    "Replay",
    "StreamStatus",
    "TlogWriter",
    "Vehicle",
    "connect",
    "decode_value",
    "encode_value",
    "fit_clock",
    "load_signing_key",
    "parse_connection",
    "replay",
]
