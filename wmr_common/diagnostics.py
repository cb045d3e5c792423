"""diagnostic_msgs the same way in every node: one status per node, key/value pairs as strings."""
from __future__ import annotations

from typing import Any, Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue


def status(level: int | bytes, name: str, message: str, hardware_id: str, values: Mapping[str, Any]) -> DiagnosticStatus:
    """A DiagnosticStatus; `level` is a DiagnosticStatus constant (bytes) or its number."""
    return DiagnosticStatus(level=level if isinstance(level, bytes) else bytes([level]), name=name, message=message,
                            hardware_id=hardware_id, values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def publish(publisher, stamp, *statuses: DiagnosticStatus) -> None:
    """Publish the statuses as one DiagnosticArray stamped `stamp` (builtin_interfaces/Time)."""
    array = DiagnosticArray(status=list(statuses))
    array.header.stamp = stamp
    publisher.publish(array)
