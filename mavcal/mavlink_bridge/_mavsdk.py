"""The parameter interface on mavsdk 4.x (the native binding), for PX4 users who trust MAVSDK's protocol.

mavsdk shares our link instead of opening its own socket: it gets a ``raw://`` connection, we pass
it the vehicle's packets as the receiver thread reads them, and write out what it wants to send.
So one UDP port, one tlog, and pymavlink keeps recording while mavsdk talks parameters.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np

from mavcal.errors import InputError, LinkError, ParamError
from mavcal.mavlink_bridge.params import INT_FORMATS, REAL32, ParamInterface, check_value, same_value
from mavcal.mavlink_bridge.streams import ATTITUDE_MESSAGES, IMU_MESSAGES

if TYPE_CHECKING:
    from mavcal.mavlink_bridge.vehicle import Vehicle

log = logging.getLogger("mavcal.mavsdk")
_LEVELS = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}

INT32 = 6
MAVSDK_SYSID, MAVSDK_COMPID = 254, 190
_NOT_FOR_MAVSDK = set(IMU_MESSAGES) | set(ATTITUDE_MESSAGES)  # high-rate streams it does not need


class MavsdkParamClient(ParamInterface):
    def __init__(self, vehicle: Vehicle, *, timeout: float = 10.0) -> None:
        import mavsdk
        from mavsdk.plugins.param import Param

        mavsdk.log_subscribe(_to_python_logging)  # instead of colour codes on stderr
        self._vehicle = vehicle
        self._closed = False
        self._types: dict[str, int] = {}
        config = mavsdk.Configuration.create_manual(MAVSDK_SYSID, MAVSDK_COMPID, True)
        self._mavsdk = mavsdk.Mavsdk(config)
        result = self._mavsdk.add_any_connection("raw://")
        if int(result) != int(mavsdk.ConnectionResult.SUCCESS):
            raise LinkError(f"mavsdk refused its raw:// connection: {result!r}")
        self._out = self._mavsdk.subscribe_raw_bytes_to_be_sent(vehicle.link.write_raw)
        vehicle.link.add_listener(self._forward)
        system = self._mavsdk.first_autopilot(timeout)
        if system is None:
            self.close()
            raise LinkError(f"mavsdk found no autopilot on {vehicle.link.endpoint.text} within {timeout:g} s")
        self._system = system
        self._param = Param(system)

    def _forward(self, msg, t_host: float) -> None:
        from_vehicle = (msg.get_srcSystem(), msg.get_srcComponent()) == self._vehicle.target
        if from_vehicle and msg.get_type() not in _NOT_FOR_MAVSDK:
            self._mavsdk.pass_received_raw_bytes(bytes(msg.get_msgbuf()))

    @property
    def types(self) -> dict[str, int]:
        return dict(self._types)

    def fetch_all(self) -> dict[str, float]:
        every = self._param.get_all_params()
        out: dict[str, float] = {}
        for p in every.int_params:
            out[p.name], self._types[p.name] = float(p.value), INT32
        for p in every.float_params:
            out[p.name], self._types[p.name] = float(p.value), REAL32
        if not out:
            raise LinkError(f"{self._vehicle.link.endpoint.text}: mavsdk get_all_params returned nothing")
        return out

    def get(self, name: str) -> float:
        from mavsdk.plugins.param import ParamError as MavsdkParamError
        from mavsdk.plugins.param import ParamResult

        order = [REAL32, INT32] if self._types.get(name, REAL32) == REAL32 else [INT32, REAL32]
        for kind in order:
            try:
                value = self._param.get_param_float(name) if kind == REAL32 else self._param.get_param_int(name)
            except MavsdkParamError as exc:
                if exc.result == ParamResult.WRONG_TYPE:
                    continue
                raise self._error(name, exc) from exc
            self._types[name] = kind
            return float(value)
        raise ParamError(f"parameter {name}: mavsdk reports a type it can read neither as int nor float")

    def set(self, name: str, value: float) -> float:
        """Set through mavsdk (it waits for the echo and retries), then read back to verify."""
        from mavsdk.plugins.param import ParamError as MavsdkParamError

        if not isinstance(name, str) or not 0 < len(name) <= 16:
            raise InputError(f"parameter name {name!r}: must be 1..16 characters")
        if name not in self._types:
            self.get(name)
        kind = self._types[name]
        value = check_value(name, value, kind)
        try:
            if kind in INT_FORMATS:
                self._param.set_param_int(name, int(value))
            else:
                self._param.set_param_float(name, float(np.float32(value)))
        except MavsdkParamError as exc:
            raise self._error(name, exc) from exc
        echoed = self.get(name)
        if not same_value(value, echoed, kind):
            raise ParamError(f"parameter {name}: asked for {value!r}, the vehicle kept {echoed!r}")
        return echoed

    def _error(self, name: str, exc) -> Exception:
        kind = exc.result.name
        if kind in ("TIMEOUT", "CONNECTION_ERROR", "NO_SYSTEM"):
            return LinkError(f"{self._vehicle.link.endpoint.text}: parameter {name}: mavsdk gave up ({kind})")
        return ParamError(f"parameter {name}: mavsdk refused it ({kind})")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._vehicle.link.remove_listener(self._forward)
        self._mavsdk.unsubscribe_raw_bytes_to_be_sent(self._out)
        self._mavsdk.destroy()


def _to_python_logging(level, message: str, file: str | None, line: int) -> bool:
    log.log(_LEVELS.get(int(level), logging.INFO), "%s (%s:%s)", message, file, line)
    return True  # handled: mavsdk prints nothing itself
